"""The renderer contract: what every backend takes and returns, and the machinery they share.

``make_renderer(backend, height, width, settings=None, **settings_fields)`` builds a backend
(:data:`_BACKENDS`: "mitsuba", the default of the commands, and "raster") with three verbs, all
torch-in / torch-out and differentiable in the vertex positions (and so in anything upstream:
pose, shape latent, scale):

- ``render(verts, faces, uv, texture, camera, background=None) -> RenderOutput``: the feature
  image ``F`` of the textured mesh composited over the background vector, its coverage ``alpha``
  (amodal mask) and a G-buffer;
- ``similarity(verts, faces, uv, texture, camera, feature_map, background, mode="max", margin=0)
  -> SimilarityOutput``: the per-pixel render-and-compare score of the paper's reconstruction
  loss, ``alpha * max(f.F_obj, f.beta - margin) + (1 - alpha) * f.beta`` (``mode="plain"``:
  ``f.F_obj`` for the max) with ``F_obj`` the object's feature, the foreground
  ``hit & (f.F_obj > f.beta - margin)`` and the loss ``1 - mean(score)``; ``margin`` >= 0 is what
  a covered pixel that the background explains better costs (0: the paper's Eq. 6);
- ``gbuffer(verts, faces, uv, camera) -> GBuffer``: uv, normal, depth, face and hit mask at the
  pixel centres (no gradients), for training and the masks.

Inputs (object frame; docs/conventions.md has the camera, frame and texture conventions):
    verts    [V, 3] or [B, V, 3] float32 vertex positions
    faces    [F, 3] int64, counter-clockwise seen from outside; a closed mesh (the raster setting
             ``closed=False`` lifts that) without repeated indices or zero-area faces
    uv       [V, 2] per-vertex texture coordinates in [0, 1], interpolated linearly; or
             [V, 3] template positions whose polar (u, v) is computed per sample (seam-free,
             ntdm.shading.polar_uv)
    texture  [b, q, q, C] neural texture, b view bins (ntdm.shading)
    camera   ntdm.camera.Camera, batch shape [] or [B]; its centre outside the vertices' bounding box
    feature_map [C, H, W] unit image features; background [C] the background vector beta
Outputs gain a leading batch dimension B when verts or camera are batched.

**Adding a backend** is one new file and one line in :data:`_BACKENDS` (or a call of
:func:`register_backend`): a subclass of :class:`BackendRenderer` that names itself
(``backend``), declares its settings (a :class:`BackendSettings` dataclass whose fields carry their
checks, :func:`setting`) and implements ``render``. ``similarity`` then comes from the default
composition (:func:`compose_similarity`) and ``gbuffer`` from ``render``; a backend overrides
them with fused passes where it has them (both built-in backends do). The base class gives the
shared checks (:meth:`BackendRenderer.check_inputs`, a texture check cached per tensor version)
and the batching helpers (:func:`split_batch`, :func:`join_batch`). Optional, for a backend
that samples: ``reseed(seed)`` (restart the sample sequence) and ``common_samples()`` (a
context in which every call draws the same samples; :func:`common_samples` is a no-op without
it), and ``torch_threads`` (the torch threads its render loops want, :func:`torch_threads_for`).
"""
from __future__ import annotations

import importlib
import math
import numbers
import weakref
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Callable, ClassVar, NamedTuple, Protocol

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.io import to_list

