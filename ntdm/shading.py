"""The shading model every backend shares: view bins, texture addressing, vertex normals.

A surface point with unit normal ``n`` seen along the unit direction ``d`` has the feature
(paper Eq. 3-4)

    F'(x) = sum_b alpha_b Theta_b(u, v),    alpha_b = softmax_b(T * dot(d, R_b n)).

- **View bins.** ``R_b`` are fixed rotations (:func:`bin_rotations`): the identity first (with
  one bin, the "single view bin" of the ablation) and ``b - 1`` rotations by 60 degrees about
  horizontal axes spread evenly in azimuth, so every bin is 60 degrees from the identity (paper
  Sec. 4, "rotation vectors with 60-degree angular distance from each other"). ``d`` points from
  the surface towards the camera, so a surface facing the camera has ``dot(d, n) = 1`` and weighs
  the identity bin most. (The paper writes "from camera location to surface point"; with that sign
  a frontal surface would weigh the identity bin least.)
- **Temperature** ``T`` (default :data:`TEMPERATURE`): a float, or a one-element tensor; a tensor
  that requires grad gets gradients through every function here (and, in the Mitsuba backend,
  through the Dr.Jit mirror).
- **Texture addressing** (docs/conventions.md): ``Theta[bin, row, col, channel]`` of shape
  ``[b, q, q, C]``, u along the columns and v along the rows, texel centres at ``(i + 0.5) / q``,
  bilinear filtering, u wraps (the polar seam), v clamps to the border texels (the poles).
- **Polar uv** of a point ``(x, y, z)`` of the template sphere (:func:`polar_uv`):
  ``u = atan2(y, x) / (2 pi) + 1/2``, ``v = acos(z / |p|) / pi``; a mesh may instead carry its
  own per-vertex uv, interpolated linearly (:func:`surface_uv`).
- **Shading normals**: smooth, angle-weighted vertex normals (:func:`vertex_normals`), the
  weighting of Mitsuba's ``recompute_vertex_normals``.

Two gathers of ``F'``: :func:`shade` (the backends' one: 4 bilinear taps of each of the b bins,
weighted by ``alpha_b`` times the bilinear weight, as one ``embedding_bag``, so that neither the
texture is copied nor an [N, b, C] intermediate made) and :func:`shade_reference` (a
``grid_sample`` of every bin, an independent implementation the tests compare with).

The Mitsuba backend evaluates the same model in Dr.Jit: ``ntdm/mi_integrator/shading_dr.py``
mirrors :func:`view_coefficients`, :func:`polar_uv`, :func:`surface_uv`, :func:`bilinear_taps`
and :func:`texel_terms` function for function under the same names (tests/test_shading.py holds
each to its torch twin). A change of the model is a change here and in that mirror.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.io import to_list

N_BINS = 7
TEMPERATURE = 5.0
BIN_ANGLE = math.pi / 3
# A point is on the polar axis when x^2 + y^2 <= POLAR_AXIS * |p|^2 (within ~1e-3 rad): there
# atan2 and acos have no finite derivative (float32 rounds z / |p| to 1 within ~3e-4 rad).
POLAR_AXIS = 1e-6


# ---- View bins ----

def _axis_angle(axis: Tensor, angle: float) -> Tensor:
    """Rodrigues: unit axis [3] and angle -> rotation [3, 3]."""
    x, y, z = to_list(axis)
    K = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=torch.float64, device=axis.device)
    return torch.eye(3, dtype=torch.float64, device=axis.device) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def bin_rotations(n_bins: int = N_BINS, angle: float = BIN_ANGLE) -> Tensor:
    """The fixed rotations ``R_b`` [b, 3, 3] (float32): identity first, then ``b - 1`` tilts."""
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    mats = [torch.eye(3, dtype=torch.float64)]
    for k in range(n_bins - 1):
        phi = 2.0 * math.pi * k / (n_bins - 1)
        mats.append(_axis_angle(torch.tensor([math.cos(phi), math.sin(phi), 0.0]), angle))
    return torch.stack(mats).float()


def view_coefficients(normals: Tensor, view_dirs: Tensor, rotations: Tensor,
                      temperature: float | Tensor = TEMPERATURE) -> Tensor:
    """``alpha_b = softmax_b(T * dot(d, R_b n))``.

    normals, view_dirs: [..., 3] unit vectors in one frame (d from surface to camera);
    rotations: [b, 3, 3] in that frame; temperature: a float or a one-element tensor.
    Returns [..., b], summing to 1 over b.

    >>> view_coefficients(torch.tensor([[0., 0., 1.]]), torch.tensor([[0., 0., 1.]]), bin_rotations(1))
    tensor([[1.]])
    """
    rotated = torch.einsum("bij,...j->...bi", rotations.to(normals), normals)
    return torch.softmax(temperature * (rotated * view_dirs.unsqueeze(-2)).sum(-1), dim=-1)


# ---- Texture coordinates ----

def polar_uv(points: Tensor, eps: float = 1e-12) -> Tensor:
    """Polar texture coordinates of points [..., 3] (any radius) -> [..., 2] in [0, 1]^2.

    ``u = atan2(y, x) / (2 pi) + 1/2`` (azimuth about z; the seam u = 0 = 1 is the -x half-plane),
    ``v = acos(z / |p|) / pi`` (0 at the north pole). Polar-axis guard: points on the axis
    (:data:`POLAR_AXIS`) get the same value but no gradient, since u is undefined there and v
    sits in the clamped border rows; without it their infinite derivative turns every gradient
    of a render that sees the pole into NaN.
    """
    axis = (points[..., 0] ** 2 + points[..., 1] ** 2 <= POLAR_AXIS * (points * points).sum(-1)).unsqueeze(-1)
    # The guard acts on the input: the backward of a where is a select, which stops the NaN that
    # the derivatives below make on the axis (a where on the output would multiply it by 0: NaN).
    x, y, z = torch.where(axis, points.detach(), points).unbind(-1)
    r = torch.sqrt(x * x + y * y + z * z).clamp_min(eps)
    u = torch.atan2(y, x) / (2.0 * math.pi) + 0.5
    v = torch.acos((z / r).clamp(-1.0, 1.0)) / math.pi
    return torch.stack([u, v], -1)


def surface_uv(attr: Tensor) -> Tensor:
    """Texture coordinates [..., 2] of an interpolated surface attribute [..., 2 or 3]: a given uv
    as it is, template positions through :func:`polar_uv` (seam-free: no vertex is split)."""
    return attr if attr.shape[-1] == 2 else polar_uv(attr)


# ---- Texel gathers ----

def bilinear_taps(uv: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """Texel indices [N, 4] (``row * q + col`` in one bin) and bilinear weights [N, 4] of uv [N, 2]
    in a q x q texture (``size`` = q): u wraps, v clamps to the border texels."""
    q = size
    x = torch.remainder(uv[:, 0], 1.0) * q - 0.5  # continuous column, wraps
    y = (uv[:, 1] * q - 0.5).clamp(0.0, q - 1.0)  # continuous row, border-clamped
    x0, y0 = torch.floor(x), torch.floor(y)
    fx, fy = x - x0, y - y0
    c0 = torch.remainder(x0.long(), q)
    c1 = torch.remainder(c0 + 1, q)
    r0 = y0.long().clamp(0, q - 1)
    r1 = (r0 + 1).clamp(max=q - 1)
    idx = torch.stack([r0 * q + c0, r0 * q + c1, r1 * q + c0, r1 * q + c1], -1)
    w = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)
    return idx, w


def texel_terms(uv: Tensor, normals: Tensor, view_dirs: Tensor, rotations: Tensor,
                temperature: float | Tensor, size: int) -> tuple[Tensor, Tensor]:
    """``F' = sum_j a_j Theta[t_j]`` as 4b terms per sample: texel indices ``t_j`` [N, 4b] into the
    flat ``[b * q * q]`` texels (bin-major, then the 4 taps) and coefficients ``a_j`` [N, 4b]
    (``alpha_b`` times the bilinear weight); uv [N, 2], normals / view_dirs [N, 3], rotations
    [b, 3, 3], ``size`` = q."""
    alpha = view_coefficients(normals, view_dirs, rotations, temperature)  # [N, b]
    b = alpha.shape[-1]
    idx, w = bilinear_taps(uv, size)  # [N, 4]
    bins = torch.arange(b, device=idx.device).view(1, b, 1) * (size * size)
    taps = (idx.unsqueeze(1) + bins).reshape(-1, 4 * b)
    coeffs = (alpha.unsqueeze(-1) * w.unsqueeze(1)).reshape(-1, 4 * b)
    return taps, coeffs


def shade(texture: Tensor, uv: Tensor, normals: Tensor, view_dirs: Tensor,
          temperature: float | Tensor = TEMPERATURE) -> Tensor:
    """``F' = sum_b alpha_b Theta_b(uv)`` [N, C] for N surface samples, by texel gathering.

    texture [b, q, q, C]; uv [N, 2]; normals, view_dirs [N, 3] in the frame of
    :func:`bin_rotations` (the object frame). Cost ~ N * 4b * C; gradients reach the texture, the
    uv, the normals, the view directions and a tensor temperature.
    """
    b, q, _, C = texture.shape
    if uv.shape[0] == 0:
        return texture.new_zeros(0, C)
    taps, coeffs = texel_terms(uv, normals, view_dirs, bin_rotations(b).to(normals), temperature, q)
    return F.embedding_bag(taps, texture.reshape(b * q * q, C), per_sample_weights=coeffs.to(texture.dtype),
                           mode="sum")


def sample_texture(texture: Tensor, uv: Tensor) -> Tensor:
    """Reference bilinear lookup of every bin: texture [b, q, q, C], uv [N, 2] -> [N, b, C].

    u wraps, v clamps; differentiable in texture and uv. Pads and permutes the whole texture on
    every call (a 236 MB copy at the paper's 7 x 256 x 256 x 128): for tests and small textures.
    """
    b, q, q2, C = texture.shape
    # One column of circular padding on each side makes the u-wrap a plain bilinear lookup.
    img = texture.permute(0, 3, 1, 2)  # [b, C, q, q]
    img = torch.cat([img[..., -1:], img, img[..., :1]], dim=-1)  # [b, C, q, q+2]
    u = torch.remainder(uv[:, 0], 1.0)
    v = uv[:, 1].clamp(0.0, 1.0)
    # Continuous texel coordinates -> normalised [-1, 1] of the padded image (align_corners=False).
    x = (u * q2 + 1.0) / (q2 + 2) * 2.0 - 1.0
    y = v * 2.0 - 1.0
    grid = torch.stack([x, y], -1).view(1, 1, -1, 2).expand(b, 1, -1, 2)
    out = F.grid_sample(img, grid.to(img.dtype), mode="bilinear", padding_mode="border", align_corners=False)
    return out[:, :, 0, :].permute(2, 0, 1)  # [N, b, C]


def shade_reference(texture: Tensor, uv: Tensor, normals: Tensor, view_dirs: Tensor,
                    temperature: float | Tensor = TEMPERATURE) -> Tensor:
    """:func:`shade` through :func:`sample_texture` (the reference the fast gather is tested on)."""
    alpha = view_coefficients(normals, view_dirs, bin_rotations(texture.shape[0]), temperature)  # [N, b]
    return torch.einsum("nb,nbc->nc", alpha.to(texture.dtype), sample_texture(texture, uv))


# ---- Shading normals ----

def vertex_normals(verts: Tensor, faces: Tensor) -> Tensor:
    """Smooth unit vertex normals [B, V, 3] of verts [B, V, 3], faces [F, 3] int64: face normals
    weighted by the corner angle, summed in a fixed order (bit-reproducible)."""
    tri = verts[:, faces]  # [B, F, 3, 3]
    fn = F.normalize(torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1), dim=-1)
    normals = torch.zeros_like(verts)
    for k in range(3):
        e1 = tri[:, :, (k + 1) % 3] - tri[:, :, k]
        e2 = tri[:, :, (k + 2) % 3] - tri[:, :, k]
        angle = torch.atan2(torch.cross(e1, e2, dim=-1).norm(dim=-1), (e1 * e2).sum(-1))
        normals = normals.index_add(1, faces[:, k], fn * angle.unsqueeze(-1))
    return F.normalize(normals, dim=-1)
