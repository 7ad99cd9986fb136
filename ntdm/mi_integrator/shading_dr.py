"""The Dr.Jit mirror of ntdm.shading: the same shading model, function for function, same names.

Each function here evaluates its torch twin's formula per lane (one lane per ray sample) with
Dr.Jit arrays, differentiably; tests/test_shading.py holds every one to its twin on random inputs
(values and gradients, float32 tolerances). The formulas and conventions are documented once, in
ntdm.shading and docs/conventions.md; what differs here is only the data layout:

- vectors are ``mi.Vector3f`` / ``mi.Point2f`` of N lanes instead of [N, 3] / [N, 2] tensors;
- the bin rotations are one flat ``mi.Float`` of 9b row-major entries, the temperature an
  ``mi.Float`` of one entry: kernel parameters (not literals, so a new value compiles no new
  kernel) that may be AD-attached (the bridge attaches the temperature when it is learned);
- per-bin and per-tap results are Python lists of ``mi.Float`` (b or 4b of them).

Shading normals are Mitsuba's own (``recompute_vertex_normals``, the weighting of
``ntdm.shading.vertex_normals``), so that function has no mirror here.
"""
from __future__ import annotations

import math

from ntdm.shading import POLAR_AXIS
from ntdm.variant import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402 - after the variant is active (ntdm.variant configures libLLVM)


def view_coefficients(normals: mi.Vector3f, view_dirs: mi.Vector3f, rotations: mi.Float,
                      temperature: mi.Float) -> list:
    """``alpha_b = softmax_b(T dot(d, R_b n))`` (ntdm.shading.view_coefficients): a list of b
    ``mi.Float``; ``rotations`` [9b] flat row-major, ``temperature`` [1]."""
    # One gather per lane, not a broadcast of the width-1 entries: the adjoint of a broadcast is a
    # horizontal reduction, one kernel per entry; that of a gather is one fused scatter.
    zero = dr.zeros(mi.UInt32, dr.width(normals))

    def entry(source: mi.Float, k: int) -> mi.Float:
        return dr.gather(mi.Float, source, zero + k, mode=dr.ReduceMode.Local)

    T = entry(temperature, 0)
    logits = []
    for b in range(dr.width(rotations) // 9):
        row = [mi.Vector3f(*(entry(rotations, 9 * b + 3 * i + j) for j in range(3))) for i in range(3)]
        Rn = mi.Vector3f(dr.dot(row[0], normals), dr.dot(row[1], normals), dr.dot(row[2], normals))
        logits.append(T * dr.dot(view_dirs, Rn))
    top = logits[0]
    for lg in logits[1:]:
        top = dr.maximum(top, lg)
    top = dr.detach(top)  # a shift, for stability; the softmax does not depend on it
    ex = [dr.exp(lg - top) for lg in logits]
    total = ex[0]
    for e in ex[1:]:
        total = total + e  # not `+=`: Dr.Jit adds in place, which would overwrite ex[0]
    inv = dr.rcp(total)
    return [e * inv for e in ex]


def polar_uv(points: mi.Vector3f, eps: float = 1e-12) -> mi.Point2f:
    """Polar texture coordinates with the polar-axis guard (ntdm.shading.polar_uv): points on the
    axis get their value without a derivative."""
    axis = points.x * points.x + points.y * points.y <= POLAR_AXIS * dr.squared_norm(points)
    p = dr.select(axis, dr.detach(points), points)  # the adjoint of a select is a select: no NaN passes
    r = dr.maximum(dr.sqrt(p.x * p.x + p.y * p.y + p.z * p.z), eps)
    u = dr.atan2(p.y, p.x) * (0.5 / math.pi) + 0.5
    v = dr.acos(dr.clip(p.z / r, -1.0, 1.0)) * (1.0 / math.pi)
    return mi.Point2f(u, v)


def surface_uv(attr: list) -> mi.Point2f:
    """Texture coordinates of an interpolated surface attribute (a list of 2 or 3 ``mi.Float``):
    a given uv as it is, template positions through :func:`polar_uv` (ntdm.shading.surface_uv)."""
    if len(attr) == 2:
        return mi.Point2f(attr[0], attr[1])
    return polar_uv(mi.Vector3f(*attr))


def bilinear_taps(uv: mi.Point2f, size: int) -> tuple[list, list]:
    """The 4 bilinear taps of ``uv`` in one q x q bin (``size`` = q): texel indices ``row * q + col``
    and weights, lists of 4 (ntdm.shading.bilinear_taps: u wraps, v clamps)."""
    q = size
    x = uv.x * q - 0.5
    y = dr.clip(uv.y * q - 0.5, 0.0, q - 1.0)
    x0f, y0f = dr.floor(x), dr.floor(dr.detach(y))
    fx, fy = x - x0f, y - y0f
    x0 = mi.Int32(x0f)
    c0 = mi.UInt32(((x0 % q) + q) % q)
    c1 = mi.UInt32((((x0 + 1) % q) + q) % q)
    r0 = mi.UInt32(dr.clip(mi.Int32(y0f), 0, q - 1))
    r1 = mi.UInt32(dr.minimum(mi.Int32(r0) + 1, q - 1))
    idx = [r0 * q + c0, r0 * q + c1, r1 * q + c0, r1 * q + c1]
    w = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy]
    return idx, w


def texel_terms(uv: mi.Point2f, normals: mi.Vector3f, view_dirs: mi.Vector3f, rotations: mi.Float,
                temperature: mi.Float, size: int) -> tuple[list, list]:
    """``F' = sum_j a_j Theta[t_j]`` as 4b terms (ntdm.shading.texel_terms): texel indices ``t_j``
    into the flat [b*q*q] texels, bin-major then the 4 taps, and their coefficients ``a_j``."""
    alpha = view_coefficients(normals, view_dirs, rotations, temperature)
    idx, w = bilinear_taps(uv, size)
    qq = size * size
    texels, coeffs = [], []
    for b, a in enumerate(alpha):
        for k in range(4):
            texels.append(idx[k] + b * qq)
            coeffs.append(a * w[k])
    return texels, coeffs
