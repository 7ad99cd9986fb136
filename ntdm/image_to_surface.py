"""Image features -> surface (texture-space) features: the paper appendix's differentiable transformation.

Every 2x2 block of adjacent on-object pixels of a uv fragment spans a quadrilateral in texture
space. Each texel centre inside it gets the bilinear blend of the four pixel features, with the
weights of the bilinear map that carries the pixel square onto the quadrilateral:

    P(s, t) = (1-s)(1-t) a + s(1-t) b + s t c + (1-s) t d,   w = ((1-s)(1-t), s(1-t), s t, (1-s) t)

with ``a, b, c, d`` the uv of pixels ``(i, j), (i, j+1), (i+1, j+1), (i+1, j)`` and ``(s, t)`` the
solution of ``P(s, t) = texel``. A texel covered by several quadrilaterals gets the average; the
visibility mask is the set of covered texels. Quadrilaterals wider than ``max_extent`` (0.2 of the
texture, in u or in v) are skipped: they straddle the u seam or a depth discontinuity. Folded or
degenerate quadrilaterals (the Jacobian of ``P`` changes sign or vanishes) are skipped too, since
their bilinear map is not invertible.

Gradients flow to the features and to the uv fragment. ``(s, t)`` is found by Newton's method
without gradients and then re-attached by one implicit step, ``(s, t) - J^-1 (P(s, t) - texel)``,
whose value is unchanged and whose derivative is the implicit-function-theorem derivative
``-J^-1 dP/d(uv)``. (Coverage itself is piecewise constant in uv, so the gradient is that of the
blend at fixed coverage, as in the paper.)

Texture addressing as ntdm.shading (docs/conventions.md): ``Theta[bin, row, col]``, u along columns, v along rows,
texel ``(row r, col c)`` centred at ``((c + 0.5) / q, (r + 0.5) / q)``.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

MAX_EXTENT = 0.2  # the paper's threshold, as a fraction of the texture size
_NEWTON_STEPS = 12
_INSIDE_EPS = 1e-9  # (s, t) tolerance: texels on a shared edge count for both quads (same value)
_RESIDUAL_TOL = 1e-5  # texel units; Newton residual above this means "no solution in this quad"


class SurfaceFeatures(NamedTuple):
    features: Tensor  # [..., q, q, C] averaged surface features (0 where not covered)
    mask: Tensor  # [..., q, q] bool, texel covered by at least one quadrilateral (visible)
    count: Tensor  # [..., q, q] number of quadrilaterals covering the texel (float)


def _check(features: Tensor, uv: Tensor, hit: Tensor) -> None:
    if features.dim() != 4:
        raise ValueError(f"features: expected shape [C, H, W] or [B, C, H, W], got {tuple(features.shape)}")
    B, _, H, W = features.shape
    if tuple(uv.shape) != (B, H, W, 2):
        raise ValueError(f"uv: expected shape {[B, H, W, 2] if B > 1 else [H, W, 2]} to match the "
                         f"features, got {tuple(uv.shape)}")
    if tuple(hit.shape) != (B, H, W) or hit.dtype != torch.bool:
        raise ValueError(f"hit: expected a bool tensor of shape {[B, H, W]}, got {hit.dtype} {tuple(hit.shape)}")


def _bilinear(corners: Tensor, s: Tensor, t: Tensor) -> Tensor:
    """P(s, t) for corners [N, 4, 2] (a, b, c, d) and s, t [N] -> [N, 2]."""
    a, b, c, d = corners.unbind(1)
    s, t = s[:, None], t[:, None]
    return (1 - s) * (1 - t) * a + s * (1 - t) * b + s * t * c + (1 - s) * t * d


def _jacobian(corners: Tensor, s: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    """dP/ds, dP/dt [N, 2] each."""
    a, b, c, d = corners.unbind(1)
    s, t = s[:, None], t[:, None]
    return (1 - t) * (b - a) + t * (c - d), (1 - s) * (d - a) + s * (c - b)


def _solve(corners: Tensor, p: Tensor, steps: int = _NEWTON_STEPS) -> tuple[Tensor, Tensor, Tensor]:
    """Newton for P(s, t) = p: corners [N, 4, 2], p [N, 2] -> (s, t, residual norm), no gradients."""
    s = torch.full(p.shape[:1], 0.5, dtype=p.dtype, device=p.device)
    t = s.clone()
    for _ in range(steps):
        r = _bilinear(corners, s, t) - p
        ps, pt = _jacobian(corners, s, t)
        det = ps[:, 0] * pt[:, 1] - ps[:, 1] * pt[:, 0]
        det = torch.where(det.abs() < 1e-30, torch.full_like(det, 1e-30), det)
        # [ds, dt] = J^-1 r with J = [ps pt] (columns)
        ds = (pt[:, 1] * r[:, 0] - pt[:, 0] * r[:, 1]) / det
        dt = (-ps[:, 1] * r[:, 0] + ps[:, 0] * r[:, 1]) / det
        s = (s - ds).clamp(-1.0, 2.0)  # keep far-outside candidates from diverging
        t = (t - dt).clamp(-1.0, 2.0)
    res = (_bilinear(corners, s, t) - p).norm(dim=-1)
    return s, t, res


def image_to_surface(features: Tensor, uv: Tensor, hit: Tensor, size: int,
                     max_extent: float = MAX_EXTENT) -> SurfaceFeatures:
    """Transform image features onto the texture: features [B, C, H, W] (or [C, H, W]), uv fragment
    [B, H, W, 2] in [0, 1] (or [H, W, 2]), hit [B, H, W] bool -> :class:`SurfaceFeatures` with
    ``features [B, q, q, C]`` (q = ``size``), ``mask`` and ``count`` [B, q, q].

    Differentiable in ``features`` and ``uv``. ``max_extent``: quadrilaterals wider than this
    fraction of the texture in u or v are skipped.
    """
    single = features.dim() == 3
    if single:
        features, uv, hit = features[None], uv[None], hit[None]
    _check(features, uv, hit)
    if size < 1:
        raise ValueError(f"size: expected a positive texture size, got {size}")
    B, C, H, W = features.shape
    q = int(size)
    dev = features.device
    out = features.new_zeros(B * q * q, C)
    count = features.new_zeros(B * q * q)

    if H >= 2 and W >= 2:
        # ---- Quadrilaterals: corners a, b, c, d = (i, j), (i, j+1), (i+1, j+1), (i+1, j) ----
        xy = uv * q - 0.5  # continuous texel coordinates (col, row); texel centres are integers
        corners = torch.stack([xy[:, :-1, :-1], xy[:, :-1, 1:], xy[:, 1:, 1:], xy[:, 1:, :-1]], -2)
        on = hit[:, :-1, :-1] & hit[:, :-1, 1:] & hit[:, 1:, 1:] & hit[:, 1:, :-1]
        cd = corners.detach().double()
        lo, hi = cd.amin(-2), cd.amax(-2)  # [B, H-1, W-1, 2]
        small = ((hi - lo) <= max_extent * q).all(-1)
        # Corner Jacobians (cross products of the two edges at each corner): the bilinear map is
        # invertible iff they share one sign; the determinant is affine in (s, t).
        e_next = torch.roll(cd, -1, -2) - cd
        e_prev = torch.roll(cd, 1, -2) - cd
        cross = e_next[..., 0] * e_prev[..., 1] - e_next[..., 1] * e_prev[..., 0]  # [.., 4]
        tiny = 1e-12 * q * q
        regular = (cross > tiny).all(-1) | (cross < -tiny).all(-1)
        valid = on & small & regular
        bi, qi, qj = valid.nonzero(as_tuple=True)

        if bi.numel():
            # ---- Candidate texels: the integer points of each quad's bounding box ----
            x0 = torch.ceil(lo[bi, qi, qj]).long().clamp_min(0)
            x1 = torch.floor(hi[bi, qi, qj]).long().clamp_max(q - 1)
            n = (x1 - x0 + 1).clamp_min(0)  # [Nq, 2] (cols, rows)
            per_quad = n[:, 0] * n[:, 1]
            quad = torch.repeat_interleave(torch.arange(per_quad.numel(), device=dev), per_quad)
            start = torch.cumsum(per_quad, 0) - per_quad
            k = torch.arange(quad.numel(), device=dev) - start[quad]
            col = x0[quad, 0] + k % n[quad, 0]
            row = x0[quad, 1] + k // n[quad, 0]
            texel = torch.stack([col, row], -1).double()

            # ---- Inverse bilinear map, then one implicit step that carries the uv gradient ----
            qc = cd[bi, qi, qj][quad]  # [N, 4, 2] float64
            s0, t0, res = _solve(qc, texel)
            inside = (res < _RESIDUAL_TOL) & (s0 >= -_INSIDE_EPS) & (s0 <= 1 + _INSIDE_EPS) \
                & (t0 >= -_INSIDE_EPS) & (t0 <= 1 + _INSIDE_EPS)
            sel = inside.nonzero(as_tuple=True)[0]
            quad, s0, t0, texel, qc = quad[sel], s0[sel], t0[sel], texel[sel], qc[sel]
            b_idx, i_idx, j_idx = bi[quad], qi[quad], qj[quad]

            corners_g = corners[b_idx, i_idx, j_idx].to(qc.dtype)  # carries the uv gradient
            r = _bilinear(corners_g, s0, t0) - texel  # ~0 in value
            ps, pt = _jacobian(qc, s0, t0)
            det = ps[:, 0] * pt[:, 1] - ps[:, 1] * pt[:, 0]
            s = s0 - (pt[:, 1] * r[:, 0] - pt[:, 0] * r[:, 1]) / det
            t = t0 - (-ps[:, 1] * r[:, 0] + ps[:, 0] * r[:, 1]) / det
            w = torch.stack([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t], -1).to(features.dtype)

            # ---- Blend the four pixel features and scatter to the texels ----
            flat = features.permute(0, 2, 3, 1).reshape(B * H * W, C)
            base = (b_idx * H + i_idx) * W + j_idx
            pix = torch.stack([base, base + 1, base + W + 1, base + W], -1)  # a, b, c, d
            blended = (w[..., None] * flat[pix]).sum(1)  # [N, C]
            target = (b_idx * q + texel[:, 1].long()) * q + texel[:, 0].long()
            out = out.index_add(0, target, blended)
            count = count.index_add(0, target, torch.ones_like(target, dtype=count.dtype))

    covered = count > 0
    out = out / count.clamp_min(1.0)[:, None]
    result = SurfaceFeatures(out.view(B, q, q, C), covered.view(B, q, q), count.view(B, q, q))
    if single:
        return SurfaceFeatures(*(x[0] for x in result))
    return result
