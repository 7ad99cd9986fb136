"""Neural textures ``Theta[b, q, q, C]`` and their per-view-bin coefficients (paper Eq. 3-4).

A surface point with unit normal ``n`` seen along the unit direction ``d`` has the feature
``F'(x) = sum_b alpha_b Theta_b(u, v)`` with ``alpha_b = softmax_b(T * dot(d, R_b n))``.
``R_b`` are fixed rotations: the identity (the "single view bin" of the ablation, which keeps
the bin direction along the normal) and ``b - 1`` rotations by 60 degrees about horizontal axes
spread evenly in azimuth, so every bin is 60 degrees from the identity (paper Sec. 4, "rotation
vectors with 60-degree angular distance from each other").

Sign of ``d``: we take ``d`` from the surface point towards the camera, so that a surface facing
the camera has ``dot(d, n) = 1`` and weighs the identity bin most. (The paper writes "from camera
location to surface point"; with that sign a frontal surface would weigh the identity bin least.)

Texture addressing, shared by every backend: ``Theta[bin, row, col, channel]`` with u along the
columns and v along the rows, texel centres at ``(i + 0.5) / q``, bilinear filtering, wrapping in
u (the polar seam) and clamping in v (the poles).

This module is the torch reference; the Mitsuba integrator evaluates the same formulas in Dr.Jit
and its tests compare against these functions.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

N_BINS = 7
TEMPERATURE = 5.0
BIN_ANGLE = math.pi / 3


def _axis_angle(axis: Tensor, angle: float) -> Tensor:
    """Rodrigues: unit axis [3] and angle -> rotation [3, 3]."""
    x, y, z = axis.tolist()
    K = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def bin_rotations(n_bins: int = N_BINS, angle: float = BIN_ANGLE) -> Tensor:
    """The fixed rotations ``R_b`` [b, 3, 3] (float32): identity first, then ``b - 1`` tilts."""
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    mats = [torch.eye(3, dtype=torch.float64)]
    for k in range(n_bins - 1):
        phi = 2.0 * math.pi * k / (n_bins - 1)
        mats.append(_axis_angle(torch.tensor([math.cos(phi), math.sin(phi), 0.0]), angle))
    return torch.stack(mats).float()


def view_coefficients(normals: Tensor, view_dirs: Tensor, rotations: Tensor, temperature: float = TEMPERATURE) -> Tensor:
    """``alpha_b = softmax_b(T * dot(d, R_b n))``.

    normals, view_dirs: [..., 3] unit vectors in the object frame (d from surface to camera);
    rotations: [b, 3, 3]. Returns [..., b], summing to 1 over b.
    """
    rotated = torch.einsum("bij,...j->...bi", rotations.to(normals), normals)
    return torch.softmax(temperature * (rotated * view_dirs.unsqueeze(-2)).sum(-1), dim=-1)


def sample_texture(texture: Tensor, uv: Tensor) -> Tensor:
    """Bilinear lookup of every bin: texture [b, q, q, C], uv [N, 2] -> [N, b, C].

    u wraps (the polar seam), v clamps (the poles); differentiable in texture and uv.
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


def shade(texture: Tensor, uv: Tensor, normals: Tensor, view_dirs: Tensor, temperature: float = TEMPERATURE) -> Tensor:
    """View-dependent feature ``F' = sum_b alpha_b Theta_b(uv)``: [N, C] for N surface samples."""
    rotations = bin_rotations(texture.shape[0])
    alpha = view_coefficients(normals, view_dirs, rotations, temperature)  # [N, b]
    return torch.einsum("nb,nbc->nc", alpha.to(texture.dtype), sample_texture(texture, uv))
