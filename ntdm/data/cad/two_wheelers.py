"""Bicycle and motorbike subtypes: designs that differ in structure (the frame, the handlebar, the
wheels and tyres, fairings, luggage), each drawn with random proportions per instance.

Built along y with the front wheel at -y, the wheels standing on z = 0 and their axles along x,
about 1 long before the catalogue normalises the longest extent to 1. The bicycle catalogue's
first instance is not drawn: it is the real bicycle that pybullet ships (:func:`pybullet_bicycle`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from ntdm.data.cad.primitives import Part, arc, box, cylinder, ellipsoid, hull, polyline, segment, tyre


def _tubes(meshes, role: str) -> list[Part]:
    return [(m, role) for m in meshes]


def fender(center, radius: float, start: float, stop: float, width: float, thick: float, n: int = 7) -> list[Part]:
    """A mudguard: a curved strip of ``width`` (across x) and radial ``thick`` about the axle at
    ``center``, from angle ``start`` to ``stop`` (radians in the y-z plane, 0 towards +y)."""
    inner = arc(center, radius, start, stop, n)
    outer = arc(center, radius + thick, start, stop, n)
    out = []
    for k in range(n - 1):
        pts = [p + [dx, 0.0, 0.0] for p in (inner[k], inner[k + 1], outer[k], outer[k + 1]) for dx in (-width / 2, width / 2)]
        out.append((hull(pts), "body"))
    return out


# ---- Bicycles ----

@dataclass(frozen=True)
class Bike:
    """Where a bicycle's frame points lie (y, z in object units; x = 0 is the frame's plane)."""

    r: float  # wheel radius to the tyre's centre line
    tube: float  # the tyre's tube radius
    wheelbase: float
    head_top: tuple[float, float]  # top of the head tube
    head_bottom: tuple[float, float]
    crank: tuple[float, float]  # the bottom bracket
    seat: tuple[float, float]  # top of the seat tube
    frame: float = 0.014  # frame tube radius

    @property
    def hub(self) -> float:
        return self.r + self.tube

    def p(self, yz, x: float = 0.0) -> np.ndarray:
        return np.array([x, yz[0], yz[1]], float)

    @property
    def front(self) -> np.ndarray:
        return np.array([0.0, -self.wheelbase / 2, self.hub])

    @property
    def rear(self) -> np.ndarray:
        return np.array([0.0, self.wheelbase / 2, self.hub])


def _bike_shape(rng: np.random.Generator, r: float, tube: float, head_h: float, seat_h: float,
                frame: float = 0.014) -> Bike:
    """Proportions of a bicycle about 1 long with wheel radius ``r``: the head tube's top
    ``head_h`` and the seat tube's top ``seat_h`` above the hubs."""
    wb = 1.0 - 2 * r - 2 * tube
    yf, yr, hub = -wb / 2, wb / 2, r + tube
    head_y = yf + rng.uniform(0.08, 0.11)
    return Bike(r, tube, wb, head_top=(head_y, hub + head_h), head_bottom=(head_y + 0.03, hub + head_h - 0.11),
                crank=(yr - rng.uniform(0.22, 0.26), hub - rng.uniform(0.0, 0.03)),
                seat=(yr - rng.uniform(0.15, 0.19), hub + seat_h), frame=frame)


