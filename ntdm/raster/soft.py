"""Soft silhouette in the manner of SoftRas / PyTorch3D soft blending, in pure PyTorch.

Every face f near a pixel centre p contributes a probability of covering it,
``P_f(p) = sigmoid(s_f(p) * d_f(p)^2 / sigma)`` with ``d_f`` the screen distance from p to the
triangle (pixels) and ``s_f = +1`` inside, ``-1`` outside (SoftRas Eq. 1). Faces farther than the
blur radius ``r = sqrt(sigma * ln(1/eps - 1))`` (P_f < eps) are dropped (P_f is shifted by eps so
that it reaches 0 there continuously), and of the rest only the
``faces_per_pixel`` nearest in depth are kept (PyTorch3D's top-K). The pixel's coverage is the
probabilistic union ``alpha = 1 - prod_f (1 - P_f)`` (PyTorch3D's SoftSilhouetteShader), and its
object colour is the depth-softmax blend of the kept faces' features (softmax_rgb_blend without
the background term: the background enters through ``alpha`` instead),
``F_obj = sum_f w_f F'_f / sum_f w_f``, ``w_f = P_f exp((zi_f - max_f zi_f) / gamma)``,
``zi = (z_far - z) / (z_far - z_near)`` with PyTorch3D's fixed z_near = 1, z_far = 100 (object
units): gamma = 1e-4 then separates layers more than ~0.01 apart in depth (the back of the mesh)
but not neighbouring faces of one smooth layer, which blend by their ``P_f`` (a depth range taken
from the mesh itself would let a neighbour that is 0.001 nearer win a pixel it barely touches).
Each ``F'_f`` is shaded at the point of face f nearest to p (clamped barycentrics).

On a closed mesh every rim edge joins a front and a back face at the same screen distance, so the
union counts the rim twice: the soft mask's 0.5-level sits outside the true rim and its gradient
w.r.t. a dilation is too large (by ~1.5x in ntdm.experiments.compare_backends). ``cull_backfaces`` (PyTorch3D's
option of that name) keeps one layer and counts the rim once, at the price of deeper dents where
the centre lies on an interior edge (``1 - 0.5 * 0.5``: no back layer fills them).

Gradients: ``alpha`` carries the visibility (silhouette) gradient through ``d_f``; ``F'_f`` the
interior one through the barycentrics; ``w_f`` through ``P_f`` and the depths. Every cut-off is
continuous (``P_f`` and the pruned weights reach 0 smoothly), so with ``faces_per_pixel=None``
the soft forward is continuous and its finite differences match the gradient; a top-K limit makes
it jump where the K-th face changes (PyTorch3D's behaviour; it bounds memory).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.raster.rasterize import (
    DEFAULT_CHUNK,
    Pairs,
    clip_barycentrics,
    face_pixel_pairs,
    pixel_centres,
    screen_barycentrics,
)

EPS = 1e-4  # probability below which a face is outside the blur radius (PyTorch3D's convention)
WEIGHT_PRUNE = 1e-4  # colour weights below this fraction of a pixel's total are not shaded


class SoftPairs(NamedTuple):
    """The (face, pixel) pairs within the blur radius, top-K in depth per pixel; all [N]."""

    batch: Tensor  # int64 image index
    face: Tensor  # int64 face index
    pixel: Tensor  # int64 flat pixel index (b * H + i) * W + j
    depth: Tensor  # view depth of the face's point nearest the pixel centre (no gradient)


def blur_radius(sigma: float, eps: float = EPS) -> float:
    """Distance (pixels) beyond which ``sigmoid(-d^2 / sigma) < eps``."""
    return math.sqrt(sigma * math.log(1.0 / eps - 1.0))


def signed_sq_distance(tri: Tensor, p: Tensor) -> Tensor:
    """``s * d^2``: squared distance from points p [N, 2] to triangles tri [N, 3, 2], + inside.

    Squared so that the gradient exists on the edges (d itself has none at 0).
    """
    best = None
    for k in range(3):
        a, b = tri[:, k], tri[:, (k + 1) % 3]
        ab = b - a
        t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-20)
        q = a + t.clamp(0.0, 1.0).unsqueeze(-1) * ab
        d2 = ((p - q) ** 2).sum(-1)
        best = d2 if best is None else torch.minimum(best, d2)
    inside = (screen_barycentrics(tri, p) >= 0).all(-1)
    return torch.where(inside, best, -best)


def soft_pairs(pix: Tensor, depth: Tensor, faces: Tensor, height: int, width: int, radius: float,
               faces_per_pixel: int | None, chunk: int = DEFAULT_CHUNK, cull_backfaces: bool = False) -> SoftPairs:
    """All (face, pixel) pairs with the pixel centre within ``radius`` pixels of the face.

    pix [B, V, 2], depth [B, V] (Camera.project). ``faces_per_pixel`` keeps the K nearest in depth
    per pixel (None: all); ``cull_backfaces`` keeps only faces seen from outside. No gradients:
    this only decides which pairs enter :func:`coverage`.
    """
    keep: list[SoftPairs] = []
    with torch.no_grad():
        pix32, depth32 = pix.detach().float(), depth.detach().float()
        for pr in face_pixel_pairs(pix32, depth32, faces, height, width, radius, chunk, cull_backfaces):
            tri = pix32[pr.batch.unsqueeze(1), faces[pr.face]]
            p = pixel_centres(pr.pixel, height, width)
            sd2 = signed_sq_distance(tri, p)
            near = sd2 > -radius * radius
            if not bool(near.any()):
                continue
            pr = Pairs(*(t[near] for t in pr))
            l = clip_barycentrics(screen_barycentrics(tri[near], p[near]))
            z = 1.0 / (l / depth32[pr.batch.unsqueeze(1), faces[pr.face]]).sum(-1)
            keep.append(SoftPairs(pr.batch, pr.face, pr.pixel, z))
    if not keep:
        e = torch.zeros(0, dtype=torch.int64, device=pix.device)
        return SoftPairs(e, e, e, torch.zeros(0, device=pix.device))
    sp = SoftPairs(*(torch.cat(t) for t in zip(*keep)))
    if faces_per_pixel is None:
        return sp
    # Sort by depth, then stably by pixel: each pixel's pairs become a run ordered by depth.
    order = torch.argsort(sp.depth)
    order = order[torch.argsort(sp.pixel[order], stable=True)]
    pixel = sp.pixel[order]
    pos = torch.arange(pixel.numel(), device=pixel.device)
    is_start = torch.ones_like(pixel, dtype=torch.bool)
    is_start[1:] = pixel[1:] != pixel[:-1]
    run_start = torch.cummax(torch.where(is_start, pos, torch.zeros_like(pos)), 0).values
    sel = order[(pos - run_start) < faces_per_pixel]
    return SoftPairs(*(t[sel] for t in sp))


def coverage_logits(pix: Tensor, faces: Tensor, sp: SoftPairs, height: int, width: int, sigma: float) -> Tensor:
    """Differentiable ``x_f = s_f d_f^2 / sigma`` of every pair [N]; ``P_f = sigmoid(x_f)``."""
    tri = pix[sp.batch.unsqueeze(1), faces[sp.face]]
    return signed_sq_distance(tri, pixel_centres(sp.pixel, height, width)) / sigma


def coverage(x: Tensor, pixel: Tensor, n_pixels: int) -> Tensor:
    """Probabilistic union ``1 - prod_f (1 - P_f)`` per pixel -> [n_pixels].

    ``P_f = (sigmoid(x_f) - EPS) / (1 - EPS)`` is the SoftRas probability shifted to reach 0 exactly
    at the blur radius, so that a face entering or leaving the radius does not make the image jump
    (finite differences of the soft forward then match its gradient). ``1 - P_f =
    sigmoid(-x_f) / (1 - EPS)``, summed in log space (``-softplus(x_f)``), stays exact for faces
    that cover the pixel deeply.
    """
    log_keep = (-F.softplus(x) - math.log1p(-EPS)).clamp(max=0.0)
    log_miss = torch.zeros(n_pixels, dtype=x.dtype, device=x.device).index_add(0, pixel, log_keep)
    return 1.0 - torch.exp(log_miss)


def pair_depth(pix: Tensor, depth: Tensor, faces: Tensor, sp: SoftPairs, height: int, width: int) -> Tensor:
    """Differentiable view depth [N] of each pair's face point nearest the pixel centre."""
    tri = pix[sp.batch.unsqueeze(1), faces[sp.face]]
    l = clip_barycentrics(screen_barycentrics(tri, pixel_centres(sp.pixel, height, width)))
    return 1.0 / (l / depth[sp.batch.unsqueeze(1), faces[sp.face]]).sum(-1)


