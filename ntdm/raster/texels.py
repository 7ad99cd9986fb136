"""``F'`` by texel gathering: the addressing of ntdm.textures without touching the whole texture.

``ntdm.textures.sample_texture`` pads and permutes the full texture on every call (at the paper's
b = 7, q = 256, C = 128 that is a 236 MB copy, ~0.25 s on one core) before ``grid_sample``. Here
the 4 bilinear texels of each of the b bins are gathered directly and weighted by
``alpha_b * bilinear weight`` in one ``embedding_bag`` (a sum of 4b weighted texture rows per
sample), so the cost is ~ N * 4b * C and no [N, b, C] intermediate is materialised. Addressing is
identical (tests compare with ``ntdm.textures.shade``): texel centres at ``(i + 0.5) / q``, u
wraps (the polar seam), v clamps to the border texels (the poles). Gradients reach the texture,
the uv and the view coefficients (normals and view directions).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.textures import bin_rotations, view_coefficients


def bilinear_taps(uv: Tensor, q: int) -> tuple[Tensor, Tensor]:
    """Texel indices [N, 4] (row * q + col) and bilinear weights [N, 4] of uv [N, 2]."""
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


def shade(texture: Tensor, uv: Tensor, normals: Tensor, view_dirs: Tensor, temperature: float) -> Tensor:
    """``F' = sum_b alpha_b Theta_b(uv)`` [N, C]; same arguments as ``ntdm.textures.shade``."""
    b, q, _, C = texture.shape
    if uv.shape[0] == 0:
        return texture.new_zeros(0, C)
    alpha = view_coefficients(normals, view_dirs, bin_rotations(b).to(normals), temperature)  # [N, b]
    idx, w = bilinear_taps(uv, q)  # [N, 4]
    bins = torch.arange(b, device=idx.device).view(1, b, 1) * (q * q)
    taps = (idx.unsqueeze(1) + bins).reshape(-1, 4 * b)  # [N, 4b] rows of the flat texture
    weights = (alpha.unsqueeze(-1) * w.unsqueeze(1)).reshape(-1, 4 * b).to(texture.dtype)
    return F.embedding_bag(taps, texture.reshape(b * q * q, C), per_sample_weights=weights, mode="sum")