def spoked_wheel(r: float, tube: float, center, spokes: int = 8, hub: float = 0.02) -> list[Part]:
    """A bicycle wheel: a tyre, a hub along x and ``spokes`` straight spokes (in opposite pairs)."""
    c = np.asarray(center, float)
    parts: list[Part] = [(tyre(r, tube, c), "trim"), (cylinder(hub, 0.05, c, "x"), "metal")]
    for ang in np.linspace(0, math.pi, spokes // 2, endpoint=False):
        d = np.array([0, math.cos(ang), math.sin(ang)]) * r
        parts.append((segment(c - d, c + d, 0.004, sections=6), "metal"))
    return parts


def _wheels(g: Bike, spokes: int = 8) -> list[Part]:
    return spoked_wheel(g.r, g.tube, g.front, spokes) + spoked_wheel(g.r, g.tube, g.rear, spokes)


def _fork(g: Bike, blade: float = 0.011, spread: float = 0.03) -> list[Part]:
    hb = g.p(g.head_bottom)
    return [(segment(g.front + [sx * spread, 0, 0], hb, blade), "metal") for sx in (-1, 1)]


def _rear_triangle(g: Bike, seat=None, crank=None) -> list[Part]:
    """Chain stays and seat stays, one pair each side of the rear wheel."""
    seat, crank = g.p(seat or g.seat), g.p(crank or g.crank)
    out = []
    for sx in (-1, 1):
        axle = g.rear + [sx * 0.03, 0, 0]
        out += [(segment(crank, axle, g.frame * 0.7), "body"), (segment(seat, axle, g.frame * 0.6), "body")]
    return out


def _diamond(g: Bike) -> list[Part]:
    """A diamond frame: top, down, seat and head tubes, the rear triangle and the fork."""
    ht, hb, c, s = (g.p(q) for q in (g.head_top, g.head_bottom, g.crank, g.seat))
    tubes = [segment(a, b, g.frame) for a, b in ((ht, s), (hb, c), (c, s), (hb, ht))]
    return _tubes(tubes, "body") + _rear_triangle(g) + _fork(g)


def _drivetrain(g: Bike, crank=None) -> list[Part]:
    """Chainring, crank arms and pedals at the bottom bracket."""
    c = g.p(crank or g.crank)
    parts: list[Part] = [(cylinder(0.05, 0.008, c + [0.03, 0, 0], "x"), "trim")]
    for sx, sz in ((1, -1), (-1, 1)):
        pedal = c + [sx * 0.045, 0.02 * sz, 0.075 * sz]
        parts.append((segment(c + [sx * 0.035, 0, 0], pedal, 0.007), "metal"))
        parts.append((box([0.04, 0.03, 0.012], pedal + [sx * 0.02, 0, 0]), "trim"))
    return parts


def _saddle(g: Bike, post: float, seat=None, length: float = 0.14, width: float = 0.07) -> list[Part]:
    """A seat post ``post`` above the seat tube's top and a saddle on it (its nose towards -y)."""
    s = g.p(seat or g.seat)
    top = s + [0, 0.02 * post / 0.06, post]
    pts = [[sx * width / 2, top[1] + length * 0.3, top[2] + dz] for sx in (-1, 1) for dz in (0, 0.025)]
    pts += [[sx * 0.012, top[1] - length * 0.7, top[2] + dz] for sx in (-1, 1) for dz in (0.005, 0.022)]
    return [(segment(s, top, 0.009), "metal"), (hull(pts), "trim")]


def _stem(g: Bike, rise: float, reach: float) -> tuple[list[Part], np.ndarray]:
    """The steerer above the head tube and the stem; returns the parts and the bar's clamp point."""
    ht = g.p(g.head_top)
    top = ht + [0, 0.01, rise]
    clamp = top + [0, -reach, 0.0]
    return [(segment(ht, top, 0.011), "metal"), (segment(top, clamp, 0.01), "metal")], clamp


def _flat_bar(clamp: np.ndarray, half: float, sweep: float = 0.0) -> list[Part]:
    """A straight handlebar of half-width ``half`` (its ends ``sweep`` back towards +y), grips."""
    pts = [clamp + [-half, sweep, 0], clamp + [-half * 0.5, 0, 0], clamp + [half * 0.5, 0, 0], clamp + [half, sweep, 0]]
    parts = _tubes(polyline(pts, 0.01), "metal")
    for sx in (-1, 1):
        parts.append((cylinder(0.014, 0.07, clamp + [sx * (half - 0.035), sweep, 0], "x"), "trim"))
    return parts


def hybrid_bike(rng: np.random.Generator) -> list[Part]:
    """A diamond frame of thin tubes, a flat handlebar, spoked wheels on thin tyres."""
    g = _bike_shape(rng, rng.uniform(0.15, 0.19), 0.012, rng.uniform(0.32, 0.38), rng.uniform(0.3, 0.36))
    stem, clamp = _stem(g, 0.05, 0.03)
    return (_wheels(g) + _diamond(g) + _drivetrain(g) + _saddle(g, rng.uniform(0.04, 0.08)) + stem
            + _flat_bar(clamp, rng.uniform(0.16, 0.2)))


def road_bike(rng: np.random.Generator) -> list[Part]:
    """A racing bike: large thin wheels, a level top tube, a high saddle and curled drop bars."""
    r = rng.uniform(0.18, 0.2)
    g = _bike_shape(rng, r, 0.009, rng.uniform(0.3, 0.34), rng.uniform(0.3, 0.34), frame=0.012)
    g = replace(g, seat=(g.seat[0], g.head_top[1]))  # a level top tube
    stem, clamp = _stem(g, 0.02, 0.08)
    half, drop, reach = rng.uniform(0.09, 0.11), rng.uniform(0.1, 0.13), rng.uniform(0.06, 0.08)
    parts = _wheels(g, spokes=12) + _diamond(g) + _drivetrain(g) + _saddle(g, rng.uniform(0.1, 0.14), length=0.13,
                                                                            width=0.05) + stem
    parts += _tubes(polyline([clamp + [-half, 0, 0], clamp + [half, 0, 0]], 0.01), "metal")
    for sx in (-1, 1):  # forward, down and back: the drops
        c = clamp + [sx * half, 0, 0]
        curl = [c, c + [0, -reach, -0.01], c + [0, -reach - 0.03, -drop * 0.45], c + [0, -reach, -drop * 0.9],
                c + [0, -reach + 0.05, -drop]]
        parts += _tubes(polyline(curl, 0.01), "trim")
    return parts


def mountain_bike(rng: np.random.Generator) -> list[Part]:
    """Small wheels on fat tyres, a suspension fork, a sloping top tube, a rear shock, a wide bar."""
    r = rng.uniform(0.14, 0.16)
    g = _bike_shape(rng, r, rng.uniform(0.026, 0.032), rng.uniform(0.36, 0.42), rng.uniform(0.24, 0.28), frame=0.018)
    ht, hb, c, s = (g.p(q) for q in (g.head_top, g.head_bottom, g.crank, g.seat))
    tubes = [segment(a, b, g.frame) for a, b in ((ht, s), (hb, c), (c, s), (hb, ht))]
    parts = _wheels(g, spokes=12) + _tubes(tubes, "body") + _rear_triangle(g)
    crown = hb + [0, -0.01, -0.02]
    for sx in (-1, 1):  # stanchions into fat lower legs
        knee = g.front + (crown - g.front) * 0.5
        parts.append((segment(g.front + [sx * 0.035, 0, 0], knee + [sx * 0.035, 0, 0], 0.017), "metal"))
        parts.append((segment(knee + [sx * 0.035, 0, 0], crown + [sx * 0.035, 0, 0], 0.012), "metal"))
        parts.append((cylinder(0.05, 0.004, g.rear + [sx * 0.04, 0, 0], "x"), "metal"))  # disc rotors
    parts.append((box([0.1, 0.03, 0.025], crown), "metal"))
    mid_seat, mid_top = c + (s - c) * 0.55, ht + (s - ht) * 0.45
    parts.append((segment(mid_seat, mid_top + [0, 0, -0.03], 0.02), "trim"))  # the rear shock
    stem, clamp = _stem(g, 0.04, 0.05)
    return (parts + _drivetrain(g) + _saddle(g, rng.uniform(0.1, 0.16)) + stem
            + _flat_bar(clamp, rng.uniform(0.22, 0.26), sweep=0.02))


def bmx(rng: np.random.Generator) -> list[Part]:
    """A stunt bike: a small low frame, a saddle barely above it, a tall braced riser bar, axle pegs."""
    r = rng.uniform(0.17, 0.19)
    g = _bike_shape(rng, r, rng.uniform(0.022, 0.028), rng.uniform(0.22, 0.26), rng.uniform(0.18, 0.22), frame=0.018)
    parts = _wheels(g, spokes=12) + _diamond(g) + _drivetrain(g) + _saddle(g, 0.03, length=0.12)
    ht = g.p(g.head_top)
    top = ht + [0, 0.0, 0.04]
    parts.append((segment(ht, top, 0.013), "metal"))
    half, rise = rng.uniform(0.13, 0.16), rng.uniform(0.14, 0.18)
    for sx in (-1, 1):  # the riser's two uprights
        parts.append((segment(top + [sx * 0.03, 0, 0], top + [sx * half * 0.8, 0.02, rise], 0.01), "metal"))
    parts += _tubes(polyline([top + [-half * 0.55, 0.01, rise * 0.55], top + [half * 0.55, 0.01, rise * 0.55]],
                             0.009), "metal")
    parts += _flat_bar(top + [0, 0.02, rise], half)
    for hub in (g.front, g.rear):
        parts.append((cylinder(0.018, 0.2, hub, "x"), "metal"))  # pegs on both sides
    return parts


def tandem(rng: np.random.Generator) -> list[Part]:
    """A bicycle for two: a long frame with two saddles, two cranks and two handlebars."""
    r = rng.uniform(0.11, 0.13)
    tube = 0.01
    wb = 1.0 - 2 * r - 2 * tube
    hub = r + tube
    yf, yr = -wb / 2, wb / 2
    head_h, seat_h = rng.uniform(0.24, 0.27), rng.uniform(0.22, 0.26)
    g = Bike(r, tube, wb, head_top=(yf + 0.06, hub + head_h), head_bottom=(yf + 0.08, hub + head_h - 0.08),
             crank=(yr - 0.17, hub - 0.02), seat=(yr - 0.12, hub + seat_h), frame=0.011)
    c1 = (yf + rng.uniform(0.22, 0.26), hub - 0.02)  # the captain's crank and seat
    s1 = (c1[0] + 0.05, hub + seat_h)
    ht, hb, p1, q1, c2, s2 = (g.p(q) for q in (g.head_top, g.head_bottom, c1, s1, g.crank, g.seat))
    tubes = [segment(a, b, g.frame) for a, b in ((ht, q1), (q1, s2), (hb, p1), (p1, c2), (p1, q1), (c2, s2), (hb, ht),
                                                 (q1, c2))]
    parts = _wheels(g, spokes=12) + _tubes(tubes, "body") + _rear_triangle(g) + _fork(g)
    parts += _drivetrain(g, c1) + _drivetrain(g) + _saddle(g, 0.06, s1) + _saddle(g, 0.06)
    stem, clamp = _stem(g, 0.05, 0.03)
    parts += stem + _flat_bar(clamp, rng.uniform(0.1, 0.13))
    stoker = q1 + [0, 0.0, 0.1]  # the stoker's bar on the captain's seat post
    parts.append((segment(q1 + [0, 0.02, 0.06], stoker + [0, 0.06, 0], 0.009), "metal"))
    parts += _flat_bar(stoker + [0, 0.06, 0], 0.1)
    return parts


def city_bike(rng: np.random.Generator) -> list[Part]:
    """A step-through frame, mudguards, a rear rack, a front basket and swept-back bars."""
    r = rng.uniform(0.16, 0.18)
    g = _bike_shape(rng, r, 0.016, rng.uniform(0.34, 0.4), rng.uniform(0.3, 0.34), frame=0.017)
    ht, hb, c, s = (g.p(q) for q in (g.head_top, g.head_bottom, g.crank, g.seat))
    low = np.array([0.0, (hb[1] + c[1]) / 2 + 0.04, g.hub + rng.uniform(0.02, 0.06)])
    parts = _wheels(g) + _tubes(polyline([ht, hb, low, c], g.frame) + [segment(c, s, g.frame)], "body")
    parts += _rear_triangle(g) + _fork(g) + _drivetrain(g) + _saddle(g, rng.uniform(0.05, 0.09), width=0.1)
    top = g.hub + g.r + g.tube
    parts += fender(g.front, g.r + g.tube + 0.012, 0.25, 2.5, 0.05, 0.008)
    parts += fender(g.rear, g.r + g.tube + 0.012, 0.2, 2.6, 0.05, 0.008)
    rack_y = g.rear[1] - 0.02
    parts.append((box([0.1, 0.2, 0.012], [0, rack_y, top + 0.04]), "metal"))
    for sx in (-1, 1):
        parts.append((segment(g.rear + [sx * 0.045, 0, 0], [sx * 0.045, rack_y + 0.08, top + 0.04], 0.006), "metal"))
    parts.append((box([0.012, 0.22, 0.04], [0.04, (g.crank[0] + g.rear[1]) / 2, g.hub + 0.005]), "trim"))  # chain guard
    stem, clamp = _stem(g, 0.07, 0.01)
    parts += stem + _tubes(polyline([clamp + [-0.18, 0.1, 0.03], clamp + [-0.07, 0, 0], clamp + [0.07, 0, 0],
                                     clamp + [0.18, 0.1, 0.03]], 0.01), "metal")
    bw, bd, bh = rng.uniform(0.16, 0.2), rng.uniform(0.11, 0.14), rng.uniform(0.09, 0.12)
    b0 = np.array([0.0, hb[1] - 0.03 - bd / 2, hb[2] - 0.02])  # the basket's floor centre, on the head tube
    basket = [box([bw, bd, 0.01], b0), box([bw, 0.01, bh], b0 + [0, -bd / 2, bh / 2]),
              box([bw, 0.01, bh], b0 + [0, bd / 2, bh / 2]), box([0.01, bd, bh], b0 + [-bw / 2, 0, bh / 2]),
              box([0.01, bd, bh], b0 + [bw / 2, 0, bh / 2])]
    return parts + _tubes(basket, "trim")


# ---- Motorbikes ----

def moto_wheel(r: float, tube: float, center) -> list[Part]:
    """A motorbike wheel: a fat tyre, a cast rim disc and a brake disc."""
    c = np.asarray(center, float)
    return [(tyre(r, tube, c), "trim"), (cylinder(r - tube * 0.6, 0.03, c, "x"), "metal"),
            (cylinder(0.03, 0.08, c, "x"), "metal")]


def standard(rng: np.random.Generator) -> list[Part]:
    """A standard (naked) motorbike: a tank, a seat, an exposed engine, a fork and a wide handlebar."""
    r = rng.uniform(0.14, 0.17)
    tube = rng.uniform(0.03, 0.045)
    wb = 1.0 - 2 * r - 2 * tube  # wheel base so that the length is about 1
    yf, yr = -wb / 2, wb / 2
    hub = r + tube
    parts = moto_wheel(r, tube, [0, yf, hub]) + moto_wheel(r, tube, [0, yr, hub])
    parts.append((ellipsoid([0.09, 0.26, 0.1], [0, 0.0, hub + 0.12]), "body"))
    parts.append((box([0.12, 0.3, 0.05], [0, 0.12, hub + 0.2]), "trim"))
    parts.append((ellipsoid([0.08, 0.12, 0.1], [0, -0.05, hub - 0.02]), "metal"))
    parts.append((segment([0, yf, hub], [0, yf + 0.12, hub + 0.35], 0.02), "metal"))
    parts.append((segment([-0.2, yf + 0.12, hub + 0.35], [0.2, yf + 0.12, hub + 0.35], 0.015), "metal"))
    parts.append((segment([0, yr, hub], [0, 0.1, hub + 0.05], 0.025), "metal"))
    return parts


def sport_bike(rng: np.random.Generator) -> list[Part]:
    """A racer: a full fairing with a windscreen, low clip-on bars, a high pointed tail."""
    r, tube = rng.uniform(0.14, 0.16), rng.uniform(0.035, 0.045)
    wb = 1.0 - 2 * r - 2 * tube
    yf, yr, hub = -wb / 2, wb / 2, r + tube
    parts = moto_wheel(r, tube, [0, yf, hub]) + moto_wheel(r, tube * 1.2, [0, yr, hub])
    top = hub + rng.uniform(0.3, 0.34)  # the fork's top
    fy = yf + 0.12
    for sx in (-1, 1):
        parts.append((segment([sx * 0.045, yf, hub], [sx * 0.045, fy, top], 0.016), "metal"))
        parts.append((segment([sx * 0.05, fy + 0.01, top], [sx * 0.11, fy + 0.04, top - 0.01], 0.011), "trim"))
    w = rng.uniform(0.09, 0.11)
    nose = [[sx * 0.03, fy - 0.06, top - 0.06] for sx in (-1, 1)] + [[sx * 0.04, fy - 0.05, top - 0.12] for sx in (-1, 1)]
    side = [[sx * w, y, z] for sx in (-1, 1) for y, z in ((fy + 0.03, top), (fy + 0.05, hub - 0.02), (0.05, hub - 0.04),
                                                          (0.08, top - 0.03))]
    parts.append((hull(nose + side), "body"))
    parts.append((hull([[sx * 0.05, fy - 0.03, top - 0.04] for sx in (-1, 1)]
                       + [[sx * 0.06, fy + 0.06, top + rng.uniform(0.07, 0.1)] for sx in (-1, 1)]
                       + [[sx * 0.07, fy + 0.09, top - 0.01] for sx in (-1, 1)]), "glass"))
    parts.append((hull([[sx * 0.08, 0.0, top - 0.02] for sx in (-1, 1)] + [[sx * 0.06, 0.18, top + 0.02] for sx in (-1, 1)]
                       + [[sx * 0.06, -0.02, hub + 0.1] for sx in (-1, 1)]), "body"))  # the tank
    tail_z = top + rng.uniform(0.05, 0.09)
    parts.append((hull([[sx * 0.07, 0.15, top] for sx in (-1, 1)] + [[sx * 0.06, 0.15, hub + 0.12] for sx in (-1, 1)]
                       + [[sx * 0.015, yr + 0.06, tail_z] for sx in (-1, 1)] + [[0, yr + 0.02, tail_z - 0.05]]), "body"))
    parts.append((box([0.11, 0.14, 0.03], [0, 0.21, top + 0.025]), "trim"))
    parts.append((segment([0, yr, hub], [0, 0.1, hub + 0.02], 0.03), "metal"))
    parts.append((box([0.14, 0.16, 0.1], [0, 0.0, hub - 0.01]), "metal"))
    return parts


def cruiser(rng: np.random.Generator) -> list[Part]:
    """A chopper-like cruiser: a long raked fork, a low seat, high wide bars, a V-twin, big fenders."""
    r, tube = rng.uniform(0.12, 0.14), rng.uniform(0.03, 0.035)
    wb = 1.0 - 2 * r - 2 * 0.045
    yf, yr, hub = -wb / 2, wb / 2, r + 0.045
    parts = moto_wheel(r, tube, [0, yf, hub]) + moto_wheel(r + tube - 0.045, 0.045, [0, yr, hub])
    rake = rng.uniform(0.14, 0.2)
    top = np.array([0.0, yf + rake, hub + rng.uniform(0.36, 0.42)])
    for sx in (-1, 1):
        parts.append((segment([sx * 0.04, yf, hub], top + [sx * 0.04, 0, 0], 0.014), "metal"))
    rise = rng.uniform(0.1, 0.16)
    for sx in (-1, 1):  # ape-hanger bars
        parts += _tubes(polyline([top + [sx * 0.04, 0, 0], top + [sx * 0.14, 0.02, rise],
                                  top + [sx * 0.2, 0.1, rise + 0.02]], 0.011), "metal")
    parts.append((segment(top + [-0.04, 0, 0], top + [0.04, 0, 0], 0.012), "metal"))
    parts.append((ellipsoid([0.075, 0.16, 0.07], [0, top[1] + 0.17, top[2] - 0.08]), "body"))  # teardrop tank
    frame = [top, top + [0, 0.3, -0.12], [0, yr, hub + 0.02]]
    parts += _tubes(polyline(frame, 0.02), "body")
    parts.append((segment(top, [0, top[1] + 0.12, hub - 0.05], 0.02), "body"))
    seat_y = top[1] + 0.34
    parts.append((box([0.15, 0.16, 0.04], [0, seat_y, hub + rng.uniform(0.11, 0.15)]), "trim"))
    eng = np.array([0.0, top[1] + 0.18, hub - 0.04])
    for ang in (-0.45, 0.45):  # the V-twin's cylinders
        parts.append((segment(eng, eng + [0, 0.13 * math.sin(ang), 0.13 * math.cos(ang)], 0.04), "metal"))
    parts.append((box([0.12, 0.14, 0.08], eng + [0, 0.02, -0.01]), "metal"))
    for sx in (-1, 1):  # exhausts to the tail
        parts.append((segment(eng + [sx * 0.07, 0, 0], [sx * 0.09, yr + 0.06, hub - 0.02], 0.018), "metal"))
    parts += fender([0, yf, hub], r + tube + 0.015, 0.4, 2.4, 0.07, 0.01)
    parts += fender([0, yr, hub], r + tube + 0.015, -0.1, 2.2, 0.11, 0.012)
    return parts


def scooter(rng: np.random.Generator) -> list[Part]:
    """A step-through scooter: small wheels, a floorboard, a front shield and a bulky rear body."""
    r, tube = rng.uniform(0.09, 0.11), 0.035
    wb = 1.0 - 2 * r - 2 * tube
    yf, yr, hub = -wb / 2, wb / 2, r + tube
    parts = moto_wheel(r, tube, [0, yf, hub]) + moto_wheel(r, tube, [0, yr, hub])
    floor_z, floor_y0, floor_y1 = hub + 0.02, yf + 0.14, rng.uniform(-0.02, 0.05)
    parts.append((box([0.2, floor_y1 - floor_y0, 0.04], [0, (floor_y0 + floor_y1) / 2, floor_z]), "body"))
    shield_top = hub + rng.uniform(0.38, 0.44)
    parts.append((hull([[sx * 0.13, floor_y0 + dy, floor_z - 0.02] for sx in (-1, 1) for dy in (-0.03, 0.02)]
                       + [[sx * 0.1, floor_y0 - 0.07 + dy, shield_top] for sx in (-1, 1) for dy in (-0.03, 0.02)]),
                  "body"))
    col = np.array([0.0, floor_y0 - 0.05, shield_top])
    parts.append((segment([0, yf, hub], col + [0, 0.01, 0], 0.018), "metal"))
    parts.append((box([0.16, 0.08, 0.05], col + [0, 0.01, 0.04]), "body"))
    parts.append((segment(col + [-0.2, 0.03, 0.05], col + [0.2, 0.03, 0.05], 0.011), "metal"))
    parts.append((box([0.07, 0.02, 0.04], col + [0, -0.035, 0.04]), "glass"))  # headlight
    back_top = hub + rng.uniform(0.22, 0.28)
    parts.append((hull([[sx * 0.1, floor_y1 - 0.02, floor_z - 0.02] for sx in (-1, 1)]
                       + [[sx * 0.14, floor_y1 + 0.06, back_top] for sx in (-1, 1)]
                       + [[sx * 0.12, yr + 0.02, back_top - 0.02] for sx in (-1, 1)]
                       + [[sx * 0.1, yr + 0.1, hub + 0.08] for sx in (-1, 1)]
                       + [[sx * 0.12, yr - 0.02, hub] for sx in (-1, 1)]), "body"))
    parts.append((box([0.16, 0.34, 0.05], [0, (floor_y1 + yr) / 2 + 0.06, back_top + 0.02]), "trim"))
    parts += fender([0, yf, hub], r + tube + 0.01, 0.4, 2.6, 0.07, 0.012)
    parts.append((box([0.05, 0.22, 0.08], [0.06, yr - 0.08, hub]), "metal"))  # the engine on the swingarm
    return parts


def dirt_bike(rng: np.random.Generator) -> list[Part]:
    """An off-road bike: tall and thin, knobby tyres, a long fork, a high beak fender, a high exhaust."""
    r, tube = rng.uniform(0.16, 0.18), 0.03
    wb = 1.0 - 2 * r - 2 * tube
    yf, yr, hub = -wb / 2, wb / 2, r + tube
    parts: list[Part] = []
    for y in (yf, yr):
        parts += moto_wheel(r, tube, [0, y, hub])
        for ang in np.linspace(0, 2 * math.pi, 14, endpoint=False):  # knobs
            d = np.array([0, math.cos(ang), math.sin(ang)])
            parts.append((box([0.05, 0.03, 0.03], np.array([0, y, hub]) + d * (r + tube * 0.8)), "trim"))
    top = np.array([0.0, yf + 0.14, hub + rng.uniform(0.46, 0.52)])
    for sx in (-1, 1):
        parts.append((segment([sx * 0.04, yf, hub], top + [sx * 0.04, 0, 0], 0.016), "metal"))
    parts += _tubes(polyline([top + [-0.22, 0.03, 0.08], top + [-0.05, 0.0, 0.06], top + [0.05, 0.0, 0.06],
                              top + [0.22, 0.03, 0.08]], 0.011), "metal")
    parts.append((segment(top, top + [0, 0, 0.06], 0.015), "metal"))
    parts.append((box([0.12, 0.015, 0.12], top + [0, -0.035, 0.0]), "body"))  # the number plate
    parts.append((hull([[sx * 0.045, top[1] - 0.04, top[2] - 0.1] for sx in (-1, 1)]
                       + [[sx * 0.05, top[1] + 0.02, top[2] - 0.08] for sx in (-1, 1)]
                       + [[sx * 0.02, top[1] - 0.22, top[2] - 0.13] for sx in (-1, 1)]
                       + [[sx * 0.02, top[1] - 0.2, top[2] - 0.17] for sx in (-1, 1)]), "body"))  # the beak
    seat_z = hub + rng.uniform(0.38, 0.42)
    parts.append((hull([[sx * 0.07, top[1] + 0.1, top[2] - 0.06] for sx in (-1, 1)]
                       + [[sx * 0.06, top[1] + 0.16, hub + 0.2] for sx in (-1, 1)]
                       + [[sx * 0.07, top[1] + 0.26, seat_z] for sx in (-1, 1)]), "body"))  # tank and shrouds
    parts.append((box([0.08, 0.44, 0.04], [0, yr - 0.24, seat_z]), "trim"))
    parts.append((hull([[sx * 0.05, yr - 0.02, seat_z - 0.03] for sx in (-1, 1)]
                       + [[sx * 0.03, yr + 0.2, seat_z + 0.06] for sx in (-1, 1)]
                       + [[0, yr + 0.1, seat_z - 0.05]]), "body"))  # the rear fender
    eng = np.array([0.0, 0.0, hub - 0.02])
    parts.append((box([0.1, 0.14, 0.12], eng), "metal"))
    parts.append((segment([0, yr, hub], eng + [0, 0.05, 0], 0.022), "metal"))
    parts.append((segment(eng + [0, 0.05, 0.04], [0, yr - 0.1, seat_z - 0.06], 0.02), "metal"))  # rear shock
    parts += _tubes(polyline([eng + [0.05, -0.06, 0.03], eng + [0.08, 0.06, 0.12], [0.08, yr - 0.05, seat_z - 0.08],
                              [0.08, yr + 0.08, seat_z - 0.04]], 0.018), "metal")  # the high exhaust
    return parts


def touring_bike(rng: np.random.Generator) -> list[Part]:
    """A heavy tourer: a wide fairing with a tall screen, panniers each side, a top box, a stepped seat."""
    r, tube = rng.uniform(0.13, 0.15), 0.04
    wb = 1.0 - 2 * r - 2 * tube - 0.08  # room for the top box behind the rear wheel
    yf, yr, hub = -wb / 2 - 0.04, wb / 2 - 0.04, r + tube
    parts = moto_wheel(r, tube, [0, yf, hub]) + moto_wheel(r, tube, [0, yr, hub])
    top = hub + rng.uniform(0.33, 0.37)
    fy = yf + 0.13
    for sx in (-1, 1):
        parts.append((segment([sx * 0.05, yf, hub], [sx * 0.05, fy, top], 0.017), "metal"))
    fw = rng.uniform(0.17, 0.2)
    parts.append((hull([[sx * 0.06, fy - 0.07, top - 0.1] for sx in (-1, 1)] + [[sx * fw, fy + 0.02, top] for sx in (-1, 1)]
                       + [[sx * fw * 0.8, fy + 0.06, hub] for sx in (-1, 1)]
                       + [[sx * 0.08, fy + 0.02, top + 0.06] for sx in (-1, 1)]), "body"))
    screen = rng.uniform(0.12, 0.18)
    parts.append((hull([[sx * 0.08, fy + 0.0, top + 0.04] for sx in (-1, 1)]
                       + [[sx * 0.09, fy + 0.06, top + 0.04 + screen] for sx in (-1, 1)]
                       + [[sx * 0.08, fy + 0.03, top + 0.05] for sx in (-1, 1)]), "glass"))
    parts.append((segment([-0.22, fy + 0.1, top + 0.02], [0.22, fy + 0.1, top + 0.02], 0.012), "metal"))
    parts.append((ellipsoid([0.11, 0.18, 0.08], [0, fy + 0.2, top - 0.05]), "body"))  # the tank
    parts.append((box([0.16, 0.36, 0.14], [0, 0.05, hub + 0.02]), "metal"))  # engine and frame
    seat_z = hub + rng.uniform(0.24, 0.28)
    parts.append((box([0.17, 0.2, 0.05], [0, fy + 0.38, seat_z]), "trim"))
    parts.append((box([0.16, 0.16, 0.05], [0, fy + 0.55, seat_z + 0.04]), "trim"))
    pw, ph = rng.uniform(0.08, 0.1), rng.uniform(0.16, 0.2)
    for sx in (-1, 1):  # panniers
        parts.append((box([pw, 0.24, ph], [sx * (0.09 + pw / 2), yr - 0.02, hub + 0.1]), "body"))
        parts.append((segment([sx * 0.06, 0.1, hub - 0.05], [sx * 0.2, 0.0, hub + 0.05], 0.012), "metal"))  # crash bars
    parts.append((box([0.28, 0.1, 0.06], [0, yr - 0.02, hub + 0.18]), "body"))  # the pannier bridge
    parts.append((box([0.22, 0.16, 0.14], [0, yr + 0.1, seat_z + 0.06]), "body"))  # the top box
    parts.append((box([0.24, 0.08, 0.02], [0, yr + 0.02, seat_z + 0.02]), "metal"))
    return parts


def pybullet_bicycle() -> list[tuple[trimesh.Trimesh, str]]:
    """The real bicycle mesh that pybullet ships (``pybullet_data/bicycle/bike.urdf``), assembled
    at its rest pose with pybullet's own forward kinematics.

    The URDF's left frame half is a mirrored copy of the right one with inverted winding (not
    watertight), so it is rebuilt by mirroring the right half. The bike rides along +x; it is
    turned so that its front faces -y (PASCAL3D+).
    """
    import pybullet as pb
    import pybullet_data

    folder = Path(pybullet_data.getDataPath()) / "bicycle"
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(folder / "bike.urdf"), physicsClientId=cid)
        visuals = pb.getVisualShapeData(body, physicsClientId=cid)
        links = {j: pb.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=cid)[4:6]
                 for j in range(pb.getNumJoints(body, physicsClientId=cid))}
    finally:
        pb.disconnect(cid)
    links[-1] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # the base link frame (loaded at the origin)

    def pose(pos, quat) -> np.ndarray:
        x, y, z, w = quat
        T = trimesh.transformations.quaternion_matrix([w, x, y, z])
        T[:3, 3] = pos
        return T

    roles = {"frame": "body", "handlebar": "metal", "wheel": "trim"}
    parts = []
    for v in visuals:
        name = Path(v[4].decode() if isinstance(v[4], bytes) else v[4]).name
        if name == "frame_scaled_left.stl":
            mesh = trimesh.load(folder / "files" / "frame_scaled_right.stl", force="mesh")
            mesh.apply_transform(np.diag([1.0, 1.0, -1.0, 1.0]))  # trimesh re-winds faces on a mirror
        else:
            mesh = trimesh.load(folder / "files" / name, force="mesh")
        mesh.apply_scale(v[3])
        mesh.apply_transform(pose(*links[v[1]]) @ pose(v[5], v[6]))
        parts.append((mesh, next(r for k, r in roles.items() if k in name)))
    turn = trimesh.transformations.rotation_matrix(-math.pi / 2, [0, 0, 1])  # +x (front) -> -y
    for m, _ in parts:
        m.apply_transform(turn)
    return parts
