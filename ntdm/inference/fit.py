"""Fitting one category's neural textured deformable mesh to one image by render-and-compare.

:func:`initial_search` renders every (pose, latent) hypothesis of the grid in batches of
``cfg.init_batch`` and returns their losses; :func:`optimize` starts from the best and runs Adam
on azimuth, elevation, theta, distance, (principal offset), shape latent z and log instance
scale; :func:`fit_category` does both and reports the fit.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ntdm.camera import Camera, pose_rotation, rotation_error
from ntdm.inference.config import InferenceConfig
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.objective import Target, augment_texture, reconstruction
from ntdm.renderer import Renderer


@dataclass
class Hypothesis:
    """A pose + shape; tensors of shape [] except principal [2], z [K], scale [3]."""

    azimuth: Tensor
    elevation: Tensor
    theta: Tensor
    distance: Tensor
    principal: Tensor  # (px, py) in feature-map pixels
    z: Tensor
    scale: Tensor  # instance scale s'

    def camera(self, height: int, width: int, focal: float) -> Camera:
        return Camera(self.azimuth, self.elevation, self.theta, self.distance, self.principal,
                      height, width, focal)


@dataclass
class CategoryFit:
    """The converged fit of one category; masks at feature-map resolution."""

    category: str
    start: Hypothesis  # best hypothesis of the initial search
    result: Hypothesis  # after optimisation
    init_loss: float  # loss of the best initial hypothesis
    loss: float  # final reconstruction loss
    losses: list[float] = field(default_factory=list)  # per optimisation step
    verts: Tensor | None = None  # [V, 3] fitted mesh, object frame
    foreground: Tensor | None = None  # [h, w] bool FG (visible object) at the fit
    coverage: Tensor | None = None  # [h, w] float amodal coverage at the fit
    init_time_s: float = 0.0
    time_s: float = 0.0


def initial_search(renderer: Renderer, model, texture_aug: Tensor, target: Target, camera0: Camera,
                   cfg: InferenceConfig, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Losses of all hypotheses: returns (losses [P, k], poses (a, e, t) [P, 3], latents [k, K]).

    ``camera0`` supplies the principal point, focal and size of the feature map (its angles are
    ignored). Hypotheses go through the renderer ``cfg.init_batch`` at a time as a batch.
    """
    az, el, th = pose_grid(cfg)
    latents = initial_latents(model, "average" if cfg.fix_shape else cfg.latent_init, generator)
    P, k = az.shape[0], latents.shape[0]
    with torch.no_grad():
        verts_k = model(latents, torch.ones(k, 3))  # [k, V, 3]
        pose_idx = torch.arange(P).repeat_interleave(k)
        lat_idx = torch.arange(k).repeat(P)
        losses = torch.empty(P * k)
        for start in range(0, P * k, cfg.init_batch):
            sl = slice(start, min(start + cfg.init_batch, P * k))
            pi, li = pose_idx[sl], lat_idx[sl]
            n = pi.shape[0]
            cam = Camera(az[pi], el[pi], th[pi], torch.full((n,), cfg.distance),
                         camera0.principal.expand(n, 2), camera0.height, camera0.width, camera0.focal)
            out = reconstruction(renderer, verts_k[li], model.faces, model.template, texture_aug, cam,
                                 target, cfg.loss_mode)
            losses[sl] = out.loss.reshape(n)
    return losses.reshape(P, k), torch.stack([az, el, th], -1), latents


