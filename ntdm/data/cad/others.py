"""The categories that have one design so far (chair, dining table, sofa, tv monitor), each with random proportions per instance.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, hull, legs


def chair(rng: np.random.Generator) -> list[Part]:
    S = rng.uniform(0.4, 0.5)  # seat width and depth
    seat_h = rng.uniform(0.4, 0.5)
    t = rng.uniform(0.03, 0.05)
    back_h = rng.uniform(0.4, 0.55)
    parts = legs(S / 2 - t, S / 2 - t, seat_h, t, "metal", rng.random() < 0.5)
    parts.append((box([S, S, 0.05], [0, 0, seat_h + 0.025]), "body"))
    tilt = rng.uniform(0.0, 0.08)
    back = hull([[sx * S / 2, S / 2 - 0.04 + dy, seat_h + 0.04] for sx in (-1, 1) for dy in (0, 0.04)]
                 + [[sx * S / 2 * 0.95, S / 2 - 0.04 + tilt + dy, seat_h + back_h] for sx in (-1, 1) for dy in (0, 0.04)])
    parts.append((back, "body"))
    if rng.random() < 0.4:
        for sx in (-1, 1):
            parts.append((box([0.04, S * 0.8, 0.04], [sx * S / 2, 0, seat_h + 0.22]), "metal"))
            parts.append((box([0.03, 0.03, 0.2], [sx * S / 2, -S * 0.35, seat_h + 0.11]), "metal"))
    return parts


def diningtable(rng: np.random.Generator) -> list[Part]:
    L = 1.0
    W = rng.uniform(0.5, 0.8)
    H = rng.uniform(0.55, 0.7)
    top_t = rng.uniform(0.03, 0.06)
    parts = [(box([W, L, top_t], [0, 0, H - top_t / 2]), "body")]
    if rng.random() < 0.75:
        t = rng.uniform(0.04, 0.07)
        parts += legs(W / 2 - t, L / 2 - t, H - top_t + 0.001, t, "metal", rng.random() < 0.4)
        parts.append((box([W - 2 * t, L - 2 * t, 0.06], [0, 0, H - top_t - 0.03]), "body"))
    else:
        parts.append((cylinder(0.05, H, [0, 0, H / 2], "z"), "metal"))
        parts.append((box([W * 0.6, L * 0.6, 0.04], [0, 0, 0.02]), "metal"))
    return parts


def sofa(rng: np.random.Generator) -> list[Part]:
    L = 1.0  # along x: sofas are wide; the front faces -y
    D = rng.uniform(0.4, 0.55)
    seat_h = rng.uniform(0.2, 0.28)
    back_h = rng.uniform(0.25, 0.4)
    arm_w = rng.uniform(0.06, 0.12)
    arm_h = rng.uniform(0.12, 0.22)
    parts = [(box([L, D, seat_h], [0, 0, 0.04 + seat_h / 2]), "body"),
             (box([L, D * 0.25, back_h + seat_h], [0, D * 0.375, 0.04 + (back_h + seat_h) / 2]), "body")]
    for sx in (-1, 1):
        parts.append((box([arm_w, D, seat_h + arm_h], [sx * (L / 2 - arm_w / 2), 0, 0.04 + (seat_h + arm_h) / 2]), "body"))
    n = int(rng.integers(2, 4))
    cw = (L - 2 * arm_w) / n
    for i in range(n):
        x = -L / 2 + arm_w + cw * (i + 0.5)
        parts.append((box([cw * 0.97, D * 0.72, 0.06], [x, -D * 0.12, 0.04 + seat_h + 0.025]), "trim"))
    parts += legs(L / 2 - 0.05, D / 2 - 0.05, 0.045, 0.04, "metal")
    return parts


def tvmonitor(rng: np.random.Generator) -> list[Part]:
    Wd = 1.0
    Hs = Wd * rng.uniform(0.55, 0.8)
    T = rng.uniform(0.04, 0.12)
    neck_h = rng.uniform(0.08, 0.2)
    parts = [(box([Wd, T, Hs], [0, 0, neck_h + Hs / 2]), "body"),
             (box([Wd * 0.92, 0.01, Hs * 0.88], [0, -T / 2 - 0.004, neck_h + Hs / 2]), "glass")]
    if rng.random() < 0.6:
        parts.append((box([Wd * 0.5, T * 1.2, Hs * 0.6], [0, T * 0.5, neck_h + Hs / 2]), "body"))
    parts.append((box([0.06, 0.04, neck_h + 0.01], [0, T * 0.3, neck_h / 2]), "metal"))
    parts.append((box([Wd * rng.uniform(0.3, 0.5), 0.25, 0.02], [0, 0.0, 0.01]), "metal"))
    return parts
