"""The training loss: one cross entropy of each surface feature against its own texel (paper Eq. 10).

For a sampled visible texel p with unit surface feature ``f_p`` and view coefficients ``alpha_p``
the logits are, divided by the temperature (0.07 as NeMo),

- positive: ``f_p . F'_p`` with ``F'_p = sum_b alpha_pb Theta_b(p)`` (the renderer's F');
- object negatives: ``f_p . sum_b alpha_pb Theta_b(n)`` for random texels n of the same texture
  farther than tau from p on the template sphere (closer ones are masked out);
- class negatives: the same for random texels of the other categories' textures;
- background negatives: ``f_p . beta_j`` for every entry of the background bank;
- flip negatives (optional, TrainConfig.flip_negatives, not in the paper): ``f_p . sum_b
  alpha'_pb Theta_b(p')`` with p' the texel that p's pixel sees under the azimuth flip of the pose
  and alpha' the view coefficients there, counted with weight w (``+ log w`` on the scaled logit),
  where the flip hits and p' lies farther than tau from p.

The textures and the bank are constants here (they follow the momentum/FIFO updates), so the
gradient goes to the feature extractor only, through the image-to-surface transformation.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def view_similarity(f: Tensor, alpha: Tensor, texels: Tensor) -> Tensor:
    """``f_p . sum_b alpha_pb Theta_b(n)``: f [P, d], alpha [P, b], texels [b, N, d] -> [P, N]."""
    return torch.einsum("pb,pbn->pn", alpha, torch.einsum("pd,bnd->pbn", f, texels))


def contrastive_loss(f: Tensor, alpha: Tensor, positive: Tensor, object_negatives: Tensor, far: Tensor,
                     class_negatives: Tensor | None, background: Tensor, temperature: float,
                     hard: tuple[Tensor, Tensor, Tensor, float] | None = None) -> Tensor:
    """Mean cross entropy over P samples.

    f [P, d] unit surface features, alpha [P, b], positive [P, b, d] (each sample's own texel in
    every bin), object_negatives [b, N, d], far [P, N] bool (negative n counts for sample p),
    class_negatives [b, M, d] or None, background [K, d]. ``hard`` = (alpha' [P, b], texels
    [P, b, d], valid [P] bool, weight w > 0): one more negative per sample, each its own texel
    under its own view coefficients (the flip negatives).
    """
    pos = torch.einsum("pb,pd,pbd->p", alpha, f, positive)
    obj = view_similarity(f, alpha, object_negatives).masked_fill(~far, float("-inf"))
    parts = [pos[:, None], obj]
    if class_negatives is not None and class_negatives.shape[1] > 0:
        parts.append(view_similarity(f, alpha, class_negatives))
    parts.append(f @ background.T)
    logits = torch.cat(parts, 1) / temperature
    if hard is not None:
        h_alpha, h_texels, valid, weight = hard
        h = torch.einsum("pb,pd,pbd->p", h_alpha, f, h_texels) / temperature + math.log(weight)
        logits = torch.cat([logits, h.masked_fill(~valid, float("-inf"))[:, None]], 1)
    return F.cross_entropy(logits, torch.zeros(f.shape[0], dtype=torch.long, device=f.device))
