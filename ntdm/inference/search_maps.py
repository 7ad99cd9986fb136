"""The initial search from pre-rendered maps: render the hypothesis grid once per model, score
every image against it with one contraction.

The hypotheses of the initial search (the pose grid times the k start latents at distance 5)
do not depend on the image, so their renderings do not either. :func:`render_search_maps`
renders, for one category model and one feature-map geometry (size, focal, principal point),
every hypothesis ``h`` with the plain texture ``Theta`` and a zero background:

    G_h = alpha_h * F'_h   [C, H, W]   (pixel-averaged features, zero off the object)
    A_h = alpha_h          [H, W]      (coverage)

and :func:`score_search_maps` turns them into the losses of the direct search, by the per-pixel
rule of the loss mode (ntdm.inference.objective.PixelRule, the one the renderers compose in the
direct search; :func:`rule_scores`). For a pixel with image feature ``f`` and clutter score ``c`` the renderers'
similarity is ``alpha * max(f.F', c) + (1 - alpha) * c`` (mode ``max``),
``alpha * f.F' + (1 - alpha) * c`` (``plain``) or ``alpha * f.F'`` (``fg-only``: ``c = 0``).
Since ``alpha >= 0``, ``alpha * max(f.F', c) = max(f.G, alpha * c)``, so

    score = max(f.G, A c) + (1 - A) c   (max)    f.G + (1 - A) c   (plain)    f.G   (fg-only)
    loss  = 1 - mean over the H*W pixels of score

and all hypotheses are scored at once (a product and a sum over the channels). The objective's
other terms are added by :func:`objective_from_maps`, which scores maps as the direct search's
Objective scores renders. This equals the
direct search exactly for the raster backend (whose similarity is that composite per sample). The
Mitsuba backend's similarity averages ``max(f.F'_s, c)`` over the samples ``s`` of a pixel, which
is at least ``max`` of the average: the two agree wherever a pixel's samples agree on the
FG/BG decision and differ at the few pixels where they do not (the tests bound the difference
and check that the chosen hypothesis is the same).

Principal point. The maps are rendered on a canvas ``margin`` feature pixels larger on every
side. An image whose principal point lies within ``margin`` pixels of the maps' (in both axes)
reads the window shifted by the difference (bilinear for a fractional shift, NeMo's
``align_no_centered``); farther, the maps cannot serve it (:meth:`SearchMaps.serves`; the store,
ntdm.inference.map_store, then renders maps for the new principal point).

Storage. ``dtype=float16`` halves the memory (the paper's size: 864 hypotheses x 128 channels x
88 x 108 pixels = 2.1 GB per category); scores are accumulated in float32 in chunks of
``chunk`` hypotheses so the working memory stays bounded. Keys, files on disk and the store that
finds or renders maps: ntdm.inference.map_store.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.inference.objective import LossParts, Objective, PixelRule, pixel_rule
from ntdm.renderer import Renderer

DTYPES = {"float16": torch.float16, "float32": torch.float32}


@dataclass(eq=False)  # identity: two map sets are never "equal" by their tensors
class SearchMaps:
    """Pre-rendered hypotheses of one category model on one feature-map geometry.

    G [N, C, H + 2m, W + 2m] and A [N, H + 2m, W + 2m] (torch, or numpy memory maps from disk),
    hypothesis ``n = pose * k + latent``; poses [P, 3] (azimuth, elevation, theta), latents [k, K].
    """

    G: object
    A: object
    poses: Tensor
    latents: Tensor
    height: int  # the feature map's size the maps serve (without the margin)
    width: int
    focal: float
    principal: tuple[float, float]  # (px, py) of the feature map the maps were rendered for
    margin: int
    key: str

    @property
    def n_hypotheses(self) -> int:
        return int(self.G.shape[0])

    def offset_to(self, principal: Tensor) -> tuple[float, float]:
        """(dx, dy): how far ``principal`` [2] lies from the maps' principal point, in pixels."""
        p = [float(x) for x in principal.detach().cpu().reshape(2)]
        return p[0] - self.principal[0], p[1] - self.principal[1]

    def serves(self, camera: Camera) -> bool:
        """Whether the maps can score a feature map of ``camera``'s geometry."""
        dx, dy = self.offset_to(camera.principal)
        return ((camera.height, camera.width) == (self.height, self.width)
                and abs(float(camera.focal) - self.focal) <= 1e-6 * max(1.0, self.focal)
                and abs(dx) <= self.margin and abs(dy) <= self.margin)


