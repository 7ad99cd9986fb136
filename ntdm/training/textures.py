"""Neural textures ``Theta[b, q, q, d]`` per category and their momentum update (CoKe, paper Sec. 3.3).

The textures are not trained by gradients: after every step each visible texel moves towards the
surface feature that the image put there, weighted by the view coefficient of each bin,

    Theta_b <- normalise((1 - w_b) Theta_b + w_b f),   w_b = (1 - m) alpha_b   (m = 0.9)

so a bin that the view barely uses (alpha_b ~ 0) keeps its value and a bin the view fully uses
gets the plain momentum update. Over a batch (and over all DDP processes) the update uses the
sums ``S_b = sum_i alpha_bi f_i``, ``A_b = sum_i alpha_bi`` and ``n = sum_i 1`` of the images that
see the texel, ``Theta_b <- normalise(Theta_b + (1 - m) (S_b - A_b Theta_b) / n)``, which is the
per-image rule for one image and the batch-mean rule for several; the sums are all-reduced, so
every process applies the same update.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class NeuralTextures(nn.Module):
    """Unit neural textures of several categories: buffer ``theta [K, b, q, q, d]``.

    ``categories`` fixes the order; :meth:`texture` returns one category's ``[b, q, q, d]``.
    Initialised with one random unit vector per texel, shared by its bins: the view-weighted blend
    ``sum_b alpha_b Theta_b`` then starts as a unit vector whatever the view (independent random
    bins would blend to a short vector, a weak positive), and the bins drift apart only as far as
    the views that update them differ. Texels no image has seen stay random, which keeps them
    dissimilar to everything.
    """

    def __init__(self, categories: list[str], n_bins: int, size: int, dim: int, generator: torch.Generator | None = None):
        super().__init__()
        if not categories:
            raise ValueError("categories: expected at least one category")
        if n_bins < 1 or size < 2 or dim < 1:
            raise ValueError(f"textures: expected n_bins >= 1, size >= 2, dim >= 1, got {n_bins}, {size}, {dim}")
        self.categories = list(categories)
        theta = torch.randn(len(categories), 1, size, size, dim, generator=generator)
        self.register_buffer("theta", F.normalize(theta, dim=-1).repeat(1, n_bins, 1, 1, 1))

    @property
    def n_bins(self) -> int:
        return self.theta.shape[1]

    @property
    def size(self) -> int:
        return self.theta.shape[2]

    @property
    def dim(self) -> int:
        return self.theta.shape[-1]

    def index(self, category: str) -> int:
        try:
            return self.categories.index(category)
        except ValueError:
            raise KeyError(f"category {category!r} has no texture; known: {self.categories}") from None

    def texture(self, category: str) -> Tensor:
        return self.theta[self.index(category)]

    def as_dict(self) -> dict[str, Tensor]:
        return {c: self.theta[k] for k, c in enumerate(self.categories)}

    def new_update(self) -> "TextureUpdate":
        return TextureUpdate(self.theta)


class TextureUpdate:
    """Accumulates one step's momentum-update sums; :meth:`apply` (after an optional all-reduce)."""

    def __init__(self, theta: Tensor):
        K, b, q, _, d = theta.shape
        self.S = theta.new_zeros(K, b, q, q, d)  # sum of alpha_b * f
        self.A = theta.new_zeros(K, b, q, q)  # sum of alpha_b
        self.n = theta.new_zeros(K, q, q)  # number of images that see the texel

    def add(self, k: int, features: Tensor, alpha: Tensor, mask: Tensor) -> None:
        """One image of category index ``k``: unit surface features [q, q, d], alpha [q, q, b],
        visibility mask [q, q] bool (only visible texels count)."""
        m = mask.to(features.dtype)
        a = (alpha * m[..., None]).permute(2, 0, 1)  # [b, q, q]
        self.S[k] += a[..., None] * features.detach()[None]
        self.A[k] += a.detach()
        self.n[k] += m

    def all_reduce(self) -> None:
        import torch.distributed as dist

        for t in (self.S, self.A, self.n):
            dist.all_reduce(t)

    @torch.no_grad()
    def assign(self, theta: Tensor) -> None:
        """In place: every seen texel and bin becomes the mean of its features, ``normalise(S_b / A_b)``
        (the E-step estimate that starts training; unseen ones keep their value)."""
        seen = (self.A > 0)[..., None]
        theta.copy_(torch.where(seen, F.normalize(self.S, dim=-1), theta))

    @torch.no_grad()
    def apply(self, theta: Tensor, momentum: float) -> None:
        """In place: ``theta [K, b, q, q, d]`` moves towards the accumulated features."""
        seen = self.n > 0
        if not bool(seen.any()):
            return
        n = self.n.clamp_min(1.0)[:, None, ..., None]  # [K, 1, q, q, 1]
        step = (1.0 - momentum) * (self.S - self.A[..., None] * theta) / n
        updated = F.normalize(theta + step, dim=-1)
        theta.copy_(torch.where(seen[:, None, ..., None], updated, theta))
