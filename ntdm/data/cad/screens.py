"""TV and monitor subtypes: designs that differ in structure (a deep tube case, a thin panel on a
pedestal, on an arm, on two feet or on a wall bracket, a curved panel), each with random proportions.

Built with the screen (glass) facing -y, standing on z = 0, about 1 wide before the catalogue
normalises the longest extent to 1.
"""
from __future__ import annotations

import math

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, ellipsoid, hull, polyline, rounded_box, segment


def _panel(Wd: float, Hs: float, T: float, z0: float, bezel: float, y: float = 0.0) -> list[Part]:
    """A flat panel of width Wd, height Hs, depth T from height z0, its screen inset by ``bezel``."""
    return [(rounded_box([Wd, T, Hs], [0, y, z0 + Hs / 2], min(T / 2, 0.01)), "trim"),
            (box([Wd - 2 * bezel, 0.006, Hs - 2 * bezel], [0, y - T / 2 - 0.001, z0 + Hs / 2]), "glass")]


def pedestal_screen(rng: np.random.Generator) -> list[Part]:
    """A flat screen on a central neck and a foot plate, sometimes with a back housing."""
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


def crt_tv(rng: np.random.Generator) -> list[Part]:
    """A cathode-ray tube set: a deep case tapering to the back, a bulging screen, small feet."""
    Wd = 1.0
    Hs = Wd * rng.uniform(0.72, 0.85)
    depth = Wd * rng.uniform(0.75, 0.95)
    front = rng.uniform(0.18, 0.26)  # the full-size front part of the case
    z0 = 0.03
    parts: list[Part] = [(rounded_box([Wd, front, Hs], [0, -depth / 2 + front / 2, z0 + Hs / 2], 0.03), "body")]
    bw, bh = Wd * rng.uniform(0.45, 0.6), Hs * rng.uniform(0.5, 0.65)
    parts.append((hull([[sx * Wd * 0.47, -depth / 2 + front - 0.01, z0 + Hs * f] for sx in (-1, 1) for f in (0.03, 0.97)]
                       + [[sx * bw / 2, depth / 2, z0 + Hs * 0.55 + sz * bh / 2] for sx in (-1, 1) for sz in (-1, 1)]),
                  "body"))
    parts.append((ellipsoid([Wd * 0.4, 0.035, Hs * 0.36], [0, -depth / 2, z0 + Hs * 0.55]), "glass"))
    parts.append((box([Wd * 0.8, 0.012, Hs * 0.08], [0, -depth / 2 - 0.002, z0 + Hs * 0.09]), "trim"))  # the control strip
    for sx in (-1, 1):
        for y in (-depth / 2 + 0.04, -depth / 2 + front - 0.04):
            parts.append((box([0.08, 0.06, z0 + 0.005], [sx * Wd * 0.38, y, (z0 + 0.005) / 2]), "trim"))
    return parts


def arm_monitor(rng: np.random.Generator) -> list[Part]:
    """A computer monitor on an adjustable arm: a base, a post, a jointed arm to the panel's back."""
    Wd = 1.0
    Hs = Wd * rng.uniform(0.55, 0.62)
    T = rng.uniform(0.025, 0.04)
    base_y = rng.uniform(0.25, 0.35)
    post_h = rng.uniform(0.45, 0.6)
    parts: list[Part] = [(rounded_box([0.3, 0.25, 0.03], [0, base_y, 0.015], 0.012), "metal"),
                         (cylinder(0.025, post_h, [0, base_y, post_h / 2], "z"), "metal")]
    elbow = np.array([rng.uniform(-0.15, 0.15), base_y - rng.uniform(0.1, 0.15), post_h + rng.uniform(0.0, 0.08)])
    mount = np.array([0.0, T / 2 + 0.03, post_h * rng.uniform(0.75, 0.95)])
    parts += [(m, "metal") for m in polyline([[0, base_y, post_h], elbow, mount], 0.018)]
    parts.append((box([0.12, 0.03, 0.12], mount + [0, -0.015, 0]), "metal"))
    z0 = mount[2] - Hs * rng.uniform(0.45, 0.55)
    return parts + _panel(Wd, Hs, T, z0, 0.02)


