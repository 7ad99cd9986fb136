"""Pixel-to-texel correspondence accuracy: do image features find their own place on the texture?

For every on-object pixel of a held-out image, the best-matching texel of its category's texture
(highest ``f . sum_b alpha_b Theta_b``, the renderer's similarity under the true view) counts as
correct when it lies within tau of the pixel's true uv on the template sphere. Chance is the same
for a uniformly random texel: the fraction of texels within tau of the true uv, averaged over the
same pixels (exact, not a random draw). Textures larger than ``max_side`` texels per side are
searched on every ``ceil(q / max_side)``-th texel, which bounds the cost; the grid spacing is
reported.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ntdm.training.loss import view_similarity
from ntdm.training.sampling import texel_flat_index, texel_uv, uv_to_sphere

MAX_SIDE = 64


@torch.no_grad()
def correspondence_hits(features: Tensor, uv: Tensor, hit: Tensor, alpha: Tensor, texture: Tensor,
                        tau: float, max_side: int = MAX_SIDE, chunk: int = 256) -> tuple[Tensor, Tensor]:
    """features [d, h, w] unit, uv [h, w, 2], hit [h, w], alpha [h, w, b], texture [b, q, q, d]
    -> (correct [P] bool, chance [P] float) over the P on-object pixels."""
    b, q, _, d = texture.shape
    stride = max(1, math.ceil(q / max_side))
    cand = texture.reshape(b, q * q, d)[:, texel_flat_index(q, stride)]  # [b, N, d]
    cand_xyz = uv_to_sphere(texel_uv(q, stride)).to(features)  # [N, 3]
    f = features.permute(1, 2, 0)[hit]  # [P, d]
    a = alpha[hit].to(features)
    true_xyz = uv_to_sphere(uv[hit].to(features))  # [P, 3]
    correct, chance = [], []
    for s in range(0, f.shape[0], chunk):
        best = view_similarity(f[s:s + chunk], a[s:s + chunk], cand).argmax(1)
        dist = torch.cdist(true_xyz[s:s + chunk], cand_xyz)  # [p, N]
        correct.append(dist.gather(1, best[:, None])[:, 0] < tau)
        chance.append((dist < tau).float().mean(1))
    if not correct:
        return torch.zeros(0, dtype=torch.bool, device=features.device), features.new_zeros(0)
    return torch.cat(correct), torch.cat(chance)
