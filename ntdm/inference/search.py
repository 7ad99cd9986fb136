"""The initial search of one category on one image, and the starts it gives the fits.

:func:`initial_search` renders every (pose, latent) hypothesis of the grid in batches of
``cfg.init_batch`` and returns their losses (the direct search, the reference);
:func:`search_from_maps` gets the same losses from pre-rendered maps
(ntdm.inference.search_maps), and :func:`rerank_search` renders its best few again as the
direct search does. :func:`starting_points` picks the best well-separated hypotheses to fit,
:func:`flip_points` their azimuth mirrors. A search result is the tuple (losses [P, k],
poses (a, e, t) [P, 3], latents [k, K]); every loss is the one
:class:`~ntdm.inference.objective.Objective` of the image.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ntdm.camera import Camera, pose_rotation, rotation_error
from ntdm.inference.config import InferenceConfig
from ntdm.inference.init_grid import pose_grid, search_latents
from ntdm.inference.objective import Objective, Target
from ntdm.inference.search_maps import SearchMaps, objective_from_maps
from ntdm.io import to_list
from ntdm.renderer import Renderer

Search = tuple[Tensor, Tensor, Tensor]  # (losses [P, k], poses [P, 3], latents [k, K])


def initial_search(renderer: Renderer, model, texture_aug: Tensor, target: Target, camera0: Camera,
                   cfg: InferenceConfig, generator: torch.Generator | None = None) -> Search:
    """Objectives (``Objective.total``) of all hypotheses: returns (losses [P, k], poses
    (a, e, t) [P, 3], latents [k, K]).

    ``camera0`` supplies the principal point, focal and size of the feature map (its angles are
    ignored). Hypotheses go through the renderer ``cfg.init_batch`` at a time as a batch, all
    with the same samples (:func:`score_hypotheses`).
    """
    dev = camera0.principal.device
    poses = torch.stack([x.to(dev) for x in pose_grid(cfg)], -1)
    latents = search_latents(model, cfg, generator).to(dev)
    P, k = poses.shape[0], latents.shape[0]
    losses = score_hypotheses(renderer, model, texture_aug, target, camera0, cfg, poses, latents,
                              torch.arange(P * k, device="cpu"))  # indices: score_hypotheses slices them on the CPU
    return losses.reshape(P, k), poses, latents


def score_hypotheses(renderer: Renderer, model, texture_aug: Tensor, target: Target, camera0: Camera,
                     cfg: InferenceConfig, poses: Tensor, latents: Tensor, index: Tensor) -> Tensor:
    """Objectives [n] of the search hypotheses ``index`` [n] (flat: ``pose * k + latent`` of poses
    [P, 3], latents [k, K]) at distance ``cfg.distance`` and scale 1, rendered ``cfg.init_batch``
    at a time. Every render draws the same samples (``Renderer.common_samples``), so a
    hypothesis gets the same loss in the direct search and in a re-rank, whatever else is
    rendered with it."""
    objective = Objective.from_config(target, cfg)
    dev = camera0.principal.device
    poses, latents, index = poses.to(dev), latents.to(dev), index.to(torch.long).cpu()
    k = latents.shape[0]
    losses = torch.empty(index.shape[0], device="cpu")  # gathered on the CPU, batch by batch
    with torch.no_grad(), renderer.loop_threads(), renderer.common_samples():
        verts_k = model(latents, torch.ones(k, 3, device=dev))  # [k, V, 3]
        for start in range(0, index.shape[0], cfg.init_batch):
            sl = slice(start, min(start + cfg.init_batch, index.shape[0]))
            pi, li = index[sl] // k, index[sl] % k
            n = pi.shape[0]
            cam = Camera(poses[pi, 0], poses[pi, 1], poses[pi, 2], torch.full((n,), cfg.distance, device=dev),
                         camera0.principal.expand(n, 2), camera0.height, camera0.width, camera0.focal)
            out = objective(renderer, verts_k[li], model.faces, model.template, texture_aug, cam,
                            torch.ones(n, 3, device=dev), latents[li], foreground=False)
            losses[sl] = out.total.reshape(n).cpu()
    return losses


def search_from_maps(maps: SearchMaps, target: Target, camera0: Camera, cfg: InferenceConfig) -> Search:
    """:func:`initial_search`'s (losses [P, k], poses [P, 3], latents [k, K]) from pre-rendered
    maps that serve ``camera0``: the same Objective, scored on the maps."""
    objective = Objective.from_config(target, cfg)
    losses = objective_from_maps(objective, maps, camera0.principal, cfg.search_chunk).total
    return losses, maps.poses, maps.latents


def rerank_search(renderer: Renderer, model, texture_aug: Tensor, target: Target, camera0: Camera,
                  cfg: InferenceConfig, search: Search) -> Search:
    """A search's (losses [P, k], poses, latents) with the losses of its ``cfg.search_rerank``
    best hypotheses replaced by the direct search's (:func:`score_hypotheses`): the cached
    search's exact re-rank (InferenceConfig.search_rerank). The other entries keep their losses."""
    losses, poses, latents = search
    n = min(int(cfg.search_rerank), losses.numel())
    if n == 0:
        return search
    flat = losses.reshape(-1).clone()
    top = torch.topk(flat, n, largest=False).indices
    flat[top] = score_hypotheses(renderer, model, texture_aug, target, camera0, cfg, poses, latents, top)
    return flat.reshape(losses.shape), poses, latents


def starting_points(losses: Tensor, poses: Tensor, n: int,
                    min_separation: float = math.pi / 4) -> list[tuple[int, int]]:
    """The ``n`` best (pose, latent) indices of the initial search whose rotations lie at least
    ``min_separation`` radians from every better one picked (so several starts are not one basin
    sampled twice); losses [P, k], poses (a, e, t) [P, 3]. Fewer when the grid has fewer."""
    R = pose_rotation(poses[:, 0], poses[:, 1], poses[:, 2])  # [P, 3, 3]
    picked: list[tuple[int, int]] = []
    for flat in to_list(torch.argsort(losses.reshape(-1))):
        pi, li = divmod(flat, losses.shape[1])
        if all(float(rotation_error(R[pi], R[pj])) >= min_separation for pj, _ in picked):
            picked.append((pi, li))
            if len(picked) == n:
                break
    return picked


def flip_points(losses: Tensor, poses: Tensor, picked: list[tuple[int, int]],
                min_separation: float = math.pi / 4) -> list[tuple[int, int]]:
    """For each picked (pose, latent) start, the grid pose nearest its azimuth flip (a + pi, the
    same elevation and in-plane angle) with that pose's best latent: the front/back mirror the
    coarse search confuses with it (InferenceConfig.flip_start). A flip within ``min_separation``
    radians of a start already picked (or of another flip) is left out. losses [P, k], poses
    (a, e, t) [P, 3] in radians; returns the added (pose, latent) indices."""
    R = pose_rotation(poses[:, 0], poses[:, 1], poses[:, 2])  # [P, 3, 3]
    taken = [pi for pi, _ in picked]
    added: list[tuple[int, int]] = []
    for pi, _ in picked:
        a, e, t = poses[pi]
        target = pose_rotation((a + math.pi).reshape(1), e.reshape(1), t.reshape(1))[0]
        pj = int(torch.argmin(rotation_error(R, target.expand_as(R))))
        if all(float(rotation_error(R[pj], R[q])) >= min_separation for q in taken):
            added.append((pj, int(torch.argmin(losses[pj]))))
            taken.append(pj)
    return added