def wall_tv(rng: np.random.Generator) -> list[Part]:
    """A wall-mounted TV: a very thin panel on a flat wall bracket, a soundbar hung below it."""
    Wd = 1.0
    Hs = Wd * rng.uniform(0.56, 0.6)
    T = rng.uniform(0.015, 0.025)
    bar_h = rng.uniform(0.05, 0.07)
    z0 = bar_h + rng.uniform(0.06, 0.1)
    parts = _panel(Wd, Hs, T, z0, 0.012)
    parts.append((box([Wd * 0.4, 0.03, Hs * 0.5], [0, T / 2 + 0.015, z0 + Hs / 2]), "metal"))  # the bracket's arms
    parts.append((box([Wd * 0.5, 0.012, Hs * 0.7], [0, T / 2 + 0.036, z0 + Hs / 2]), "metal"))  # the wall plate
    parts.append((box([0.03, 0.02, z0], [0, T / 2 + 0.02, z0 / 2 + 0.02]), "metal"))
    parts.append((rounded_box([Wd * rng.uniform(0.6, 0.8), 0.07, bar_h], [0, 0.0, bar_h / 2 + 0.02], 0.02), "trim"))
    return parts


def curved_monitor(rng: np.random.Generator) -> list[Part]:
    """An ultrawide curved monitor: a panel bent round the viewer on a neck with a V-shaped foot."""
    Wd = 1.0
    Hs = Wd * rng.uniform(0.32, 0.4)
    T = 0.03
    radius = rng.uniform(0.8, 1.2)  # the curvature's centre sits in front of the screen, at y = -radius
    half = math.asin(Wd / 2 / radius)
    neck_h = rng.uniform(0.12, 0.18)
    z0 = neck_h + 0.02
    n = 9
    parts: list[Part] = []
    for k in range(n):
        a0, a1 = -half + 2 * half * k / n, -half + 2 * half * (k + 1) / n
        pts = []
        for a in (a0, a1):
            for r, zs in ((radius, (z0, z0 + Hs)), (radius + T, (z0 + 0.01, z0 + Hs - 0.01))):
                pts += [[r * math.sin(a), -radius + r * math.cos(a), z] for z in zs]
        parts.append((hull(pts), "trim"))
        g = []
        for a in (a0, a1):
            for r in (radius - 0.004, radius + 0.002):
                g += [[r * math.sin(a), -radius + r * math.cos(a), z] for z in (z0 + 0.015, z0 + Hs - 0.015)]
        parts.append((hull(g), "glass"))
    back = T + 0.03
    parts.append((box([0.06, 0.04, neck_h + Hs * 0.4], [0, back, (neck_h + Hs * 0.4) / 2 + 0.01]), "metal"))
    for sx in (-1, 1):  # the V foot
        parts.append((segment([0, back, 0.012], [sx * Wd * 0.22, back - 0.14, 0.012], 0.014), "metal"))
    parts.append((box([0.08, 0.08, 0.024], [0, back, 0.012]), "metal"))
    return parts


def feet_tv(rng: np.random.Generator) -> list[Part]:
    """A flat TV standing on two splayed feet near its ends."""
    Wd = 1.0
    Hs = Wd * rng.uniform(0.56, 0.62)
    T = rng.uniform(0.03, 0.06)
    z0 = rng.uniform(0.05, 0.09)
    parts = _panel(Wd, Hs, T, z0, rng.uniform(0.012, 0.03))
    inset, spread = Wd * rng.uniform(0.3, 0.42), rng.uniform(0.1, 0.14)
    for sx in (-1, 1):
        top = np.array([sx * inset, 0.0, z0 + 0.04])
        for sy in (-1, 1):
            parts.append((segment(top, [sx * (inset + 0.03), sy * spread, 0.008], 0.012), "metal"))
    return parts