def optimize(renderer: Renderer, model, texture_aug: Tensor, target: Target, start: Hypothesis, focal: float,
             cfg: InferenceConfig) -> tuple[Hypothesis, list[float]]:
    """Adam from ``start`` for ``cfg.steps`` steps; returns the final hypothesis and the losses."""
    p = {
        "azimuth": start.azimuth.clone().requires_grad_(True),
        "elevation": start.elevation.clone().requires_grad_(True),
        "theta": start.theta.clone().requires_grad_(True),
        "distance": start.distance.clone().requires_grad_(True),
    }
    offset = torch.zeros(2, requires_grad=cfg.optimize_principal)
    z = start.z.clone().requires_grad_(not cfg.fix_shape)
    log_scale = start.scale.log().clone().requires_grad_(cfg.optimize_scale)
    params = list(p.values()) + [t for t in (offset, z, log_scale) if t.requires_grad]
    optim = torch.optim.Adam(params, lr=cfg.lr, betas=cfg.betas)
    every = max(1, cfg.steps // 3)
    sched = torch.optim.lr_scheduler.StepLR(optim, step_size=every, gamma=cfg.lr_decay)
    losses: list[float] = []
    skipped = 0
    for _ in range(cfg.steps):
        optim.zero_grad(set_to_none=True)
        verts = model(z, log_scale.exp())
        cam = Camera(p["azimuth"], p["elevation"], p["theta"], p["distance"], start.principal + offset,
                     target.height, target.width, focal)
        loss = reconstruction(renderer, verts, model.faces, model.template, texture_aug, cam, target,
                              cfg.loss_mode).loss
        loss.backward()
        if any(not bool(torch.isfinite(t.grad).all()) for t in params if t.grad is not None):
            # A rare degenerate sample (e.g. a sliver at the silhouette) gave a NaN/inf gradient:
            # skip this step rather than let one bad estimate destroy the fit.
            optim.zero_grad(set_to_none=True)
            skipped += 1
        optim.step()
        sched.step()
        with torch.no_grad():  # keep the camera in front of the object
            p["distance"].clamp_(min=0.5)
        losses.append(float(loss.detach()))
    result = Hypothesis(p["azimuth"].detach(), p["elevation"].detach(), p["theta"].detach(),
                        p["distance"].detach(), (start.principal + offset).detach(), z.detach(),
                        log_scale.exp().detach())
    return result, losses


def starting_points(losses: Tensor, poses: Tensor, n: int, min_separation: float = math.pi / 4) -> list[tuple[int, int]]:
    """The ``n`` best (pose, latent) indices of the initial search whose rotations lie at least
    ``min_separation`` radians from every better one picked (so several starts are not one basin
    sampled twice); losses [P, k], poses (a, e, t) [P, 3]. Fewer when the grid has fewer."""
    R = pose_rotation(poses[:, 0], poses[:, 1], poses[:, 2])  # [P, 3, 3]
    picked: list[tuple[int, int]] = []
    for flat in torch.argsort(losses.reshape(-1)).tolist():
        pi, li = divmod(flat, losses.shape[1])
        if all(float(rotation_error(R[pi], R[pj])) >= min_separation for pj, _ in picked):
            picked.append((pi, li))
            if len(picked) == n:
                break
    return picked


def fit_category(renderer: Renderer, model, texture: Tensor, target: Target, camera0: Camera,
                 cfg: InferenceConfig, generator: torch.Generator | None = None,
                 search: tuple[Tensor, Tensor, Tensor] | None = None) -> CategoryFit:
    """Initial search (or a precomputed ``search`` result), then Adam from the best hypothesis
    (from the ``cfg.starts`` best well-separated ones, keeping the lowest final loss); the fit
    with its masks."""
    t0 = time.perf_counter()
    texture_aug = augment_texture(texture)
    losses, poses, latents = search if search is not None else initial_search(
        renderer, model, texture_aug, target, camera0, cfg, generator)
    t_init = time.perf_counter() - t0
    best = None
    for pi, li in starting_points(losses, poses, cfg.starts):
        a, e, t = poses[pi]
        start = Hypothesis(a.clone(), e.clone(), t.clone(), torch.tensor(cfg.distance), camera0.principal.clone(),
                           latents[li].clone(), torch.ones(3))
        result, step_losses = optimize(renderer, model, texture_aug, target, start, camera0.focal, cfg)
        with torch.no_grad():
            verts = model(result.z, result.scale)
            cam = result.camera(target.height, target.width, camera0.focal)
            out = reconstruction(renderer, verts, model.faces, model.template, texture_aug, cam, target,
                                 cfg.loss_mode)
        if best is None or float(out.loss) < best[0]:
            best = (float(out.loss), pi, li, start, result, step_losses, verts, out)
    loss, pi, li, start, result, step_losses, verts, out = best
    return CategoryFit(
        category=getattr(model, "category", ""), start=start, result=result, init_loss=float(losses[pi, li]),
        loss=loss, losses=step_losses, verts=verts.detach(), foreground=out.foreground.detach(),
        coverage=out.mask.detach(), init_time_s=t_init, time_s=time.perf_counter() - t0,
    )
