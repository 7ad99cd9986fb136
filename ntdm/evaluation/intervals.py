"""95 % intervals of the evaluation's numbers and paired method-vs-method differences.

- :func:`wilson`: the Wilson score interval of a proportion k / n (Acc@pi/6, Acc@pi/18, top-1
  classification). Unlike the normal approximation it stays inside [0, 1] and is not degenerate
  at 0 / n or n / n, which matters with the 8-32 images of a cell here.
- :func:`bootstrap`: the percentile interval of a statistic (the median pose error, the mean
  IoU) over ``n_resamples`` resamples of the images with replacement, from a seeded generator
  (the same images and seed give the same interval).
- :func:`paired_difference`: the difference of a per-image score between two methods on the
  images both scored (reference minus other), with a *paired* bootstrap interval: each resample
  draws images, and both methods' scores of a drawn image move together, so the interval
  reflects only where the methods disagree. Identical methods give exactly 0 with the interval
  [0, 0]. For 0/1 scores it also reports the discordant pairs (images only the reference /
  only the other gets right) and McNemar's exact two-sided p-value on them.
"""
from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
N_RESAMPLES = 2000


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of the proportion ``k / n``; None for n = 0.

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``p = k / n``.
    """
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson: expected 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # 0 / n and n / n end exactly at 0 and 1 in exact arithmetic: keep the rounding out
    return (0.0 if k == 0 else centre - half), (1.0 if k == n else centre + half)


def _resample_index(n: int, n_resamples: int, seed: int) -> np.ndarray:
    """[n_resamples, n] indices drawn with replacement from a generator seeded by ``seed``."""
    return np.random.default_rng(seed).integers(0, n, size=(n_resamples, n))


def _percentile_interval(stats: np.ndarray, level: float) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap(values: Sequence[float], statistic: Callable[..., np.ndarray] = np.median,
              n_resamples: int = N_RESAMPLES, seed: int = 0, level: float = 0.95) -> tuple[float, float] | None:
    """Percentile bootstrap interval of ``statistic`` (a numpy reduction taking ``axis``, e.g.
    ``np.median``, ``np.mean``) of ``values`` [n]; None for no values; [v, v] for one value."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"bootstrap: expected a 1-D sequence of values, got shape {x.shape}")
    if x.size == 0:
        return None
    stats = statistic(x[_resample_index(x.size, n_resamples, seed)], axis=1)
    return _percentile_interval(stats, level)


def mcnemar_exact(better: int, worse: int) -> float:
    """Two-sided exact McNemar p-value of ``better`` against ``worse`` discordant pairs: twice the
    binomial(better + worse, 1/2) tail of the smaller count, at most 1 (1 for no discordant pair)."""
    m = better + worse
    if m == 0:
        return 1.0
    tail = sum(math.comb(m, i) for i in range(min(better, worse) + 1)) / 2.0 ** m
    return min(1.0, 2.0 * tail)


def paired_difference(reference: Mapping, other: Mapping, n_resamples: int = N_RESAMPLES, seed: int = 0,
                      level: float = 0.95) -> dict | None:
    """Paired comparison of per-image scores ``{image key: score}`` of two methods.

    Only the keys both hold (with a score that is not None) are compared. Returns ``{"n": pairs,
    "diff": mean(reference - other), "ci": [lo, hi]}`` (paired percentile bootstrap), and for 0/1
    (bool) scores also ``"better"`` / ``"worse"`` (images where only the reference / only the
    other is right) and ``"p_mcnemar"``; None when no image is shared.
    """
    keys = sorted(k for k in reference if k in other and reference[k] is not None and other[k] is not None)
    if not keys:
        return None
    a = np.array([float(reference[k]) for k in keys])
    b = np.array([float(other[k]) for k in keys])
    d = a - b  # identical methods: d is 0 everywhere, and so is every resample's mean
    ci = _percentile_interval(d[_resample_index(d.size, n_resamples, seed)].mean(axis=1), level)
    out: dict = {"n": len(keys), "diff": float(d.mean()), "ci": list(ci)}
    if all(isinstance(reference[k], (bool, np.bool_)) and isinstance(other[k], (bool, np.bool_)) for k in keys):
        better, worse = int(np.sum(d > 0)), int(np.sum(d < 0))
        out.update(better=better, worse=worse, p_mcnemar=mcnemar_exact(better, worse))
    return out