MAX_CHANNELS = 256
MAX_FEATURE = 1e6  # |texture|, |feature map|, |background| bound: products of 256 channels stay finite
MODES = ("max", "plain")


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
    backend: str
    height: int
    width: int

    def render(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput: ...

    def similarity(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput: ...

    def gbuffer(self, verts: Tensor, faces: Tensor, uv: Tensor, camera: Camera) -> GBuffer: ...


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run with ``n`` torch intra-op threads (None: leave them as they are), restored after."""
    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def torch_threads_for(renderer) -> AbstractContextManager[None]:
    """Run a render loop of ``renderer`` with the torch intra-op threads it asks for
    (``renderer.torch_threads``; None, the default, leaves them as they are), restored after.

    The Mitsuba backend on the CPU asks for one: Dr.Jit's worker threads keep spinning for a while
    after each kernel, so a small multi-threaded torch op issued then waits for its second thread,
    and an optimisation step interleaves dozens of them with the kernels (the numbers:
    ``docs/decisions/014-torch-one-thread-in-render-loops.md``). The Mitsuba verbs and their
    backward passes also run their own torch ops on one thread; a loop still gains for the torch
    ops it runs between them.
    """
    return torch_threads(getattr(renderer, "torch_threads", None))


def common_samples(renderer) -> AbstractContextManager[None]:
    """The renderer's ``common_samples()`` (every call inside draws the same samples: the Mitsuba
    backend), or nothing to do for a backend without sampling noise (raster)."""
    fn = getattr(renderer, "common_samples", None)
    return fn() if fn is not None else nullcontext()


@contextmanager
def drjit_threads(n: int | None) -> Iterator[None]:
    """Run with Dr.Jit's CPU thread pool at ``n`` threads (None: leave it), restored after.

    One thread makes the Mitsuba backend's CPU renders and gradients deterministic: Dr.Jit adds
    the gradients of a gather with atomic scatter-adds, whose float order otherwise follows the
    threads' timing. Dr.Jit is imported only when asked (after ntdm.variant locates libLLVM).
    """
    if n is None:
        yield
        return
    from ntdm.variant import mitsuba

    mitsuba()
    import drjit as dr

    before = dr.thread_count()
    dr.set_thread_count(int(n))
    try:
        yield
    finally:
        dr.set_thread_count(before)


# ---- The registry ----

# name -> backend class, or "module:Class" imported on first use (so that importing ntdm does not
# import Mitsuba).
_BACKENDS: dict[str, type | str] = {
    "mitsuba": "ntdm.mi_integrator.renderer:MitsubaRenderer",
    "raster": "ntdm.raster.renderer:RasterRenderer",
}


def backends() -> tuple[str, ...]:
    """The registered backend names."""
    return tuple(_BACKENDS)


def register_backend(name: str, backend: type | str) -> None:
    """Register a backend class (or its ``"module:Class"`` path) under ``name`` for
    :func:`make_renderer` and everything built on it (``ntdm.inference.pipeline.Renderers``)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"backend name: expected a non-empty str, got {name!r}")
    if not (isinstance(backend, type) or (isinstance(backend, str) and backend.count(":") == 1)):
        raise ValueError(f"backend {name!r}: expected a class or a 'module:Class' path, got {backend!r}")
    _BACKENDS[name] = backend


def backend_class(backend: str) -> type:
    """The class registered as ``backend`` (importing its module on first use)."""
    if backend not in _BACKENDS:
        raise ValueError(f"unknown renderer backend {backend!r}; expected one of {sorted(_BACKENDS)}")
    target = _BACKENDS[backend]
    if isinstance(target, str):
        module, cls = target.split(":")
        target = getattr(importlib.import_module(module), cls)
    return target


def make_renderer(backend: str, height: int, width: int, settings: BackendSettings | None = None,
                  **settings_fields) -> Renderer:
    """Build a ``backend`` renderer of ``height x width`` pixels; its settings are ``settings``
    (the backend's :class:`BackendSettings` subclass) with ``settings_fields`` replaced, or the
    defaults with ``settings_fields`` replaced."""
    return backend_class(backend)(height, width, settings, **settings_fields)


# ---- Settings ----

class Check(NamedTuple):
    """A setting's validity test and what the error says was expected."""

    ok: Callable[[Any], bool]
    expected: str


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_finite_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _is_positive(v) -> bool:
    return _is_finite_number(v) and v > 0


def _is_positive_scalar(v) -> bool:
    if isinstance(v, Tensor):
        return v.is_floating_point() and v.numel() == 1 and _is_positive(float(v.detach()))
    return _is_positive(v)


BOOL = Check(lambda v: isinstance(v, bool), "a bool")
INT = Check(_is_int, "an int")
POSITIVE_INT = Check(lambda v: _is_int(v) and v >= 1, "a positive int")
NON_NEGATIVE_INT = Check(lambda v: _is_int(v) and v >= 0, "an int >= 0")
OPTIONAL_POSITIVE_INT = Check(lambda v: v is None or (_is_int(v) and v >= 1), "a positive int or None")
POSITIVE_NUMBER = Check(_is_positive, "a positive finite number")
NON_NEGATIVE_NUMBER = Check(lambda v: _is_finite_number(v) and v >= 0, "a finite number >= 0")
POSITIVE_SCALAR = Check(_is_positive_scalar,
                        "a positive finite number, or a one-element floating-point tensor holding one")


