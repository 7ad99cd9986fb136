"""Aeroplane subtypes: eight designs that differ in structure (wing plan and position, engines and
where they hang, tail layout, propellers, a second wing), each with random proportions.

Built with the fuselage along y (nose at -y), length 1 before the catalogue normalises the
longest extent (for a glider or a light aircraft that is the span) to 1. The canopy or cockpit
windows are glass so that the nose is told apart from the tail.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, ellipsoid, fin, fuselage, hull, segment, wing


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _body(pieces, role: str = "body") -> list[Part]:
    return [(p, role) for p in pieces]


def _nacelle(radius: float, length: float, x: float, y: float, z: float, pylon_to: float | None = None) -> list[Part]:
    """A jet engine: a metal pod with a dark intake ring, hung by a pylon from height ``pylon_to``."""
    out = [(cylinder(radius, length, [x, y, z], "y"), "metal"),
           (cylinder(radius * 0.8, 0.01, [x, y - length / 2 - 0.004, z], "y"), "trim")]
    if pylon_to is not None:
        out.append((box([radius * 0.3, length * 0.7, pylon_to - z], [x, y + length * 0.1, (z + pylon_to) / 2]), "metal"))
    return out


def _propeller(radius: float, x: float, y: float, z: float, rng: np.random.Generator) -> list[Part]:
    """A propeller: two or three thin blades at a random angle about a spinner."""
    n = 2 if rng.random() < 0.5 else 3
    a0 = rng.uniform(0, np.pi)
    out: list[Part] = [(ellipsoid([radius * 0.18, radius * 0.3, radius * 0.18], [x, y - 0.01, z]), "metal")]
    for k in range(n):
        a = a0 + 2 * np.pi * k / n
        tip = [x + radius * np.cos(a), y, z + radius * np.sin(a)]
        out.append((hull([[x, y - 0.004, z], [x, y + 0.004, z], tip, [tip[0], tip[1] + 0.006, tip[2]],
                          [x + 0.12 * radius * np.cos(a + 1.2), y, z + 0.12 * radius * np.sin(a + 1.2)]]), "trim"))
    return out


def _gear(z_floor: float, z_body: float, ys, xs, r: float) -> list[Part]:
    """Fixed landing gear: a strut and a wheel at each (x, y)."""
    out = []
    for x, y in zip(xs, ys):
        out.append((segment([x, y, z_floor + r], [x * 0.6, y, z_body], 0.008), "metal"))
        out.append((cylinder(r, 0.02, [x, y, z_floor + r], "x"), "trim"))
    return out


def airliner(rng: np.random.Generator) -> list[Part]:
    """A long tube, low swept wings with engines hung below, a tall swept fin and a tailplane."""
    R, z = _u(rng, 0.045, 0.055), 0.12
    span = _u(rng, 0.85, 1.0)
    wy, chord = _u(rng, -0.05, 0.03), _u(rng, 0.16, 0.2)
    parts = _body(fuselage(1.0, R, z, nose=0.12, tail=0.3, tail_radius=0.2, tail_rise=R * 0.6))
    parts += _body(wing(wy, chord, span, chord * 0.3, _u(rng, 0.16, 0.22), z - R * 0.5, 0.018, dihedral=0.03))
    parts += _body([fin(0.34, 0.14, _u(rng, 0.15, 0.2), 0.06, 0.1, z + R * 0.4, 0.012)])
    parts += _body(wing(0.42, 0.09, span * _u(rng, 0.3, 0.38), 0.035, 0.06, z + R * 0.3, 0.01))
    n_eng = 4 if rng.random() < 0.3 else 2
    for k in ((0.3, 0.62) if n_eng == 4 else (0.34,)):
        for sx in (-1, 1):
            parts += _nacelle(R * 0.55, 0.11, sx * span / 2 * k, wy - chord * 0.25, z - R * 1.25, z - R * 0.5 + 0.015)
    parts.append((ellipsoid([R * 0.7, 0.04, R * 0.35], [0, -0.44, z + R * 0.45]), "glass"))
    return parts


def fighter(rng: np.random.Generator) -> list[Part]:
    """A short pointed fuselage, a delta wing at mid height, one or two fins, side intakes."""
    R, z = _u(rng, 0.045, 0.06), 0.1
    span = _u(rng, 0.5, 0.65)
    parts = _body(fuselage(1.0, R, z, nose=0.3, tail=0.15, tail_radius=0.7))
    root = _u(rng, 0.4, 0.5)
    parts += _body(wing(0.2, root, span, _u(rng, 0.03, 0.06), root * 0.8, z, 0.014, x0=R * 0.5))
    if rng.random() < 0.5:  # twin canted fins
        for sx in (-1, 1):
            parts += _body([fin(0.3, 0.14, _u(rng, 0.12, 0.16), 0.05, 0.1, z + R * 0.6, 0.008, x=sx * R * 0.8,
                                cant=sx * 0.03)])
    else:
        parts += _body([fin(0.28, 0.17, _u(rng, 0.15, 0.2), 0.05, 0.13, z + R * 0.6, 0.01)])
    for sx in (-1, 1):
        parts.append((box([0.04, 0.18, R * 1.2], [sx * R * 1.05, -0.05, z - R * 0.1]), "trim"))
    parts.append((ellipsoid([R * 0.55, 0.12, R * 0.5], [0, -0.2, z + R * 0.8]), "glass"))
    return parts


def light_aircraft(rng: np.random.Generator) -> list[Part]:
    """A single-engine propeller plane: a straight high (or low) wing of long span, fixed gear."""
    R, z = _u(rng, 0.06, 0.075), 0.16
    span = _u(rng, 1.2, 1.45)
    high = rng.random() < 0.6
    wz = z + R * 0.9 if high else z - R * 0.7
    chord = _u(rng, 0.15, 0.19)
    parts = _body(fuselage(1.0, R, z, nose=0.1, tail=0.5, tail_radius=0.25, tail_rise=R * 0.4))
    parts += _body(wing(-0.12, chord, span, chord * 0.85, 0.02, wz, 0.02, dihedral=0.02))
    parts += _body([fin(0.36, 0.13, _u(rng, 0.13, 0.17), 0.07, 0.07, z + R * 0.2, 0.01)])
    parts += _body(wing(0.42, 0.09, span * 0.32, 0.07, 0.02, z + R * 0.2, 0.01))
    parts += _propeller(_u(rng, 0.09, 0.12), 0, -0.505, z, rng)
    parts += _gear(0.0, z - R * 0.6, [-0.3, -0.05, -0.05], [0.0, -0.09, 0.09], 0.025)
    parts.append((box([R * 1.7, 0.14, R * 0.9], [0, -0.2, z + R * 0.45]), "glass"))
    return parts


def glider(rng: np.random.Generator) -> list[Part]:
    """Very long, slender straight wings on a thin tapering fuselage, a T-tail."""
    R, z = _u(rng, 0.035, 0.045), 0.08
    span = _u(rng, 1.9, 2.3)
    parts = _body(fuselage(1.0, R, z, nose=0.18, tail=0.6, tail_radius=0.25))
    parts += _body(wing(-0.12, _u(rng, 0.07, 0.09), span, 0.035, 0.03, z + R * 0.6, 0.012, dihedral=0.06))
    h = _u(rng, 0.13, 0.17)
    parts += _body([fin(0.38, 0.1, h, 0.06, 0.05, z, 0.008)])
    parts += _body(wing(0.4 + 0.05, 0.05, span * 0.14, 0.035, 0.01, z + h, 0.008))
    parts.append((ellipsoid([R * 0.85, 0.11, R * 0.7], [0, -0.3, z + R * 0.6]), "glass"))
    return parts


def transport(rng: np.random.Generator) -> list[Part]:
    """A cargo transport: a fat fuselage, a high straight wing with four propellers, a T-tail.

    The tail sweeps up behind the fuselage (a loading ramp's)."""
    R, z = _u(rng, 0.075, 0.09), 0.14
    span = _u(rng, 1.05, 1.2)
    wz = z + R * 0.95
    chord = _u(rng, 0.14, 0.17)
    parts = _body(fuselage(1.0, R, z, nose=0.1, tail=0.35, tail_radius=0.3, tail_rise=R * 0.9))
    parts += _body(wing(-0.05, chord, span, chord * 0.55, 0.05, wz, 0.022, dihedral=-0.01))
    h = _u(rng, 0.15, 0.19)
    parts += _body([fin(0.3, 0.17, h, 0.09, 0.1, z + R * 0.8, 0.013)])
    parts += _body(wing(0.38 + 0.06, 0.08, span * 0.36, 0.05, 0.05, z + R * 0.8 + h, 0.01))
    for k in (0.22, 0.42):
        for sx in (-1, 1):
            x = sx * span / 2 * k
            parts.append((cylinder(R * 0.3, 0.14, [x, -0.08, wz - 0.01], "y"), "metal"))
            parts += _propeller(0.07, x, -0.155, wz - 0.01, rng)
    parts.append((box([R * 1.2, 0.06, R * 0.5], [0, -0.45, z + R * 0.4]), "glass"))
    return parts


def biplane(rng: np.random.Generator) -> list[Part]:
    """Two straight wings stacked with struts between them, a radial engine, fixed gear."""
    R, z = _u(rng, 0.06, 0.075), 0.17
    span = _u(rng, 0.95, 1.15)
    chord = _u(rng, 0.15, 0.18)
    gap = _u(rng, 0.13, 0.17)
    lower, upper = z - R * 0.6, z - R * 0.6 + gap
    parts = _body(fuselage(1.0, R, z, nose=0.06, tail=0.55, tail_radius=0.25))
    parts += _body(wing(-0.2, chord, span * 0.9, chord, 0.0, lower, 0.018, dihedral=0.02))
    parts += _body(wing(-0.24, chord, span, chord, 0.0, upper, 0.018))
    for sx in (-1, 1):
        for dy in (-chord * 0.3, chord * 0.3):
            parts.append((segment([sx * span * 0.36, -0.22 + dy, lower], [sx * span * 0.38, -0.24 + dy, upper], 0.006),
                          "metal"))
    parts += _body([fin(0.37, 0.12, _u(rng, 0.11, 0.14), 0.08, 0.04, z + R * 0.2, 0.01)])
    parts += _body(wing(0.42, 0.09, span * 0.3, 0.07, 0.0, z, 0.01))
    parts.append((cylinder(R * 1.1, 0.06, [0, -0.47, z], "y"), "metal"))
    parts += _propeller(_u(rng, 0.12, 0.15), 0, -0.51, z, rng)
    parts += _gear(0.0, z - R * 0.7, [-0.3, -0.3], [-0.1, 0.1], 0.035)
    return parts


def turboprop(rng: np.random.Generator) -> list[Part]:
    """A regional twin: a straight wing with two propeller nacelles, a conventional tail."""
    R, z = _u(rng, 0.05, 0.06), 0.13
    span = _u(rng, 0.95, 1.1)
    high = rng.random() < 0.5
    wz = z + R * 0.9 if high else z - R * 0.6
    chord = _u(rng, 0.12, 0.15)
    parts = _body(fuselage(1.0, R, z, nose=0.12, tail=0.3, tail_radius=0.25, tail_rise=R * 0.5))
    parts += _body(wing(-0.04, chord, span, chord * 0.6, 0.03, wz, 0.018, dihedral=0.02))
    h = _u(rng, 0.14, 0.18)
    if rng.random() < 0.5:  # T-tail
        parts += _body([fin(0.33, 0.15, h, 0.08, 0.1, z + R * 0.5, 0.011)])
        parts += _body(wing(0.43 + 0.05, 0.07, span * 0.3, 0.04, 0.03, z + R * 0.5 + h, 0.009))
    else:
        parts += _body([fin(0.33, 0.15, h, 0.08, 0.1, z + R * 0.5, 0.011)])
        parts += _body(wing(0.43, 0.08, span * 0.32, 0.04, 0.04, z + R * 0.4, 0.009))
    for sx in (-1, 1):
        x = sx * span * 0.18
        parts.append((cylinder(R * 0.45, 0.18, [x, -0.07, wz - 0.01], "y"), "metal"))
        parts += _propeller(_u(rng, 0.07, 0.09), x, -0.165, wz - 0.01, rng)
    parts.append((ellipsoid([R * 0.7, 0.04, R * 0.35], [0, -0.44, z + R * 0.45]), "glass"))
    return parts


def business_jet(rng: np.random.Generator) -> list[Part]:
    """A slender fuselage, low swept wings, two engines on the rear fuselage, a T-tail."""
    R, z = _u(rng, 0.045, 0.055), 0.1
    span = _u(rng, 0.8, 0.95)
    chord = _u(rng, 0.15, 0.19)
    parts = _body(fuselage(1.0, R, z, nose=0.2, tail=0.3, tail_radius=0.25, tail_rise=R * 0.5))
    parts += _body(wing(0.0, chord, span, chord * 0.35, _u(rng, 0.14, 0.2), z - R * 0.6, 0.016, dihedral=0.03))
    h = _u(rng, 0.15, 0.19)
    parts += _body([fin(0.3, 0.16, h, 0.08, 0.13, z + R * 0.5, 0.011)])
    parts += _body(wing(0.43 + 0.09, 0.08, span * 0.33, 0.04, 0.05, z + R * 0.5 + h, 0.009))
    for sx in (-1, 1):
        parts += _nacelle(R * 0.5, 0.12, sx * R * 1.7, 0.3, z + R * 0.4)
        parts.append((box([R * 1.2, 0.05, 0.01], [sx * R * 1.1, 0.3, z + R * 0.4]), "metal"))
    parts.append((ellipsoid([R * 0.75, 0.05, R * 0.4], [0, -0.38, z + R * 0.45]), "glass"))
    return parts
