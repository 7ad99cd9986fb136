"""``MitsubaRenderer``: the ntdm.renderer interface on the ``ntdm_features`` integrator.

Frames: vertices come in the object frame; each render moves them into the camera frame with
``Camera.to_view`` in torch (so pose gradients flow through torch autograd) and renders them with
a sensor fixed at the origin. The view-bin rotations ``R_b`` are object-frame quantities; in the
camera frame they become ``R R_b R^T`` (also built in torch, so the bins' dependence on the pose
is differentiated too). Outputs follow ntdm.renderer: ``normal`` in the object frame, ``depth``
along the viewing axis, ``uv`` the polar (or given) texture coordinates.

Derivatives reach ``verts``, the camera's angles and distance, and a tensor ``temperature``
setting; the texture, the feature map and the background are constants for this backend (train
textures from the G-buffer).
"""
from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.mi_integrator import bridge
from ntdm.mi_integrator.bridge import BRIDGES, DEFAULT_BRIDGE
from ntdm.mi_integrator.integrator import NTDMFeatureIntegrator, Shading
from ntdm.mi_integrator.scene import MeshScene, canonical_camera_scene, dr, mi, to_float
from ntdm.renderer import (
    BackendRenderer,
    BackendSettings,
    GBuffer,
    RenderOutput,
    SimilarityOutput,
    TensorCache,
    check_mode,
    join_batch,
    render_background,
    split_batch,
)
from ntdm.settings import BOOL, INT, NON_NEGATIVE_NUMBER, ONE_OF, POSITIVE_INT, POSITIVE_SCALAR, setting
from ntdm.shading import TEMPERATURE, bin_rotations, vertex_normals
from ntdm.threads import set_threads
from ntdm.variant import check_device


@dataclass(frozen=True)
class MitsubaSettings(BackendSettings):
    """Settings of the Mitsuba backend.

    spp: interior samples per pixel (the pixel average and its continuous derivative);
    sppp: primarily visible silhouette samples per pixel of the image, ``round(H * W * sppp)`` in
    all, fractions allowed (0 drops the silhouette term, which makes the gradients wrong: for tests
    and ablations only). The default 0.5, stratified, is about as noisy as 1 independent sample
    per pixel at half the samples, and either is far below the noise of the interior term at spp 4
    (``docs/decisions/013-mitsuba-samples.md``).
    stratify_silhouette: stratify those samples over the silhouette's edges (else independent;
    the same record);
    temperature: the view-bin softmax T (a
    float, or a one-element tensor, which then gets gradients); seed: the first seed; vary_seed:
    a new seed per call (independent noise for optimisation), else every call reuses ``seed``
    (common random numbers, e.g. for finite differences); texel_dtype: how the integrator stores
    the texture, ``"float16"`` (half the memory traffic of the texel gathers, which bound a pass at
    the paper's size; a texture beyond float16's range is kept in float32;
    ``docs/decisions/015-float16-texels.md``) or ``"float32"``;
    bridge: how the feature and similarity renders meet torch's autograd, one of
    ``ntdm.mi_integrator.bridge.BRIDGES``: ``"autograd"`` (the default, hand-written
    autograd Functions) or ``"drwrap"`` (``dr.wrap`` around a ``dr.CustomOp``), the
    same passes and numbers either way (docs/decisions/101-drwrap-bridge.md). The G-buffer verb
    has no gradients and no bridge.
    """

    spp: int = setting(4, POSITIVE_INT)
    sppp: float = setting(0.5, NON_NEGATIVE_NUMBER)
    stratify_silhouette: bool = setting(True, BOOL)
    texel_dtype: str = setting("float16", ONE_OF(bridge.TEXEL_DTYPES))
    temperature: float | Tensor = setting(TEMPERATURE, POSITIVE_SCALAR)
    seed: int = setting(0, INT)
    vary_seed: bool = setting(True, BOOL)
    bridge: str = setting(DEFAULT_BRIDGE, ONE_OF(BRIDGES))


def _verb_threads(verb):
    """Run a verb's torch work with the renderer's torch threads (one on the CPU: see
    :attr:`MitsubaRenderer.torch_threads`), so a caller's plain loop gets what
    :meth:`~ntdm.renderer.BackendRenderer.loop_threads` gives inference's loops, at least inside the calls."""
    @functools.wraps(verb)
    def run(self, *args, **kwargs):
        with self.loop_threads():
            return verb(self, *args, **kwargs)
    return run


TEXEL_CACHE = 16  # textures held as texels at once (NeMo's benchmark has 12): docs/decisions/029-texel-cache.md


