"""One central-difference harness: an analytic gradient against finite differences, per parameter.

A scalar function ``L(p)`` of ``n`` parameters (vertex offsets, pose angles, a scale, ...; ``p = 0``
is the point of interest) is differenced along each axis,

    fd_i = (L(h e_i) - L(-h e_i)) / 2h,

and compared with the analytic derivative ``dL/dp_i``. The central difference has a truncation
error of ``h^2 L'''(xi) / 6`` for a smooth ``L``; it is *exactly* the mean slope over the interval,

    fd_i = (1 / 2h) int_{-h}^{h} dL/dp_i(t e_i) dt,

whatever ``L`` does inside it. Where the slope itself varies inside ``[-h, h]`` (a kink, a
silhouette edge crossing pixel centres, a near cancellation of the leading and trailing rim) the
difference is not ``L'(0)``, and the right analytic counterpart is that mean: ``grad_nodes = m > 1``
averages the analytic gradient over ``m`` equally spaced nodes on ``[-h, h]`` by the trapezoid rule
(error ``O(h^2 / m^2)`` for a smooth slope, ``O(h / m)`` at a kink).

Monte-Carlo renderers give noisy values of both sides: ``fd_samples`` and ``grad_samples``
independent estimates are averaged and their standard errors reported. The functions are called
with the index of the estimate, ``loss(p, sample)`` and ``gradient(p, sample)``; a Monte-Carlo
caller seeds its renderer from it (common random numbers within one FD estimate), a deterministic
one ignores it. With nodes, gradient estimate ``k`` at node ``j`` has index ``j * grad_samples + k``,
so every node draws independent noise.

Users: ``ntdm gradcheck`` (ntdm.experiments.gradcheck), ``ntdm render-check``
(ntdm.experiments.render_check) and ``ntdm compare-backends`` (ntdm.experiments.compare_backends).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import torch
from torch import Tensor

Loss = Callable[[Tensor, int], float]  # (p [n], sample) -> L(p)
Gradient = Callable[[Tensor, int], Tensor]  # (p [n], sample) -> dL/dp [n]
TINY = 1e-12  # floor of |fd| in the relative error: a zero derivative is not divided by


class GradCheck(NamedTuple):
    """Per parameter results of ``check_gradient``; every tensor float64, ``[n]`` unless noted."""

    names: tuple[str, ...]
    fd: Tensor  # mean central difference
    analytic: Tensor  # mean analytic gradient (at 0, or its node average over [-h, h])
    rel_err: Tensor  # |analytic - fd| / max(|fd|, 1e-12)
    fd_se: Tensor  # standard error of fd over its estimates (nan for one estimate)
    analytic_se: Tensor  # standard error of analytic (nan for one estimate)
    fd_samples: Tensor  # [fd_samples, n]
    analytic_samples: Tensor  # [grad_samples, n]

    def results(self) -> dict[str, dict[str, float]]:
        """``{name: {"fd", "analytic", "rel_err", "fd_se", "analytic_se"}}`` as plain floats."""
        keys = ("fd", "analytic", "rel_err", "fd_se", "analytic_se")
        return {name: {k: float(getattr(self, k)[i]) for k in keys} for i, name in enumerate(self.names)}


def trapezoid_nodes(step: float, nodes: int) -> tuple[list[float], list[float]]:
    """Nodes on ``[-step, step]`` and trapezoid weights summing to 1 (``nodes = 1``: ``[0], [1]``,
    the derivative at 0)."""
    if nodes < 1:
        raise ValueError(f"grad_nodes: expected >= 1, got {nodes}")
    if nodes == 1:
        return [0.0], [1.0]
    ts = [-step + 2 * step * i / (nodes - 1) for i in range(nodes)]
    ws = [(0.5 if i in (0, nodes - 1) else 1.0) / (nodes - 1) for i in range(nodes)]
    return ts, ws


def central_difference(loss: Callable[[Tensor], float], n: int, step: float,
                       dtype: torch.dtype = torch.float32) -> Tensor:
    """``[n]`` float64: ``(loss(h e_i) - loss(-h e_i)) / 2h`` for each axis ``i``.

    ``loss`` takes a displacement ``[n]`` of ``dtype`` (float32 by default: the precision the
    parameters enter the renderers with; float64 keeps ``1 + h`` exact where a caller adds it to a
    python float).
    """
    out = torch.zeros(n, dtype=torch.float64)
    for i in range(n):
        e = torch.zeros(n, dtype=dtype)
        e[i] = step
        out[i] = (float(loss(e)) - float(loss(-e))) / (2 * step)
    return out


def relative_error(analytic: Tensor, fd: Tensor) -> Tensor:
    """Element-wise ``|analytic - fd| / max(|fd|, 1e-12)``."""
    return (analytic - fd).abs() / fd.abs().clamp_min(TINY)


def vector_agreement(g: Tensor, ref: Tensor) -> dict[str, float]:
    """How a gradient vector matches a reference one: ``rel_err = |g - ref| / |ref|`` (2-norms)
    and the cosine of their angle (meaningful when the parameters share a unit)."""
    rel = float((g - ref).norm() / ref.norm().clamp_min(1e-30))
    cos = float((g * ref).sum() / (g.norm() * ref.norm()).clamp_min(1e-30))
    return {"rel_err": rel, "cosine": cos}


def _standard_error(x: Tensor) -> Tensor:
    if len(x) < 2:
        return torch.full(x.shape[1:], math.nan, dtype=torch.float64, device=x.device)
    return x.std(0) / math.sqrt(len(x))


def check_gradient(loss: Loss, gradient: Gradient, n: int, step: float, *, grad_nodes: int = 1,
                   fd_samples: int = 1, grad_samples: int = 1, names: Sequence[str] | None = None,
                   dtype: torch.dtype = torch.float32) -> GradCheck:
    """The analytic gradient of ``loss`` at 0 against central differences of step ``step``.

    loss(p, sample) -> float and gradient(p, sample) -> Tensor [n]: the function and its analytic
    gradient at parameters ``p`` [n] (``dtype``), estimate ``sample``. grad_nodes: 1 compares the
    gradient at 0; m > 1 its trapezoid mean over [-step, step] on m nodes per parameter (see the
    module docstring). names: one per parameter (default p0, p1, ...).
    """
    names = tuple(names) if names is not None else tuple(f"p{i}" for i in range(n))
    if len(names) != n:
        raise ValueError(f"names: expected {n} names, got {len(names)}")
    if fd_samples < 1 or grad_samples < 1:
        raise ValueError(f"fd_samples, grad_samples: expected >= 1, got {fd_samples}, {grad_samples}")
    ts, ws = trapezoid_nodes(step, grad_nodes)
    analytic = torch.zeros(grad_samples, n, dtype=torch.float64)
    if grad_nodes == 1:  # one gradient evaluation gives every component at 0
        for k in range(grad_samples):
            analytic[k] = gradient(torch.zeros(n, dtype=dtype), k).detach().double().reshape(n)
    else:
        for i in range(n):
            for j, (t, w) in enumerate(zip(ts, ws)):
                p = torch.zeros(n, dtype=dtype)
                p[i] = t
                for k in range(grad_samples):
                    analytic[k, i] += w * float(gradient(p, j * grad_samples + k).reshape(n)[i])
    fd = torch.stack([central_difference(lambda p, k=k: loss(p, k), n, step, dtype) for k in range(fd_samples)])
    fd_mean, analytic_mean = fd.mean(0), analytic.mean(0)
    return GradCheck(names, fd_mean, analytic_mean, relative_error(analytic_mean, fd_mean), _standard_error(fd),
                     _standard_error(analytic), fd, analytic)
