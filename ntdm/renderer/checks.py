"""Input checks shared by every backend: each raises ValueError naming the argument, what was
expected and what came (``"faces: expected shape [F, 3], got (4, 2)"``).

:class:`~ntdm.renderer.contract.BackendRenderer` runs them on every verb; the value scans of a
texture and a feature map run once per tensor version (:class:`TextureCheck`,
:class:`~ntdm.renderer.memo.CheckOnce`), and a faces tensor's topology once per version.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.io import to_list
from ntdm.renderer.memo import CheckOnce, TensorCache

MAX_CHANNELS = 256
MAX_FEATURE = 1e6  # |texture|, |feature map|, |background| bound: products of 256 channels stay finite
MODES = ("max", "plain")

def _fail(name: str, expected: str, got) -> None:
    raise ValueError(f"{name}: expected {expected}, got {got}")


FLOATS = (torch.float16, torch.float32, torch.float64)  # what both backends convert (not bfloat16)


def _check_float(name: str, t: Tensor) -> None:
    if t.dtype not in FLOATS:
        _fail(name, "a float16, float32 or float64 tensor", t.dtype)


FACE_DTYPES = (torch.int64, torch.int32)  # int32 faces are converted by the backends
ZERO_AREA = 1e-12  # a face is degenerate when its area is <= ZERO_AREA * the mean face area

# Faces tensors whose topology was found valid (value: the ``closed`` it was checked for): the same
# faces tensor is rendered every optimisation step.
_TOPOLOGY_OK = TensorCache(64)


def boundary_edges(faces: Tensor) -> int:
    """How many undirected edges of ``faces`` [F, 3] belong to exactly one face (0: closed mesh)."""
    f = faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = torch.stack([e.min(1).values, e.max(1).values], 1)
    _, counts = torch.unique(e, dim=0, return_counts=True)
    return int((counts == 1).sum())


def check_topology(faces: Tensor, closed: bool = True) -> None:
    """Faces with a repeated index are refused; with ``closed``, so is an open mesh (an edge of
    only one face). Checked once per faces tensor and version (:class:`~ntdm.renderer.memo.TensorCache`)."""
    _TOPOLOGY_OK.get(faces, lambda: _check_topology(faces, closed), bool(closed))


def _check_topology(faces: Tensor, closed: bool) -> None:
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


def check_mesh(verts: Tensor, faces: Tensor, template: Tensor, closed: bool = True) -> None:
    """Raise ValueError naming the argument when the mesh inputs are malformed.

    Besides shapes, dtypes, finiteness and index ranges: faces must have three distinct indices
    and non-zero area, and (``closed``, the default) form a closed mesh. Faces may be int64 or
    int32 (the backends convert int32 to int64; both render alike)."""
    for name, t in (("verts", verts), ("faces", faces), ("template", template)):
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
    if faces.dtype not in FACE_DTYPES:
        _fail("faces", "an int64 (or int32) tensor", faces.dtype)
    if faces.shape[0] == 0:
        _fail("faces", "at least one face", "0 faces")
    V = verts.shape[-2]
    if int(faces.min()) < 0 or int(faces.max()) >= V:
        _fail("faces", f"indices in [0, {V})", f"range [{int(faces.min())}, {int(faces.max())}]")
    if template.dim() != 2 or template.shape[0] != V or template.shape[1] not in (2, 3):
        _fail("template", f"shape [{V}, 3] (template positions) or [{V}, 2] (uv)", tuple(template.shape))
    _check_float("template", template)
    if not bool(torch.isfinite(template).all()):
        _fail("template", "finite values", "NaN or inf")
    if template.shape[1] == 2 and (float(template.min()) < 0.0 or float(template.max()) > 1.0):
        _fail("template", "uv values in [0, 1]", f"range [{float(template.min()):.4g}, {float(template.max()):.4g}]")
    if template.shape[1] == 3 and bool((template.norm(dim=-1) < 1e-8).any()):
        _fail("template", "non-zero template positions (their direction gives the polar uv)", "a zero row")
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


class TextureCheck(CheckOnce):
    """:func:`check_texture` once per texture version; the channel count (cheap) on every call,
    so that alternating verbs with and without a feature map do not rescan the texture."""

    def __init__(self) -> None:
        super().__init__(check_texture)

    def __call__(self, texture: Tensor, n_channels: int | None = None) -> None:
        super().__call__(texture)
        if n_channels is not None and texture.shape[-1] != n_channels:
            check_texture(texture, n_channels)  # raises the shared message