class MitsubaRenderer(BackendRenderer):
    """Renderer protocol of ntdm.renderer on Mitsuba 3 (``make_renderer("mitsuba", H, W, **settings)``)."""

    backend = "mitsuba"
    Settings = MitsubaSettings

    @property
    def torch_threads(self) -> int | None:
        """On the CPU Dr.Jit's threads use the cores: render loops run torch on one thread
        (:meth:`loop_threads`); on a GPU torch's threads are left alone."""
        return bridge.render_torch_threads()

    @classmethod
    def render_threads(cls, n: int | None):
        """Run with Dr.Jit's CPU thread pool at ``n`` threads (None: leave it), restored after: one
        makes the CPU renders and gradients reproducible bit for bit (ntdm.threads)."""
        return set_threads(drjit=n)

    def __init__(self, height: int, width: int, settings: MitsubaSettings | None = None, **settings_fields):
        super().__init__(height, width, settings, **settings_fields)
        props = mi.Properties()
        props["spp"] = int(self.settings.spp)
        props["sppp"] = float(self.settings.sppp)
        props["stratify"] = bool(self.settings.stratify_silhouette)
        self.integrator = NTDMFeatureIntegrator(props)
        self._scene: MeshScene | None = None
        # The textures as Dr.Jit texels, converted once per version (a paper-size texture takes
        # longer to convert than a render): several at once, for fits of several categories whose
        # steps alternate between their textures (docs/decisions/029-texel-cache.md).
        self._texels = TensorCache(TEXEL_CACHE)
        self._pw = TensorCache(1)  # the feature map's and background's pixel weights
        T = self.settings.temperature
        # A float temperature: one constant tensor and one opaque Dr.Jit copy (a kernel parameter,
        # not a literal: another value compiles no new kernel); a tensor one is converted per call.
        self._temperature = T if isinstance(T, Tensor) else torch.tensor(float(T))
        self._temperature_dr = None if isinstance(T, Tensor) else dr.opaque(mi.Float, float(T), 1)
        self._calls = 0
        self._seed0 = int(self.settings.seed)
        self._common: int | None = None  # the seed of every call inside common_samples()

    # ---- Per-call preparation ----

    def reseed(self, seed: int) -> None:
        """Start the sample sequence anew from ``seed``: the next calls draw the samples a new
        renderer with ``seed=seed`` would (so a result does not depend on what this renderer
        rendered before, e.g. other images of a resumed batch run)."""
        self._seed0 = int(seed)
        self._calls = 0

    def restart_samples(self) -> None:
        """Restart the sample sequence at the last seed given to :meth:`reseed` (else ``settings.seed``)."""
        self._calls = 0

    @contextmanager
    def common_samples(self) -> Iterator[None]:
        """Every call inside draws the same samples, those of the last seed given to
        :meth:`reseed` (else ``settings.seed``), and does not move the sequence of the calls after
        (common random numbers). A search renders every hypothesis with them, so that two
        hypotheses' losses differ by their geometry, not by their sampling noise, and a hypothesis
        scores the same whichever search renders it and in whatever batch."""
        if self._common is not None:  # nested: keep the outer one's
            yield
            return
        self._common = self._seed0 & 0x7FFFFFFF
        try:
            yield
        finally:
            self._common = None

    def _next_seed(self) -> int:
        if self._common is not None:
            return self._common
        seed = self._seed0 + (self._calls if self.settings.vary_seed else 0)
        self._calls += 1
        return int(seed) & 0x7FFFFFFF

    def _scene_for(self, verts_cam: Tensor, faces: Tensor, camera: Camera) -> MeshScene:
        principal = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
        check_device(verts_cam, "verts")
        check_device(faces, "faces")
        if self._scene is None or not self._scene.same_topology(verts_cam.shape[0], faces):
            self._scene = canonical_camera_scene(verts_cam, faces, self.height, self.width, camera.focal, principal)
        else:
            self._scene.set_intrinsics(camera.focal, principal)
        return self._scene

    def _texels_for(self, texture: Tensor):
        return self._texels.get(texture, lambda: bridge.texels(texture, self.settings.texel_dtype),
                                self.settings.texel_dtype)

    def _pixel_weights(self, feature_map: Tensor, background: Tensor, use_max: bool, margin: float = 0.0):
        """(f [H, W, C], offset f.beta [H, W], gain [H, W], their PixelWeights), converted once per
        version of the feature map and background: a search renders one image many times."""
        def make():
            f = feature_map.detach().float().permute(1, 2, 0)  # [H, W, C]
            offset = f @ background.detach().float()
            gain = torch.ones_like(offset)
            return f, offset, gain, bridge.pixel_weights(f, offset, gain, use_max, margin)

        return self._pw.get((feature_map, background), make, (bool(use_max), float(margin)))

    def _job(self, verts_cam: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
             background: Tensor, cache_texture: bool = True) -> bridge.RenderJob:
        scene = self._scene_for(verts_cam, faces, camera)
        b, q, _, C = texture.shape
        temperature = self._temperature_dr if self._temperature_dr is not None else to_float(self._temperature,
                                                                                               "temperature")
        shading = Shading(
            texels=self._texels_for(texture) if cache_texture else bridge.texels(texture, "float32"),
            n_bins=int(b), size=int(q), channels=int(C),
            rotations=mi.Float(0.0), temperature=temperature,
            background=to_float(background, "background"), surface=to_float(template, "template"),
            surface_dim=int(template.shape[1]),
            faces=scene.faces, normals=mi.Float(0.0),
        )
        principal = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
        return bridge.RenderJob(self.integrator, scene, shading, background.detach().float(), self._next_seed(),
                                int(self.settings.spp), float(self.settings.sppp), float(camera.focal), principal)

    @staticmethod
    def _camera_frame(verts: Tensor, camera: Camera, n_bins: int) -> tuple[Tensor, Tensor, Tensor]:
        """(camera-frame verts [V, 3], camera-frame bin rotations [b, 3, 3], R [3, 3])."""
        R = camera.rotation().to(verts.dtype)
        Rb = bin_rotations(n_bins).to(verts)
        return camera.to_view(verts), R @ Rb @ R.transpose(-1, -2), R

    @staticmethod
    def _gbuffer_object_frame(g: dict, R: Tensor) -> GBuffer:
        normal = g["normal"] @ R.detach().float()  # n_obj = R^T n_cam, row vectors
        return GBuffer(g["uv"], normal, g["depth"], g["face"], g["hit"])

    # ---- The three verbs ----

    @_verb_threads
    def render(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        """Feature image [C, H, W] (``background`` off the object, default 0), coverage and G-buffer."""
        B = self.check_inputs(verts, faces, template, camera)
        self.check_texture(texture)
        C = texture.shape[-1]
        background = render_background(background, texture)
        outputs = []
        for v, cam in split_batch(verts, camera, B):
            v_cam, rot, R = self._camera_frame(v, cam, texture.shape[0])
            job = self._job(v_cam, faces, template, texture, cam, background)
            img = bridge.feature_image(job, v_cam, rot, self._temperature)
            g = self._gbuffer_object_frame(job.gbuffer, R)
            outputs.append(RenderOutput(img[..., :C].permute(2, 0, 1), img[..., C], g.uv, g.normal, g.depth, g.face))
        return join_batch(outputs, B)

    @_verb_threads
    def similarity(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput:
        """Per-pixel ``max(f.F', f.beta - margin)`` (or ``f.F'``) on the object, ``f.beta`` off it, pixel-averaged:
        the fused pass (one scalar channel; the max is taken per sample, inside the pixel average).
        ``foreground=False`` skips the pixel-centre pass of the FG decision (``foreground`` None)."""
        check_mode(mode, margin)
        B = self.check_inputs(verts, faces, template, camera)
        self.check_feature_map(feature_map, background, self.height, self.width)
        self.check_texture(texture, feature_map.shape[0])
        check_device(feature_map, "feature_map")
        f, offset, gain, pw = self._pixel_weights(feature_map, background, mode == "max", margin)
        outputs = []
        for v, cam in split_batch(verts, camera, B):
            v_cam, rot, _ = self._camera_frame(v, cam, texture.shape[0])
            job = self._job(v_cam, faces, template, texture, cam, background)
            # A batch renders its hypotheses one after the other into one scene before the backward
            # pass, so only a lone hypothesis keeps the graph of its forward pass (see the bridge).
            out = bridge.similarity_image(job, v_cam, rot, self._temperature, f, offset, gain,
                                          use_max=(mode == "max"), pw=pw, foreground=foreground,
                                          attached_forward=B is None or B == 1, bridge=self.settings.bridge)
            score = out[..., 0]
            fg = job.gbuffer["foreground"] if foreground else None
            outputs.append(SimilarityOutput(score, fg, out[..., 1], 1.0 - score.mean()))
        return join_batch(outputs, B)

    @_verb_threads
    def gbuffer(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> GBuffer:
        """Pixel-centre uv, object-frame normal, depth, face and hit (no gradients)."""
        B = self.check_inputs(verts, faces, template, camera)
        dummy = torch.zeros(1, 1, 1, 1, device=verts.device)
        outputs = []
        with torch.no_grad():
            for v, cam in split_batch(verts, camera, B):
                v_cam, rot, R = self._camera_frame(v, cam, 1)
                # Normals summed in torch in a fixed order: Mitsuba recomputes them with atomic
                # additions, whose thread-dependent order changes their last bits between runs
                # (and so a training run's G-buffers); same corner-angle weights.
                n_cam = vertex_normals(v_cam[None], faces)[0]
                # The G-buffer reads no texture: keep the cached one for the next render.
                job = self._job(v_cam, faces, template, dummy, cam, dummy.reshape(1), cache_texture=False)
                g = bridge.gbuffer_arrays(job, v_cam, rot, normals_cam=n_cam)
                outputs.append(self._gbuffer_object_frame(g, R))
        return join_batch(outputs, B)
