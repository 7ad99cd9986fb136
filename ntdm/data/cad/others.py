"""The categories that have one design so far (bus, train, chair, dining table, sofa, tv
monitor), each with random proportions per instance.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, hull, legs


def bus(rng: np.random.Generator) -> list[Part]:
    L, W = 1.0, rng.uniform(0.22, 0.28)
    H = rng.uniform(0.26, 0.36)
    r = rng.uniform(0.045, 0.06)
    z0 = r * 0.8
    parts = [(box([W, L, H], [0, 0, z0 + H / 2]), "body")]
    band_h = H * rng.uniform(0.3, 0.4)
    parts.append((box([W * 1.03, L * 0.96, band_h], [0, 0.01, z0 + H * 0.62]), "glass"))
    parts.append((box([W * 0.9, 0.01, H * 0.35], [0, -L / 2 - 0.003, z0 + H * 0.65]), "glass"))
    axles = [-0.32, 0.3] if rng.random() < 0.6 else [-0.32, 0.22, 0.36]
    for y in axles:
        for sx in (-1, 1):
            parts.append((cylinder(r, 0.04, [sx * (W / 2 - 0.01), y * L, r], "x"), "trim"))
    return parts


def train(rng: np.random.Generator) -> list[Part]:
    n = int(rng.integers(1, 4))
    W = rng.uniform(0.16, 0.22)
    H = rng.uniform(0.2, 0.28)
    gap = 0.02
    car_len = (1.0 - gap * (n - 1)) / n
    parts = []
    for i in range(n):
        y = -0.5 + car_len / 2 + i * (car_len + gap)
        parts.append((box([W, car_len, H], [0, y, 0.06 + H / 2]), "body"))
        parts.append((box([W * 1.02, car_len * 0.85, H * 0.25], [0, y, 0.06 + H * 0.7]), "glass"))
        for dy in (-0.3, 0.3):
            parts.append((box([W * 0.9, car_len * 0.2, 0.07], [0, y + dy * car_len, 0.035]), "trim"))
        if i < n - 1:
            parts.append((box([W * 0.4, gap * 1.5, H * 0.5], [0, y + car_len / 2 + gap / 2, 0.06 + H * 0.4]), "trim"))
    nose = hull([[sx * W / 2, -0.5 - 0.001, 0.06 + z] for sx in (-1, 1) for z in (0, H * 0.6)]
                 + [[sx * W / 2, -0.5 + 0.08, 0.06 + H] for sx in (-1, 1)])
    parts.append((nose, "glass"))
    return parts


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
