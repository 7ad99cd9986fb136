"""Where on the surface: texel positions on the template sphere, and random texel/pixel subsets.

Distances between surface points are measured on the unit template sphere (chord length between
the points whose polar uv, ntdm.shading.polar_uv, are the two texel or fragment coordinates).
Unlike a distance in (u, v) this is continuous across the u seam and does not blow up near the
poles.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor


def uv_to_sphere(uv: Tensor) -> Tensor:
    """Inverse of ntdm.shading.polar_uv on the unit sphere: uv [..., 2] -> points [..., 3]."""
    phi = (uv[..., 0] - 0.5) * (2.0 * math.pi)
    theta = uv[..., 1] * math.pi
    s = torch.sin(theta)
    return torch.stack([s * torch.cos(phi), s * torch.sin(phi), torch.cos(theta)], -1)


def texel_uv(size: int, stride: int = 1, dtype=torch.float32) -> Tensor:
    """uv of the texel centres ``((col + 0.5) / q, (row + 0.5) / q)``, rows major: [(q/stride)^2, 2].

    With ``stride > 1`` every ``stride``-th texel in u and v (offset ``stride // 2``).
    """
    idx = torch.arange(stride // 2, size, stride, dtype=dtype)
    c = (idx + 0.5) / size
    v, u = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def texel_flat_index(size: int, stride: int = 1) -> Tensor:
    """Flat indices ``row * q + col`` of the texels of :func:`texel_uv` (same order)."""
    idx = torch.arange(stride // 2, size, stride)
    return (idx[:, None] * size + idx[None, :]).reshape(-1)


def random_subset(candidates: Tensor, n: int, generator: torch.Generator) -> Tensor:
    """Up to ``n`` distinct entries of the 1-D tensor ``candidates``, in random order."""
    if candidates.numel() <= n:
        return candidates[torch.randperm(candidates.numel(), generator=generator)]
    return candidates[torch.randperm(candidates.numel(), generator=generator)[:n]]


def step_generator(seed: int, step: int, item: int) -> torch.Generator:
    """The generator of one image at one training step: the same in every process and on resume."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 1_000_033 + item)
