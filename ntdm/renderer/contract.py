"""The contract of a backend: what it takes and returns (:class:`Renderer`, the output tuples),
and the base class every backend inherits (:class:`BackendRenderer`), which gives the shared
input checks, the default verbs and a no-op default for every optional capability, so that a
caller never asks a renderer whether it has one.
"""
from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict
from typing import ClassVar, NamedTuple, Protocol

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.renderer.batching import batch_size
from ntdm.renderer.checks import TextureCheck, check_camera, check_feature_map, check_mesh, check_mode
from ntdm.renderer.memo import CheckOnce
from ntdm.renderer.settings import BackendSettings
from ntdm.threads import set_threads


class GBuffer(NamedTuple):
    """Per-pixel surface attributes of the first hit; off-object pixels hold the fill values."""

    uv: Tensor  # [..., H, W, 2] texture coordinates (0 off-object)
    normal: Tensor  # [..., H, W, 3] unit shading normal, object frame (0 off-object)
    depth: Tensor  # [..., H, W] distance along the viewing axis (0 off-object)
    face: Tensor  # [..., H, W] int64 face index (-1 off-object)
    hit: Tensor  # [..., H, W] bool, the pixel centre's ray hits the mesh


class RenderOutput(NamedTuple):
    features: Tensor  # [..., C, H, W] pixel-averaged F (background vector off-object)
    mask: Tensor  # [..., H, W] float coverage in [0, 1] (amodal mask), differentiable
    uv: Tensor  # [..., H, W, 2]
    normal: Tensor  # [..., H, W, 3]
    depth: Tensor  # [..., H, W]
    face: Tensor  # [..., H, W] int64, -1 off-object


class SimilarityOutput(NamedTuple):
    score: Tensor  # [..., H, W] pixel-averaged similarity, differentiable
    foreground: Tensor | None  # [..., H, W] bool: object pixel whose texture beats the background
    # (None when the call passed ``foreground=False`` and the backend skipped it: an optimisation
    # step needs only the score)
    mask: Tensor  # [..., H, W] float coverage (amodal mask)
    loss: Tensor  # [...] reconstruction loss 1 - mean(score)


