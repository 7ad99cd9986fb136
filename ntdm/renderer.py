"""The renderer interface shared by the Mitsuba and the rasterization backends.

``make_renderer(backend, height, width, **settings)`` returns an object with three verbs, all
torch-in / torch-out and differentiable in the vertex positions (and so in anything upstream:
pose, shape latent, scale):

- ``render(verts, faces, uv, texture, camera, background=None) -> RenderOutput``: the feature
  image ``F'`` of the textured mesh, its coverage (amodal mask) and a G-buffer;
- ``similarity(verts, faces, uv, texture, camera, feature_map, background, mode="max")
  -> SimilarityOutput``: the per-pixel render-and-compare score of the paper's reconstruction
  loss, ``max(f.F', f.beta)`` on the object (``mode="plain"``: ``f.F'``) and ``f.beta`` off it;
- ``gbuffer(verts, faces, uv, camera) -> GBuffer``: uv, normal, depth, face and hit mask
  (no gradients), for training.

Inputs (object frame, see ntdm.camera for the convention):
    verts    [V, 3] or [B, V, 3] float32 vertex positions
    faces    [F, 3] int64, counter-clockwise seen from outside; a closed mesh (the raster setting
             ``closed=False`` lifts that) without repeated indices or zero-area faces
    uv       [V, 2] per-vertex texture coordinates in [0, 1], interpolated linearly; or
             [V, 3] template positions whose polar (u, v) is computed per sample (seam-free,
             see ntdm.template)
    texture  [b, q, q, C] neural texture, b view bins (ntdm.textures)
    camera   ntdm.camera.Camera, batch shape [] or [B]; its centre outside the vertices' bounding box
    feature_map [C, H, W] unit image features; background [C] the background vector beta
Outputs gain a leading batch dimension B when verts or camera are batched.
"""
from __future__ import annotations

import importlib
import math
import weakref
from typing import NamedTuple, Protocol

import torch
from torch import Tensor

from ntdm.camera import Camera

MAX_CHANNELS = 256
MAX_FEATURE = 1e6  # |texture|, |feature map|, |background| bound: products of 256 channels stay finite


class GBuffer(NamedTuple):
    """Per-pixel surface attributes of the first hit; off-object pixels hold the fill values."""

    uv: Tensor  # [..., H, W, 2] texture coordinates (0 off-object)
    normal: Tensor  # [..., H, W, 3] unit shading normal, object frame (0 off-object)
    depth: Tensor  # [..., H, W] distance along the viewing axis (0 off-object)
    face: Tensor  # [..., H, W] int64 face index (-1 off-object)
    hit: Tensor  # [..., H, W] bool, the pixel centre's ray hits the mesh


class RenderOutput(NamedTuple):
    features: Tensor  # [..., C, H, W] pixel-averaged F' (background vector off-object)
    mask: Tensor  # [..., H, W] float coverage in [0, 1] (amodal mask), differentiable
    uv: Tensor  # [..., H, W, 2]
    normal: Tensor  # [..., H, W, 3]
    depth: Tensor  # [..., H, W]
    face: Tensor  # [..., H, W] int64, -1 off-object


class SimilarityOutput(NamedTuple):
    score: Tensor  # [..., H, W] pixel-averaged similarity, differentiable
    foreground: Tensor  # [..., H, W] bool: object pixel whose texture beats the background
    mask: Tensor  # [..., H, W] float coverage (amodal mask)
    loss: Tensor  # [...] reconstruction loss 1 - mean(score)


class Renderer(Protocol):
    backend: str
    height: int
    width: int

    def render(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput: ...

    def similarity(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max") -> SimilarityOutput: ...

    def gbuffer(self, verts: Tensor, faces: Tensor, uv: Tensor, camera: Camera) -> GBuffer: ...


_BACKENDS = {
    "mitsuba": "ntdm.mi_integrator.renderer:MitsubaRenderer",
    "raster": "ntdm.raster.renderer:RasterRenderer",
}


def backends() -> tuple[str, ...]:
    return tuple(_BACKENDS)


def make_renderer(backend: str, height: int, width: int, **settings) -> Renderer:
    """Build a renderer of ``height x width`` pixels; ``settings`` go to the backend's settings."""
    if backend not in _BACKENDS:
        raise ValueError(f"unknown renderer backend {backend!r}; expected one of {sorted(_BACKENDS)}")
    if int(height) < 1 or int(width) < 1:
        raise ValueError(f"image size must be positive, got height={height}, width={width}")
    module, cls = _BACKENDS[backend].split(":")
    return getattr(importlib.import_module(module), cls)(int(height), int(width), **settings)


# ---- Input validation, shared by both backends ----

def _fail(name: str, expected: str, got) -> None:
    raise ValueError(f"{name}: expected {expected}, got {got}")


FLOATS = (torch.float16, torch.float32, torch.float64)  # what both backends convert (not bfloat16)


def _check_float(name: str, t: Tensor) -> None:
    if t.dtype not in FLOATS:
        _fail(name, "a float16, float32 or float64 tensor", t.dtype)


ZERO_AREA = 1e-12  # a face is degenerate when its area is <= ZERO_AREA * the mean face area

# id(faces) -> (weak reference to faces, its _version, closed) when its topology was last found
# valid: the same faces tensor is rendered every optimisation step; an in-place change bumps
# _version, and the weak reference tells a reused id from the same tensor.
_TOPOLOGY_OK: dict[int, tuple[weakref.ref, int, bool]] = {}


def boundary_edges(faces: Tensor) -> int:
    """How many undirected edges of ``faces`` [F, 3] belong to exactly one face (0: closed mesh)."""
    f = faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = torch.stack([e.min(1).values, e.max(1).values], 1)
    _, counts = torch.unique(e, dim=0, return_counts=True)
    return int((counts == 1).sum())


def check_topology(faces: Tensor, closed: bool = True) -> None:
    """Faces with a repeated index are refused; with ``closed``, so is an open mesh (an edge of
    only one face). Cached per faces tensor and version (weak reference, see ``_TOPOLOGY_OK``)."""
    seen = _TOPOLOGY_OK.get(id(faces))
    if seen is not None and seen[0]() is faces and seen[1] == faces._version and (seen[2] or not closed):
        return
    f = faces.long()
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    if bool(repeated.any()):
        i = int(repeated.nonzero()[0, 0])
        _fail("faces", "three distinct vertex indices per face",
              f"{int(repeated.sum())} face(s) with a repeated index, e.g. face {i} = {f[i].tolist()}")
    if closed:
        n = boundary_edges(f)
        if n:
            _fail("faces", "a closed mesh (every edge shared by two faces)", f"{n} boundary edge(s)")
    if len(_TOPOLOGY_OK) > 64:  # forget tensors that are gone
        for k in [k for k, (ref, _, _) in _TOPOLOGY_OK.items() if ref() is None]:
            del _TOPOLOGY_OK[k]
    _TOPOLOGY_OK[id(faces)] = (weakref.ref(faces), faces._version, bool(closed))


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
                  f"{int(bad.sum())} zero-area face(s), e.g. face {i} = {f[i].tolist()}")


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
        _fail("background", f"shape [{n_channels}] to match the texture", getattr(background, "shape", type(background)))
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
                  f"[{lo[min(i, lo.shape[0] - 1), 0].tolist()}, {hi[min(i, hi.shape[0] - 1), 0].tolist()}])",
                  f"distance {float(d[min(i, d.numel() - 1)]):.4g}, centre {c[min(i, c.shape[0] - 1), 0].tolist()}")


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
