"""The initial hypotheses of the search: 144 poses (paper/NeMo) times k shape latents."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ntdm.inference.config import InferenceConfig


def _even(lo: float, hi: float, n: int) -> Tensor:
    """n values evenly over the closed range [lo, hi] (its midpoint when n = 1)."""
    if n == 1:
        return torch.tensor([(lo + hi) / 2.0])
    return torch.linspace(lo, hi, n)


def pose_grid(cfg: InferenceConfig) -> tuple[Tensor, Tensor, Tensor]:
    """(azimuth, elevation, theta), each [n_azimuth * n_elevation * n_theta], radians.

    Azimuths ``2 pi i / n`` over the full circle; elevations and thetas evenly over their ranges
    including both ends (12 x 4 x 3 = 144 with the defaults: elevations -30, 0, 30, 60 degrees,
    thetas -30, 0, 30 degrees).
    """
    az = torch.arange(cfg.n_azimuth, dtype=torch.float32) * (2.0 * math.pi / cfg.n_azimuth)
    el = _even(*cfg.elevation_range, cfg.n_elevation)
    th = _even(*cfg.theta_range, cfg.n_theta)
    A, E, T = torch.meshgrid(az, el, th, indexing="ij")
    return A.reshape(-1), E.reshape(-1), T.reshape(-1)


# Draw j of the random-latent pool comes from a generator seeded with RANDOM_POOL_SEED + j: the
# same draws for every image, run and category model with the same number of CAD subtypes.
RANDOM_POOL_SEED = 20240


def search_latents(model, cfg: InferenceConfig, generator: torch.Generator | None = None) -> Tensor:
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


def initial_latents(model, mode: str, generator: torch.Generator | None = None) -> Tensor:
    """Shape latents [k, K] to start from.

    ``onehot``: one per CAD subtype (the paper's default: "one-hot z_init corresponding to each
    ground-truth subtype"), ``model.subtype_latents()``: the one-hot latent of a subtype's CAD model,
    or the mean of its instances' when a subtype has several; ``average``: ``model.average_latent()``
    (k = 1); ``random``: k = (number of subtypes) random convex combinations of the CAD models'
    one-hot latents (Dirichlet(1) weights), i.e. random points of the span the shape model was
    fitted on, drawn from ``generator``.
    """
    if mode == "average":
        return model.average_latent().detach().reshape(1, -1).float()
    subtypes = model.subtype_latents().detach().float()
    if mode == "onehot":
        return subtypes
    if mode == "random":
        # Dirichlet(1) = normalised Exp(1) draws, taken from the generator for reproducibility.
        k, n_cad = subtypes.shape
        e = -torch.log(torch.rand(k, n_cad, generator=generator).clamp_min(1e-12))
        return (e / e.sum(-1, keepdim=True)).to(subtypes)
    raise ValueError(f"latent_init: expected one of onehot, average, random, got {mode!r}")