def ONE_OF(choices: tuple) -> Check:  # noqa: N802 - a Check constant made for the choices
    """The check of a setting that takes one of ``choices``."""
    return Check(lambda v: isinstance(v, str) and v in choices, f"one of {list(choices)}")


def setting(default, check: Check):
    """A settings field with its default and the :class:`Check` its value must pass."""
    return field(default=default, metadata={"check": check})


@dataclass(frozen=True)
class BackendSettings:
    """Base of a backend's settings dataclass (frozen; fields made with :func:`setting`).

    Every field is validated on construction (``"RasterSettings.sigma: expected a positive finite
    number, got 0"``); :meth:`validate` adds checks across fields. A backend without settings uses
    this class.
    """

    def __post_init__(self) -> None:
        for f in fields(self):
            check, value = f.metadata.get("check"), getattr(self, f.name)
            if check is not None and not check.ok(value):
                raise ValueError(f"{type(self).__name__}.{f.name}: expected {check.expected}, got {value!r}")
        self.validate()

    def validate(self) -> None:
        """Checks across fields (raise ValueError naming them); none by default."""

    @classmethod
    def from_kwargs(cls, **kwargs) -> BackendSettings:
        """The settings with ``kwargs`` replacing defaults; an unknown name is refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown settings {unknown}; expected some of {sorted(known)}")
        return cls(**kwargs)

    def replaced(self, **kwargs) -> BackendSettings:
        """These settings with ``kwargs`` replaced (validated as :meth:`from_kwargs`)."""
        return self.from_kwargs(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **kwargs})


# ---- Caches keyed by tensor identity and version ----

class TensorStamp:
    """What tells that a tensor is still the one seen before, without reading its values: the
    tensor itself (a weak reference, so that a new tensor at a reused address or ``id`` is not
    taken for it), its in-place version counter (``_version``), storage address, shape and dtype."""

    __slots__ = ("_ref", "_key")

    def __init__(self, t: Tensor) -> None:
        self._ref = weakref.ref(t)
        self._key = self._state(t)

    @staticmethod
    def _state(t: Tensor) -> tuple:
        return t._version, t.data_ptr(), t.shape, t.dtype, t.device

    def matches(self, t) -> bool:
        return isinstance(t, Tensor) and self._ref() is t and self._state(t) == self._key

    @property
    def gone(self) -> bool:
        """The tensor no longer exists."""
        return self._ref() is None


class TensorMemo:
    """One value derived from some tensors (and a plain ``extra`` key), held while they are the
    same, unchanged tensors (:class:`TensorStamp`): e.g. a texture's validity or its conversion."""

    __slots__ = ("_stamps", "_extra", "value")

    def __init__(self) -> None:
        self._stamps: tuple[TensorStamp, ...] = ()
        self._extra = None
        self.value = None

    def holds(self, tensors: tuple, extra=None) -> bool:
        return (len(self._stamps) == len(tensors) > 0 and self._extra == extra
                and all(s.matches(t) for s, t in zip(self._stamps, tensors)))

    def store(self, tensors: tuple, value, extra=None):
        self._stamps, self._extra, self.value = tuple(TensorStamp(t) for t in tensors), extra, value
        return value

    @property
    def gone(self) -> bool:
        """One of the tensors it was stored for no longer exists (it can never hold again)."""
        return any(st.gone for st in self._stamps)