# ---- Rendering ----

def render_search_maps(renderer: Renderer, model, texture: Tensor, camera: Camera, poses: Tensor,
                       latents: Tensor, distance: float, margin: int, batch: int = 48,
                       dtype: str = "float16", key: str = "") -> SearchMaps:
    """Render every (pose, latent) hypothesis of one model: G and A of the module docstring.

    ``renderer`` must render ``(H + 2 margin) x (W + 2 margin)`` pixels, ``camera`` is the
    feature map's (size H x W; its angles are ignored), ``texture`` the plain [b, q, q, C]
    texture, poses [P, 3], latents [k, K]; ``batch`` hypotheses per renderer call.
    """
    H, W = camera.height + 2 * margin, camera.width + 2 * margin
    if (renderer.height, renderer.width) != (H, W):
        raise ValueError(f"renderer: expected {H}x{W} pixels (the feature map plus a margin of {margin}), "
                         f"got {renderer.height}x{renderer.width}")
    P, k = poses.shape[0], latents.shape[0]
    C = texture.shape[-1]
    dev = texture.device
    principal = camera.principal.detach().reshape(2).to(dev) + margin
    poses, latents = poses.to(dev), latents.to(dev)
    zero = torch.zeros(C, dtype=texture.dtype, device=dev)
    # The maps live in host memory (and go to disk), whatever device renders them.
    G = torch.empty(P * k, C, H, W, dtype=DTYPES[dtype], device="cpu")
    A = torch.empty(P * k, H, W, dtype=DTYPES[dtype], device="cpu")
    with torch.no_grad(), renderer.loop_threads():
        verts_k = model(latents, torch.ones(k, 3, device=dev))  # [k, V, 3]
        pose_idx = torch.arange(P, device=dev).repeat_interleave(k)  # they index poses, latents on dev
        lat_idx = torch.arange(k, device=dev).repeat(P)
        for start in range(0, P * k, batch):
            sl = slice(start, min(start + batch, P * k))
            pi, li = pose_idx[sl], lat_idx[sl]
            n = pi.shape[0]
            cam = Camera(poses[pi, 0], poses[pi, 1], poses[pi, 2], torch.full((n,), float(distance), device=dev),
                         principal.expand(n, 2), H, W, camera.focal)
            out = renderer.render(verts_k[li], model.faces, model.template, texture, cam, zero)
            G[sl] = out.features.reshape(n, C, H, W).to("cpu", G.dtype)  # maps live in host memory / on disk
            A[sl] = out.mask.reshape(n, H, W).to("cpu", A.dtype)
    p = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
    return SearchMaps(G, A, poses.cpu(), latents.cpu(), camera.height, camera.width, float(camera.focal),
                      p, int(margin), key)


# ---- Scoring ----

def _window(x, maps: SearchMaps, dx: float, dy: float) -> Tensor:
    """The H x W window of canvas maps x [n, c, H + 2m, W + 2m] (a tensor of any float dtype, or
    a numpy array / memory map) seen by an image whose principal point is (dx, dy) pixels from
    the maps': pixel (i, j) of the image reads canvas (i + m - dy, j + m - dx); bilinear between
    canvas pixels, zero outside. Returns float32; an integer shift slices before it converts,
    so only the window is read."""
    m, H, W = maps.margin, maps.height, maps.width
    ix, iy = round(dx), round(dy)
    if abs(dx - ix) < 1e-6 and abs(dy - iy) < 1e-6:
        return _float(x[..., m - iy: m - iy + H, m - ix: m - ix + W])
    x = _float(x)
    Hc, Wc = x.shape[-2:]
    # grid_sample (align_corners=False) addresses pixel centres at (2 j + 1) / Wc - 1.
    cols = (torch.arange(W, dtype=torch.float32, device=x.device) + m - dx + 0.5) * (2.0 / Wc) - 1.0
    rows = (torch.arange(H, dtype=torch.float32, device=x.device) + m - dy + 0.5) * (2.0 / Hc) - 1.0
    gy, gx = torch.meshgrid(rows, cols, indexing="ij")
    grid = torch.stack([gx, gy], -1).expand(x.shape[0], H, W, 2)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _float(x) -> Tensor:
    """A float32 tensor of a tensor or a (read-only, memory-mapped) numpy array."""
    return x.float() if isinstance(x, Tensor) else torch.from_numpy(np.array(x, dtype=np.float32))


