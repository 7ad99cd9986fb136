"""The reconstruction loss of render-and-compare (paper Eq. 6) on top of ``Renderer.similarity``.

For every pixel i with unit image feature f_i the background model gives a clutter score
``c_i = f_i . beta_i``; ``beta_i`` is the normalised bank mean (``clutter="mean"``, NeMo's
inference and our default) or the best-matching entry of the unit background bank (``clutter="max"``). On the
projected object a pixel is foreground when the rendered feature matches better,
``f_i . F'_i > c_i``; the loss is ``1 - (sum_FG f.F' + sum_BG c) / N`` over all N pixels
(``loss_mode="plain"``, the w/o-BG ablation, counts every object pixel as foreground).

The renderers take one background vector for the whole image. A per-pixel clutter score is
passed exactly by one extra channel: image features ``[f_i, c_i]``, texture ``[Theta, 0]`` and
background ``[0, ..., 0, 1]`` give ``f.F'`` on the object and ``c_i`` as the background score,
whatever the backend.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.renderer import Renderer, SimilarityOutput


def clutter_scores(feature_map: Tensor, bank: Tensor, mode: str = "max") -> Tensor:
    """Per-pixel background score ``c`` [H, W] of unit features [C, H, W] against a bank [K, C]."""
    if bank.dim() == 1:
        bank = bank[None]
    if bank.dim() != 2 or bank.shape[1] != feature_map.shape[0]:
        raise ValueError(f"background bank: expected shape [K, {feature_map.shape[0]}], got {tuple(bank.shape)}")
    if mode == "mean":
        beta = F.normalize(bank.mean(0), dim=0)
        return torch.einsum("c,chw->hw", beta, feature_map)
    if mode == "max":
        return torch.einsum("kc,chw->khw", bank, feature_map).amax(0)
    raise ValueError(f"clutter: expected 'max' or 'mean', got {mode!r}")


class Target:
    """An image's features prepared for the renderer: ``[f, c]`` and the background ``[0, 1]``."""

    def __init__(self, feature_map: Tensor, bank: Tensor, clutter: str = "max"):
        if feature_map.dim() != 3:
            raise ValueError(f"feature_map: expected [C, H, W], got {tuple(feature_map.shape)}")
        self.feature_map = feature_map
        self.clutter = clutter_scores(feature_map, bank.to(feature_map), clutter)  # [H, W]
        self.augmented = torch.cat([feature_map, self.clutter[None]], 0)  # [C + 1, H, W]
        self.background = torch.zeros(feature_map.shape[0] + 1, dtype=feature_map.dtype, device=feature_map.device)
        self.background[-1] = 1.0

    @property
    def height(self) -> int:
        return self.feature_map.shape[1]

    @property
    def width(self) -> int:
        return self.feature_map.shape[2]


def augment_texture(texture: Tensor) -> Tensor:
    """``[Theta, 0]``: a texture [b, q, q, C] with a zero channel appended -> [b, q, q, C + 1]."""
    return torch.cat([texture, texture.new_zeros(*texture.shape[:-1], 1)], -1)


def reconstruction(renderer: Renderer, verts: Tensor, faces: Tensor, template: Tensor, texture_aug: Tensor,
                   camera: Camera, target: Target, loss_mode: str = "max") -> SimilarityOutput:
    """Per-pixel score, FG mask, coverage and the loss [B] or [] of a mesh under a camera."""
    return renderer.similarity(verts, faces, template, texture_aug, camera, target.augmented,
                               target.background, mode=loss_mode)
