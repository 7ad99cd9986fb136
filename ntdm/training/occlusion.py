"""Occlusion augmentation of training images (off by default: the paper trains on unoccluded images).

With ``TrainConfig.occlusion = p`` each training image is, with probability p at each step,
covered by occluders until a fraction of its ground-truth silhouette drawn inside
``TrainConfig.occlusion_band`` is hidden (ntdm.data.occluders.occlude, the same placement as the
benchmark's levels). The occluders are shapes filled with what a *training* background is made
of (ntdm.data.photos.background: crops of the training photos, 20 % procedural noise), so
training sees no pixel source it does not already see behind its objects: the benchmark's
occluders also use procedural stripes and checkers and the held-out brick / grass / gravel
textures, which stay unseen.

The feature fragments that an occluder touches leave the view's hit mask: they are no positive
and no texture update, and where they lie ``background_margin`` away from the visible object
they join the background samples, so that the contrastive loss pushes the features of the object
away from those of the things that cover it (the clutter of Eq. 6 at test time).

Every draw comes from a generator seeded by (seed, step, image index), apart from the step's
sampling generator, so runs stay reproducible, resumable and independent of the process count,
and a run with ``occlusion = 0`` draws exactly what it did before the option existed.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.data.occluders import occlude, shape_mask
from ntdm.data.photos import background
from ntdm.io import to_numpy
from ntdm.training.views import View

_STREAM = 0x0CC1  # separates this generator from every other one seeded by (seed, step, item)


def training_patch(h: int, w: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One training occluder: a training-background crop (h x w x 3 uint8) in a rectangle (half
    of them) or a random polygon / ellipse (h x w bool)."""
    pix = background(h, w, rng)
    mask = np.ones((h, w), bool) if rng.random() < 0.5 else shape_mask(h, w, rng).astype(bool)
    return pix, mask


def occlude_training_image(image: Tensor, view: View, stride: int, probability: float,
                           band: tuple[float, float], seed: int, step: int,
                           item: int) -> tuple[Tensor, View, float | None]:
    """Maybe occlude one training image.

    image [3, H, W] in [0, 1] (uint8 levels / 255); view its cached :class:`View` at ``stride``
    (fragments of stride x stride pixels). Returns (image, view, covered fraction of the
    silhouette): unchanged with fraction 0 when the draw says no; unchanged with fraction None
    when the draw says yes but the object is too small or thin to reach the band (the trainer
    counts it, ntdm.training.faults); else the occluded image and the view whose hit mask lost
    every fragment an occluder pixel falls in.
    """
    rng = np.random.default_rng([seed, step, item, _STREAM])
    if probability <= 0 or rng.random() >= probability:
        return image, view, 0.0
    _, H, W = image.shape
    hit = view.hit.detach().cpu()
    amodal = hit.repeat_interleave(stride, 0).repeat_interleave(stride, 1)[:H, :W]
    amodal = to_numpy(F.pad(amodal, (0, W - amodal.shape[1], 0, H - amodal.shape[0])))
    pixels = (to_numpy(image.permute(1, 2, 0)) * 255.0).round().clip(0, 255).astype(np.uint8)
    try:
        out, occ, ratio = occlude(pixels, amodal, band, rng, patch=training_patch)
    except RuntimeError:  # an object too small or too thin for the band: unoccluded, and counted
        return image, view, None
    new_image = torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1))).to(image) / 255.0
    h, w = hit.shape
    occ_t = torch.from_numpy(occ)
    occ_t = F.pad(occ_t, (0, max(w * stride - W, 0), 0, max(h * stride - H, 0)))[: h * stride, : w * stride]
    touched = F.max_pool2d(occ_t.float()[None, None], stride)[0, 0] > 0  # [h, w]
    keep = view.hit & ~touched.to(view.hit.device)
    return new_image, view._replace(hit=keep, alpha=view.alpha * keep[..., None].to(view.alpha.dtype)), ratio