def rule_scores(rule: PixelRule, dots: Tensor, coverage: Tensor, clutter: Tensor) -> Tensor:
    """Pixel scores of a loss mode's rule from the maps: ``dots = f.G`` [..., H, W] with
    ``G = alpha F'``, ``coverage = A = alpha`` [..., H, W], ``clutter`` the image's ``c`` [H, W].
    Since ``alpha >= 0``, ``alpha max(f.F', c - m) = max(f.G, A (c - m))``: the renderers'
    composite."""
    c = rule.clutter(clutter)
    obj = torch.maximum(dots, coverage * (c - rule.margin if rule.margin else c)) if rule.compete else dots
    return obj + (1.0 - coverage) * c


def score_search_maps(maps: SearchMaps, feature_map: Tensor, clutter: Tensor, principal: Tensor,
                      loss_mode: str | PixelRule = "max", chunk: int = 64) -> Tensor:
    """Reconstruction losses [P, k] of every hypothesis for an image: feature_map [C, H, W] (unit
    features), clutter [H, W] (its per-pixel background score), principal [2] its feature-map
    principal point (within ``maps.margin`` of the maps'); ``loss_mode`` a mode name of
    ntdm.inference.objective.PIXEL_RULES or its PixelRule. See the module docstring."""
    rule = loss_mode if isinstance(loss_mode, PixelRule) else pixel_rule(loss_mode)
    C = int(maps.G.shape[1])
    if tuple(feature_map.shape) != (C, maps.height, maps.width):
        raise ValueError(f"feature_map: expected shape {(C, maps.height, maps.width)} of the search maps, "
                         f"got {tuple(feature_map.shape)}")
    dx, dy = maps.offset_to(principal)
    if abs(dx) > maps.margin or abs(dy) > maps.margin:
        raise ValueError(f"principal: {float(dx):.2f}, {float(dy):.2f} px from the search maps' exceeds their "
                         f"margin of {maps.margin} px")
    f = feature_map.detach().float()  # scored on the feature map's device, chunk by chunk
    c = clutter.detach().float().to(f.device)
    N = maps.n_hypotheses
    losses = torch.empty(N, device="cpu")  # gathered on the CPU, chunk by chunk
    for start in range(0, N, chunk):
        sl = slice(start, min(start + chunk, N))
        G = _window(maps.G[sl], maps, dx, dy).to(f.device)  # [n, C, H, W]
        A = _window(maps.A[sl][:, None], maps, dx, dy)[:, 0].to(f.device)  # [n, H, W]
        n = G.shape[0]
        # A product and a reduction over C, not einsum("nchw,chw->nhw"), which turns the chunk
        # into per-pixel matrix-vector products: docs/decisions/030-search-maps-product-sum.md
        dots = (G * f).sum(1)
        score = rule_scores(rule, dots, A, c)
        losses[sl] = (1.0 - score.reshape(n, -1).mean(1)).cpu()
    return losses.reshape(maps.poses.shape[0], maps.latents.shape[0])


def objective_from_maps(objective: Objective, maps: SearchMaps, principal: Tensor, chunk: int = 64) -> LossParts:
    """``objective`` (the direct search's) for every hypothesis of the maps (rendered at distance
    ``objective.distance``, scale 1) for its image with feature-map principal point ``principal``
    [2]: ``total`` and ``reconstruction`` [P, k] (no per-pixel outputs)."""
    target = objective.target
    rec = score_search_maps(maps, target.feature_map, objective.rule.clutter(target.clutter), principal,
                            objective.rule, chunk)
    P, k = rec.shape
    n = P * k
    poses = maps.poses.repeat_interleave(k, 0)  # hypothesis pose * k + latent, as the maps
    # The priors go with the maps' losses: on the CPU, where the maps and their poses live.
    dev = rec.device
    camera = Camera(poses[:, 0], poses[:, 1], poses[:, 2], torch.full((n,), objective.distance, device=dev),
                    principal.detach().to(dev).reshape(1, 2).expand(n, 2), maps.height, maps.width, maps.focal)
    terms = {name: t.reshape(P, k) for name, t in
             objective.terms(camera, torch.ones(n, 3, device=dev), maps.latents.repeat(P, 1)).items()}
    return objective.parts(rec, terms)