class TensorCache:
    """Values derived from a tensor (or a tuple of tensors) each, for up to ``capacity`` of them
    at once (the least recently used goes first): :class:`TensorMemo` for a loop that alternates
    between a few tensors, e.g. the fits of several categories, each step rendering every
    category's texture. An entry is reused while its tensors are the same, unchanged tensors
    (:class:`TensorStamp`) and dropped once one of them is gone."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._memos: list[TensorMemo] = []

    def get(self, tensors: Tensor | tuple, make: Callable[[], Any], extra=None):
        """The value for ``tensors`` (and the plain key ``extra``), made by ``make()`` when not
        held (nothing is stored when ``make`` raises)."""
        key = tensors if isinstance(tensors, tuple) else (tensors,)
        for i, memo in enumerate(self._memos):
            if memo.holds(key, extra):
                self._memos.append(self._memos.pop(i))
                return memo.value
        value = make()
        memo = TensorMemo()
        memo.store(key, value, extra)
        self._memos = ([m for m in self._memos if not m.gone] + [memo])[-self.capacity:]
        return value

    def __len__(self) -> int:
        return len(self._memos)


class CheckOnce:
    """A value check of tensors (e.g. :func:`check_texture`), remembering the last arguments it
    passed.

    The finiteness scans cost more than a render at the paper's size (a texture of 7 x 256 x 256
    x 128 values; a 128 x 80 x 100 feature map), and inference renders one
    texture and one feature map hundreds of times: the tensor arguments are checked again only
    when one is another tensor or was changed in place (:class:`TensorMemo`), or when the other
    arguments differ. The last ``capacity`` argument sets that passed are remembered
    (:class:`TensorCache`), so a loop alternating between a few textures (the fits of several
    categories) scans each once.
    """

    def __init__(self, check, capacity: int = 16) -> None:
        self._check = check
        self._valid = TensorCache(capacity)

    def __call__(self, *args) -> None:
        tensors = tuple(a for a in args if isinstance(a, Tensor))
        rest = tuple(a for a in args if not isinstance(a, Tensor))
        self._valid.get(tensors, lambda: self._check(*args) or True, rest)


class TextureCheck(CheckOnce):
    """:func:`check_texture` once per texture version; the channel count (cheap) on every call,
    so that alternating verbs with and without a feature map do not rescan the texture."""

    def __init__(self) -> None:
        super().__init__(check_texture)

    def __call__(self, texture: Tensor, n_channels: int | None = None) -> None:
        super().__call__(texture)
        if n_channels is not None and texture.shape[-1] != n_channels:
            check_texture(texture, n_channels)  # raises the shared message


# ---- The base class of the backends ----

class BackendRenderer:
    """What a backend inherits: settings, the shared checks and the default verbs.

    A subclass sets ``backend`` and ``Settings`` and implements :meth:`render`; it may override
    :meth:`similarity` and :meth:`gbuffer` with passes of its own (they must agree with the
    defaults: tests/test_renderer_contract.py).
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

    @property
    def closed_meshes(self) -> bool:
        """Whether open meshes are refused (the silhouette of an open edge is not handled)."""
        return True

    def check_inputs(self, verts: Tensor, faces: Tensor, uv: Tensor, camera: Camera) -> int | None:
        """The mesh and camera checks of every verb; returns the batch size B (None: unbatched)."""
        check_mesh(verts, faces, uv, closed=self.closed_meshes)
        B = batch_size(verts, camera)
        check_camera(camera, self.height, self.width, B, verts)
        return B

    def render(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        raise NotImplementedError(f"{type(self).__name__} must implement render")

    def similarity(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput:
        """The default: :func:`compose_similarity` of :meth:`render` (``foreground``: whether the
        caller needs the FG decision; it costs nothing extra here, so it is always computed)."""
        check_mode(mode, margin)
        self.check_feature_map(feature_map, background, self.height, self.width)
        self.check_texture(texture, feature_map.shape[0])
        return compose_similarity(self.render(verts, faces, uv, texture, camera, background), feature_map,
                                  background, mode, margin)

    def gbuffer(self, verts: Tensor, faces: Tensor, uv: Tensor, camera: Camera) -> GBuffer:
        """The default: the G-buffer fields of :meth:`render` with a blank texture (no gradients)."""
        with torch.no_grad():
            out = self.render(verts, faces, uv, torch.zeros(1, 1, 1, 1, device=verts.device), camera)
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
    """
    f = feature_map.to(out.features)
    c = torch.einsum("chw,c->hw", f, background.to(f))  # [H, W]
    d = (f * out.features).sum(-3)  # [..., H, W]
    compete = c - out.mask * margin if margin else c
    score = torch.maximum(d, compete) if mode == "max" else d
    foreground = (out.face >= 0) & (d.detach() > compete.detach())
    return SimilarityOutput(score, foreground, out.mask, 1.0 - score.mean(dim=(-2, -1)))


def check_mode(mode: str, margin: float = 0.0) -> None:
    """A ValueError unless ``mode`` is one of :data:`MODES` and ``margin`` a finite number >= 0
    (used by the ``"max"`` mode only)."""
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    if not (math.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin: expected a finite number >= 0, got {margin}")


def render_background(background: Tensor | None, texture: Tensor) -> Tensor:
    """``render``'s background vector: zeros of the texture's channels when None, else checked."""
    C = texture.shape[-1]
    if background is None:
        return torch.zeros(C, dtype=texture.dtype, device=texture.device)
    check_background(background, C)
    return background


# ---- Batching ----

def batch_size(verts: Tensor, camera: Camera) -> int | None:
    """B when verts or camera are batched, None for a single render."""
    sizes = set()
    if verts.dim() == 3:
        sizes.add(verts.shape[0])
    if len(camera.batch_shape) == 1:
        sizes.add(camera.batch_shape[0])
    if len(sizes) > 1:
        sizes.discard(1)  # a batch of 1 broadcasts against any B
    if len(sizes) > 1:
        raise ValueError(f"verts batch {verts.shape[0]} and camera batch {tuple(camera.batch_shape)} differ")
    return sizes.pop() if sizes else None


def split_batch(verts: Tensor, camera: Camera, batch: int | None) -> list[tuple[Tensor, Camera]]:
    """The (verts [V, 3], camera of batch shape []) of each element of a call of ``batch`` elements
    (:func:`batch_size`; None: the one unbatched element); a batch of 1 broadcasts."""
    items = []
    for i in range(batch or 1):
        v = verts[i if verts.shape[0] > 1 else 0] if verts.dim() == 3 else verts
        cam = camera.index(i if camera.batch_shape[0] > 1 else 0) if len(camera.batch_shape) == 1 else camera
        items.append((v, cam))
    return items


def join_batch(outputs: list, batch: int | None):
    """One output (a NamedTuple) of per-element outputs: fields stacked along a new leading batch
    dimension, or the lone element's output when ``batch`` is None."""
    if batch is None:
        return outputs[0]
    return type(outputs[0])(*(None if x[0] is None else torch.stack(x) for x in zip(*outputs)))


def unbatch(batch: int | None, out):
    """The inverse of a leading batch of one for an unbatched call (``batch`` None)."""
    return out if batch is not None else type(out)(*(None if t is None else t[0] for t in out))


# ---- Input validation, shared by every backend ----

def _fail(name: str, expected: str, got) -> None:
    raise ValueError(f"{name}: expected {expected}, got {got}")


FLOATS = (torch.float16, torch.float32, torch.float64)  # what both backends convert (not bfloat16)


def _check_float(name: str, t: Tensor) -> None:
    if t.dtype not in FLOATS:
        _fail(name, "a float16, float32 or float64 tensor", t.dtype)


ZERO_AREA = 1e-12  # a face is degenerate when its area is <= ZERO_AREA * the mean face area

# id(faces) -> (its TensorStamp, closed) when its topology was last found valid: the same faces
# tensor is rendered every optimisation step.
_TOPOLOGY_OK: dict[int, tuple[TensorStamp, bool]] = {}


def boundary_edges(faces: Tensor) -> int:
    """How many undirected edges of ``faces`` [F, 3] belong to exactly one face (0: closed mesh)."""
    f = faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = torch.stack([e.min(1).values, e.max(1).values], 1)
    _, counts = torch.unique(e, dim=0, return_counts=True)
    return int((counts == 1).sum())


def check_topology(faces: Tensor, closed: bool = True) -> None:
    """Faces with a repeated index are refused; with ``closed``, so is an open mesh (an edge of
    only one face). Cached per faces tensor and version (:class:`TensorStamp`)."""
    seen = _TOPOLOGY_OK.get(id(faces))
    if seen is not None and seen[0].matches(faces) and (seen[1] or not closed):
        return
    f = faces.long()
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    if bool(repeated.any()):
        i = int(repeated.nonzero()[0, 0])
        _fail("faces", "three distinct vertex indices per face",
              f"{int(repeated.sum())} face(s) with a repeated index, e.g. face {i} = {to_list(f[i])}")
    if closed:
        n = boundary_edges(f)
        if n:
            _fail("faces", "a closed mesh (every edge shared by two faces)", f"{n} boundary edge(s)")
    if len(_TOPOLOGY_OK) > 64:  # forget tensors that are gone
        for k in [k for k, (stamp, _) in _TOPOLOGY_OK.items() if stamp.gone]:
            del _TOPOLOGY_OK[k]
    _TOPOLOGY_OK[id(faces)] = (TensorStamp(faces), bool(closed))


def check_face_areas(verts: Tensor, faces: Tensor) -> None:
    """Refuse zero-area faces: area <= ZERO_AREA * mean face area (per mesh of a batch)."""
    with torch.no_grad():
        v = verts.detach()
        v = v if v.dim() == 3 else v[None]
        f = faces.long()
        a, b, c = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
        area = torch.linalg.cross(b - a, c - a, dim=-1).norm(dim=-1)  # 2x the area, [B, F]
        bad = area <= ZERO_AREA * area.mean(-1, keepdim=True)
        if bool(bad.any()):
            i = int(bad.nonzero()[0, 1])
            _fail("faces", f"faces of non-zero area (> {ZERO_AREA:g} x the mean face area)",
                  f"{int(bad.sum())} zero-area face(s), e.g. face {i} = {to_list(f[i])}")


def check_mesh(verts: Tensor, faces: Tensor, uv: Tensor, closed: bool = True) -> None:
    """Raise ValueError naming the argument when the mesh inputs are malformed.

    Besides shapes, dtypes, finiteness and index ranges: faces must have three distinct indices
    and non-zero area, and (``closed``, the default) form a closed mesh."""
    for name, t in (("verts", verts), ("faces", faces), ("uv", uv)):
        if not isinstance(t, Tensor):
            _fail(name, "a torch.Tensor", type(t).__name__)
    if verts.dim() not in (2, 3) or verts.shape[-1] != 3:
        _fail("verts", "shape [V, 3] or [B, V, 3]", tuple(verts.shape))
    if verts.dtype != torch.float32:
        _fail("verts", "a floating-point tensor of float32 positions (cast with .float())", verts.dtype)
    if not bool(torch.isfinite(verts).all()):
        _fail("verts", "finite values", "NaN or inf")
    if faces.dim() != 2 or faces.shape[-1] != 3:
        _fail("faces", "shape [F, 3]", tuple(faces.shape))
    if faces.dtype not in (torch.int32, torch.int64):
        _fail("faces", "an integer tensor (int32 or int64)", faces.dtype)
    if faces.shape[0] == 0:
        _fail("faces", "at least one face", "0 faces")
    V = verts.shape[-2]
    if int(faces.min()) < 0 or int(faces.max()) >= V:
        _fail("faces", f"indices in [0, {V})", f"range [{int(faces.min())}, {int(faces.max())}]")
    if uv.dim() != 2 or uv.shape[0] != V or uv.shape[1] not in (2, 3):
        _fail("uv", f"shape [{V}, 2] (uv) or [{V}, 3] (template positions)", tuple(uv.shape))
    _check_float("uv", uv)
    if not bool(torch.isfinite(uv).all()):
        _fail("uv", "finite values", "NaN or inf")
    if uv.shape[1] == 2 and (float(uv.min()) < 0.0 or float(uv.max()) > 1.0):
        _fail("uv", "values in [0, 1]", f"range [{float(uv.min()):.4g}, {float(uv.max()):.4g}]")
    if uv.shape[1] == 3 and bool((uv.norm(dim=-1) < 1e-8).any()):
        _fail("uv", "non-zero template positions (their direction gives the polar uv)", "a zero row")
    check_topology(faces, closed)
    check_face_areas(verts, faces)


def check_texture(texture: Tensor, n_channels: int | None = None) -> None:
    if not isinstance(texture, Tensor):
        _fail("texture", "a torch.Tensor", type(texture).__name__)
    if texture.dim() != 4 or texture.shape[1] != texture.shape[2]:
        _fail("texture", "shape [b, q, q, C]", tuple(texture.shape))
    if texture.shape[0] < 1 or texture.shape[1] < 1:
        _fail("texture", "shape [b, q, q, C] with b >= 1 view bins and q >= 1 texels per side",
              tuple(texture.shape))
    C = texture.shape[-1]
    if not 1 <= C <= MAX_CHANNELS:
        _fail("texture", f"1..{MAX_CHANNELS} channels", C)
    if n_channels is not None and C != n_channels:
        _fail("texture", f"{n_channels} channels to match the feature map", C)
    _check_float("texture", texture)
    # One reduction without a temporary the size of a paper texture (58 M values): NaN propagates
    # through aminmax, and the bound keeps every product of features finite in float32.
    lo, hi = (float(x) for x in torch.aminmax(texture.detach()))
    if not (math.isfinite(lo) and math.isfinite(hi)):
        _fail("texture", "finite values", "NaN or inf")
    if max(-lo, hi) > MAX_FEATURE:
        _fail("texture", f"values of magnitude <= {MAX_FEATURE:g} (unit features)", f"range [{lo:.4g}, {hi:.4g}]")


def check_feature_map(feature_map: Tensor, background: Tensor, height: int, width: int) -> None:
    if not isinstance(feature_map, Tensor) or feature_map.dim() != 3:
        _fail("feature_map", "a tensor of shape [C, H, W]", getattr(feature_map, "shape", type(feature_map)))
    if tuple(feature_map.shape[1:]) != (height, width):
        _fail("feature_map", f"spatial size {(height, width)} of the renderer", tuple(feature_map.shape[1:]))
    if not isinstance(background, Tensor) or tuple(background.shape) != (feature_map.shape[0],):
        _fail("background", f"shape [{feature_map.shape[0]}]", getattr(background, "shape", type(background)))
    if feature_map.shape[0] < 1:
        _fail("feature_map", "at least 1 channel", tuple(feature_map.shape))
    for name, t in (("feature_map", feature_map), ("background", background)):
        _check_float(name, t)
        if not bool(torch.isfinite(t).all()):
            _fail(name, "finite values", f"{int((~torch.isfinite(t)).sum())} NaN or inf value(s)")
        if float(t.detach().abs().max()) > MAX_FEATURE:
            _fail(name, f"values of magnitude <= {MAX_FEATURE:g} (unit features)",
                  f"max |value| {float(t.detach().abs().max()):.4g}")


def check_background(background: Tensor, n_channels: int) -> None:
    """``render``'s optional background vector: [C] finite floats."""
    if not isinstance(background, Tensor) or tuple(background.shape) != (n_channels,):
        _fail("background", f"shape [{n_channels}] to match the texture",
              getattr(background, "shape", type(background)))
    _check_float("background", background)
    if background.numel() and (not bool(torch.isfinite(background).all())
                               or float(background.detach().abs().max()) > MAX_FEATURE):
        _fail("background", f"finite floating-point values of magnitude <= {MAX_FEATURE:g}", background)


def check_camera_outside(camera: Camera, verts: Tensor) -> None:
    """Refuse a camera centre strictly inside the axis-aligned bounding box of the vertices
    (object frame, per mesh of a batch): it sees the object from inside."""
    with torch.no_grad():
        v = verts.detach()
        v = v if v.dim() == 3 else v[None]  # [B or 1, V, 3]
        c = camera.center().detach().to(v.dtype).reshape(-1, 1, 3)  # [B or 1, 1, 3]
        lo, hi = v.min(1, keepdim=True).values, v.max(1, keepdim=True).values
        inside = ((c > lo) & (c < hi)).all(-1).reshape(-1)
        if bool(inside.any()):
            i = int(inside.nonzero()[0, 0])
            d = camera.distance.detach().reshape(-1)
            _fail("camera.distance", "a camera centre outside the object (its vertices' bounding box "
                  f"[{to_list(lo[min(i, lo.shape[0] - 1), 0])}, {to_list(hi[min(i, hi.shape[0] - 1), 0])}])",
                  f"distance {float(d[min(i, d.numel() - 1)]):.4g}, centre {to_list(c[min(i, c.shape[0] - 1), 0])}")


def check_camera(camera: Camera, height: int, width: int, batch: int | None, verts: Tensor | None = None) -> None:
    """The camera's type, size and batch; with ``verts``, also that it is outside the object."""
    if not isinstance(camera, Camera):
        _fail("camera", "an ntdm.camera.Camera", type(camera).__name__)
    if (camera.height, camera.width) != (height, width):
        _fail("camera", f"image size {(height, width)} of the renderer", (camera.height, camera.width))
    for name in ("azimuth", "elevation", "theta", "distance", "principal"):
        if getattr(camera, name).dtype != torch.float32:
            _fail(f"camera.{name}", "a float32 tensor (Camera.from_pose makes them)", getattr(camera, name).dtype)
    shape = camera.batch_shape
    if len(shape) > 1 or (batch is not None and len(shape) == 1 and shape[0] not in (1, batch)):
        _fail("camera", f"batch shape [] or [{batch}]", tuple(shape))
    if not bool(torch.isfinite(camera.distance).all()) or bool((camera.distance <= 0).any()):
        _fail("camera.distance", "positive finite values", camera.distance)
    if verts is not None:
        check_camera_outside(camera, verts)