def colour_weights(x: Tensor, z: Tensor, sp: SoftPairs, n_pixels: int, z_near: float, z_far: float,
                   gamma: float) -> tuple[Tensor, Tensor]:
    """Normalised depth-softmax weights of the pairs worth shading.

    x [N] coverage logits, z [N] pair depths (:func:`pair_depth`); z_near, z_far the depth
    normalisation (view depth). Returns (idx [M]
    into the pairs, w [M] summing to 1 per pixel that has any pair). The raw weights
    ``P_f exp((zi_f - max zi) / gamma)`` are taken relative to the pixel's largest and lowered by
    WEIGHT_PRUNE (``relu(w / w_max - WEIGHT_PRUNE)``): pairs behind (by factors like exp(-100) at
    gamma = 1e-4) are not shaded, and weights still go to 0 continuously.
    """
    zi = (z_far - z) / (z_far - z_near)
    zmax = torch.full((n_pixels,), -float("inf"), device=x.device).scatter_reduce(0, sp.pixel, zi, reduce="amax")
    p = ((torch.sigmoid(x) - EPS) / (1.0 - EPS)).clamp_min(0.0)
    w = p * torch.exp((zi - zmax[sp.pixel]) / gamma)
    wmax = torch.zeros(n_pixels, dtype=w.dtype, device=w.device).scatter_reduce(0, sp.pixel, w, reduce="amax")
    w = F.relu(w / wmax[sp.pixel].clamp_min(1e-30) - WEIGHT_PRUNE)
    with torch.no_grad():
        idx = torch.nonzero(w > 0).squeeze(1)
    w = w[idx]
    total = torch.zeros(n_pixels, dtype=w.dtype, device=w.device).index_add(0, sp.pixel[idx], w)
    return idx, w / total[sp.pixel[idx]]
