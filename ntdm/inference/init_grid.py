"""The initial hypotheses of the search: 144 poses (paper/NeMo) times k shape latents."""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ntdm.inference.config import InferenceConfig


def _even(lo: float, hi: float, n: int, device: torch.device | str | None = None) -> Tensor:
    """n values evenly over the closed range [lo, hi] (its midpoint when n = 1), float32 on ``device``."""
    if n == 1:
        return torch.tensor([(lo + hi) / 2.0], device=device)
    return torch.linspace(lo, hi, n, device=device)


def pose_grid(cfg: InferenceConfig, device: torch.device | str | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """(azimuth, elevation, theta), each [n_azimuth * n_elevation * n_theta], radians, float32 on
    ``device`` (None: the CPU).

    Azimuths ``2 pi i / n`` over the full circle; elevations and thetas evenly over their ranges
    including both ends (12 x 4 x 3 = 144 with the defaults: elevations -30, 0, 30, 60 degrees,
    thetas -30, 0, 30 degrees).
    """
    az = torch.arange(cfg.n_azimuth, dtype=torch.float32, device=device) * (2.0 * math.pi / cfg.n_azimuth)
    el = _even(*cfg.elevation_range, cfg.n_elevation, device)
    th = _even(*cfg.theta_range, cfg.n_theta, device)
    A, E, T = torch.meshgrid(az, el, th, indexing="ij")
    return A.reshape(-1), E.reshape(-1), T.reshape(-1)


# Draw j of the random-latent pool comes from a generator seeded with RANDOM_POOL_SEED + j: the
# same draws for every image, run and category model with the same number of CAD subtypes.
RANDOM_POOL_SEED = 20240


def search_latents(model: nn.Module, cfg: InferenceConfig, generator: torch.Generator | None = None) -> Tensor:
    """The start latents [k, K] of a search under ``cfg``: the average one for the fix-shape
    ablation, else those of ``cfg.latent_init``; random ones are draw ``j`` of the pool of
    ``cfg.random_pool`` draws, ``j`` uniform from ``generator`` (a fresh draw from ``generator``
    when the pool is 0)."""
    if cfg.fix_shape:
        return initial_latents(model, "average")
    if cfg.latent_init == "random" and cfg.random_pool > 0:
        j = int(torch.randint(cfg.random_pool, (1,), generator=generator))
        return initial_latents(model, "random", torch.Generator().manual_seed(RANDOM_POOL_SEED + j))
    return initial_latents(model, cfg.latent_init, generator)


def initial_latents(model: nn.Module, mode: str, generator: torch.Generator | None = None) -> Tensor:
    """Shape latents [k, K] to start from.

    ``onehot``: one per CAD subtype (the paper's default: "one-hot z_init corresponding to each
    ground-truth subtype"), ``model.subtype_latents()``: the one-hot latent of a subtype's CAD model,
    or the mean of its instances' when a subtype has several; ``average``: ``model.average_latent()``
    (k = 1); ``random``: k = (number of subtypes) random convex combinations of the CAD models'
    one-hot latents (Dirichlet(1) weights), i.e. random points of the span the shape model was
    fitted on, drawn from ``generator``. On the model's device; random draws are taken on the
    CPU (``generator`` is a CPU generator) and moved, so a seed gives the same latents on every device.
    """
    if mode == "average":
        return model.average_latent().detach().reshape(1, -1).float()
    subtypes = model.subtype_latents().detach().float()
    if mode == "onehot":
        return subtypes
    if mode == "random":
        # Dirichlet(1) = normalised Exp(1) draws, taken from the generator for reproducibility.
        k, n_cad = subtypes.shape
        e = -torch.log(torch.rand(k, n_cad, generator=generator).to(subtypes).clamp_min(1e-12))
        return e / e.sum(-1, keepdim=True)
    raise ValueError(f"latent_init: expected one of onehot, average, random, got {mode!r}")