class Renderer(Protocol):
    """What every backend offers (:class:`BackendRenderer` implements the optional members as
    no-ops); the package docstring (``ntdm.renderer``) has the shapes of the arguments."""

    backend: str
    height: int
    width: int
    torch_threads: int | None  # torch threads its render loops want (None: leave them)

    def render(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput: ...

    def similarity(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput: ...

    def gbuffer(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> GBuffer: ...

    def reseed(self, seed: int) -> None: ...

    def restart_samples(self) -> None: ...

    def common_samples(self) -> AbstractContextManager[None]: ...

    def loop_threads(self) -> AbstractContextManager[None]: ...

    @classmethod
    def render_threads(cls, n: int | None) -> AbstractContextManager[None]: ...


class BackendRenderer:
    """What a backend inherits: settings, the shared checks, the default verbs and capabilities.

    A subclass sets ``backend`` and ``Settings`` and implements :meth:`render`; it may override
    :meth:`similarity` and :meth:`gbuffer` with passes of its own (they must agree with the
    defaults: tests/test_renderer_contract.py), and the capabilities of a backend that samples
    (:meth:`reseed`, :meth:`restart_samples`, :meth:`common_samples`) or has its own threads
    (:attr:`torch_threads`, :meth:`render_threads`).
    """

    backend: ClassVar[str] = ""
    Settings: ClassVar[type[BackendSettings]] = BackendSettings

    def __init__(self, height: int, width: int, settings: BackendSettings | None = None, **settings_fields) -> None:
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"image size must be positive, got height={height}, width={width}")
        self.height, self.width = int(height), int(width)
        if settings is None:
            settings = self.Settings.from_kwargs(**settings_fields)
        elif not isinstance(settings, self.Settings):
            raise ValueError(f"settings: expected a {self.Settings.__name__}, got {type(settings).__name__}")
        elif settings_fields:
            settings = settings.replaced(**settings_fields)
        self.settings = settings
        self.check_texture = TextureCheck()
        self.check_feature_map = CheckOnce(check_feature_map)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.height}, {self.width}, {asdict(self.settings)})"

    # ---- Optional capabilities: no-ops unless a backend has them ----

    def reseed(self, seed: int) -> None:
        """Start the sample sequence anew from ``seed`` (a backend that samples); nothing here."""

    def restart_samples(self) -> None:
        """Restart the sample sequence at its last seed (:meth:`reseed`'s, else the settings');
        nothing here."""

    def common_samples(self) -> AbstractContextManager[None]:
        """A context in which every call draws the same samples (common random numbers for a
        search); nothing to do for a backend without sampling noise."""
        return nullcontext()

    @property
    def torch_threads(self) -> int | None:
        """The torch intra-op threads this backend's render loops want; None leaves them."""
        return None

    def loop_threads(self) -> AbstractContextManager[None]:
        """Run a render loop with the torch threads it wants (:attr:`torch_threads`; ntdm.threads),
        restored after."""
        return set_threads(torch=self.torch_threads)

    @classmethod
    def render_threads(cls, n: int | None) -> AbstractContextManager[None]:
        """Run with the backend's own render thread pool at ``n`` threads (None: leave it),
        restored after; nothing to do for a backend without one (a torch-only backend)."""
        return nullcontext()

    # ---- The verbs ----

    @property
    def closed_meshes(self) -> bool:
        """Whether open meshes are refused (the silhouette of an open edge is not handled)."""
        return True

    def check_inputs(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> int | None:
        """The mesh and camera checks of every verb; returns the batch size B (None: unbatched)."""
        check_mesh(verts, faces, template, closed=self.closed_meshes)
        B = batch_size(verts, camera)
        check_camera(camera, self.height, self.width, B, verts)
        return B

    def render(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        raise NotImplementedError(f"{type(self).__name__} must implement render")

    def similarity(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput:
        """The default: :func:`compose_similarity` of :meth:`render` (``foreground``: whether the
        caller needs the FG decision; it costs nothing extra here, so it is always computed)."""
        check_mode(mode, margin)
        self.check_feature_map(feature_map, background, self.height, self.width)
        self.check_texture(texture, feature_map.shape[0])
        return compose_similarity(self.render(verts, faces, template, texture, camera, background), feature_map,
                                  background, mode, margin)

    def gbuffer(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> GBuffer:
        """The default: the G-buffer fields of :meth:`render` with a blank texture (no gradients)."""
        with torch.no_grad():
            out = self.render(verts, faces, template, torch.zeros(1, 1, 1, 1, device=verts.device), camera)
        return GBuffer(out.uv, out.normal, out.depth, out.face, out.face >= 0)


def compose_similarity(out: RenderOutput, feature_map: Tensor, background: Tensor,
                       mode: str = "max", margin: float = 0.0) -> SimilarityOutput:
    """The similarity of a render: ``score = max(f.F, c - alpha margin)`` (``mode="plain"``:
    ``f.F``) with ``c = f.beta``, ``foreground = hit & (f.F > c - alpha margin)``,
    ``loss = 1 - mean(score)``.

    A pixel of coverage ``alpha`` composites the object feature over the background,
    ``F = alpha F_obj + (1 - alpha) beta``, so for ``alpha`` in [0, 1]
    ``alpha max(f.F_obj, c - m) + (1 - alpha) c = max(f.F, c - alpha m)`` and
    ``f.F_obj > c - m <=> f.F > c - alpha m`` where ``alpha > 0``: the score of the contract from
    the render alone. A backend whose pixel is an average of samples with their own max (Mitsuba,
    a supersampled raster) scores at least this much (the max is convex); the two are equal in
    ``"plain"`` mode and wherever no pixel's samples fall on both sides of ``c - m``.

    Args:
        out: a render, features [..., C, H, W].
        feature_map: [C, H, W] unit image features.
        background: [C] the background vector beta.
        mode: ``"max"`` or ``"plain"``.
        margin: what a covered pixel that the background explains better costs (>= 0).

    Returns:
        The :class:`SimilarityOutput` (score [..., H, W], loss [...]).
    """
    f = feature_map.to(out.features)
    c = torch.einsum("chw,c->hw", f, background.to(f))  # [H, W]
    d = (f * out.features).sum(-3)  # [..., H, W]
    compete = c - out.mask * margin if margin else c
    score = torch.maximum(d, compete) if mode == "max" else d
    foreground = (out.face >= 0) & (d.detach() > compete.detach())
    return SimilarityOutput(score, foreground, out.mask, 1.0 - score.mean(dim=(-2, -1)))
