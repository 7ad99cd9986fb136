"""Car subtypes: nine designs that differ in structure (where the cabin sits, how long and tall it
is, an open bed, a spare wheel, a spoiler), each drawn with random proportions per instance.

Every car is a side-profile body swept across its width, a glass cabin (greenhouse) on top, four
wheels, and a nose that is told apart from the tail as on a real car: the nose is lower than the
tail, carries a dark grille between two metal headlights, and the tail two dark lamps. Length runs
along y with the front at -y; the catalogue normalises the longest extent to 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, extrude_x, hull, wheel


@dataclass(frozen=True)
class CarShape:
    """One instance's proportions (object units; length 1 along y, the front at y = -0.5)."""

    width: float  # across x
    body_h: float  # the body's height above its floor z0
    wheel_r: float
    clearance: float  # floor height as a fraction of the wheel radius
    nose_drop: float  # how much lower the nose is than the body top, fraction of body_h
    hood_end: float  # y where the hood meets the windscreen's foot
    cabin: tuple[float, float, float, float]  # y of the greenhouse: foot front, foot rear, roof front, roof rear
    roof_h: float  # the greenhouse's height above the body top
    wheelbase: float  # distance between the axles, fraction of the length


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def car_parts(s: CarShape) -> list[Part]:
    """Body, cabin, wheels, lights and grille of one car."""
    L, W = 1.0, s.width
    z0 = s.wheel_r * s.clearance
    top = z0 + s.body_h
    nose_top = top - s.nose_drop * s.body_h
    body = extrude_x([(-L / 2, z0), (L / 2, z0), (L / 2, top - 0.03), (L / 2 - 0.03, top), (s.hood_end, top),
                      (-L / 2 + 0.04, nose_top), (-L / 2, nose_top - 0.02)], -W / 2, W / 2)
    parts: list[Part] = [(body, "body")]
    f0, f1, r0, r1 = s.cabin
    # The cabin's foot must lie on the body top: between the hood's end and the tail.
    f0 = max(f0, s.hood_end - 0.02)
    cab = hull([[sx * W * 0.47, f0, top - 0.005] for sx in (-1, 1)] + [[sx * W * 0.47, f1, top - 0.005] for sx in (-1, 1)]
               + [[sx * W * 0.41, r0, top + s.roof_h] for sx in (-1, 1)] + [[sx * W * 0.41, r1, top + s.roof_h] for sx in (-1, 1)])
    parts.append((cab, "glass"))
    face_h = nose_top - z0
    for sx in (-1, 1):  # headlights just proud of the nose, tail lamps at the rear
        parts.append((box([W * 0.2, 0.02, face_h * 0.3], [sx * W * 0.32, -L / 2, z0 + face_h * 0.7]), "metal"))
        parts.append((box([W * 0.18, 0.02, s.body_h * 0.18], [sx * W * 0.33, L / 2, top - s.body_h * 0.25]), "trim"))
    parts.append((box([W * 0.34, 0.02, face_h * 0.45], [0, -L / 2, z0 + face_h * 0.42]), "trim"))
    tw = 0.07
    for sy in (-1, 1):
        for sx in (-1, 1):
            parts.append((wheel(s.wheel_r, tw, [sx * (W / 2 - tw / 2 + 0.01), sy * s.wheelbase / 2, s.wheel_r]), "trim"))
    return parts


def sedan(rng: np.random.Generator) -> list[Part]:
    """Three boxes: hood, cabin in the middle, a boot behind it."""
    return car_parts(CarShape(width=_u(rng, 0.38, 0.42), body_h=_u(rng, 0.13, 0.16), wheel_r=_u(rng, 0.07, 0.08),
                              clearance=_u(rng, 0.7, 0.85), nose_drop=_u(rng, 0.3, 0.4), hood_end=_u(rng, -0.22, -0.16),
                              cabin=(-0.2, _u(rng, 0.24, 0.3), _u(rng, -0.06, -0.02), _u(rng, 0.14, 0.19)),
                              roof_h=_u(rng, 0.12, 0.14), wheelbase=_u(rng, 0.6, 0.64)))


def hatchback(rng: np.random.Generator) -> list[Part]:
    """Two boxes, short: the cabin runs to the tail, which slopes."""
    return car_parts(CarShape(width=_u(rng, 0.44, 0.49), body_h=_u(rng, 0.15, 0.18), wheel_r=_u(rng, 0.075, 0.085),
                              clearance=_u(rng, 0.75, 0.9), nose_drop=_u(rng, 0.3, 0.4), hood_end=_u(rng, -0.24, -0.18),
                              cabin=(-0.22, 0.5, _u(rng, -0.04, 0.02), _u(rng, 0.3, 0.38)),
                              roof_h=_u(rng, 0.15, 0.18), wheelbase=_u(rng, 0.64, 0.7)))


def suv(rng: np.random.Generator) -> list[Part]:
    """Tall body on big wheels, a long tall cabin to an upright tail, roof rails."""
    parts = car_parts(CarShape(width=_u(rng, 0.43, 0.47), body_h=_u(rng, 0.19, 0.23), wheel_r=_u(rng, 0.09, 0.105),
                               clearance=_u(rng, 1.0, 1.2), nose_drop=_u(rng, 0.15, 0.25),
                               hood_end=_u(rng, -0.24, -0.18), cabin=(-0.2, 0.5, _u(rng, -0.08, -0.03), 0.47),
                               roof_h=_u(rng, 0.15, 0.19), wheelbase=_u(rng, 0.6, 0.65)))
    if rng.random() < 0.7:
        roof, W = parts[1][0].bounds[1][2], parts[0][0].bounds[1][0] * 2
        for sx in (-1, 1):
            parts.append((box([0.02, 0.5, 0.025], [sx * W * 0.36, 0.15, roof + 0.01]), "metal"))
    return parts


def minivan(rng: np.random.Generator) -> list[Part]:
    """One box: a short nose, a windscreen that starts far forward, a tall cabin to the tail."""
    return car_parts(CarShape(width=_u(rng, 0.4, 0.44), body_h=_u(rng, 0.16, 0.19), wheel_r=_u(rng, 0.07, 0.08),
                              clearance=_u(rng, 0.8, 0.95), nose_drop=_u(rng, 0.2, 0.3), hood_end=_u(rng, -0.4, -0.34),
                              cabin=(-0.38, 0.5, _u(rng, -0.22, -0.16), 0.48),
                              roof_h=_u(rng, 0.2, 0.25), wheelbase=_u(rng, 0.62, 0.68)))


def pickup(rng: np.random.Generator) -> list[Part]:
    """A short tall cabin over the front half and an open load bed behind it."""
    W = _u(rng, 0.38, 0.42)
    shape = CarShape(width=W, body_h=_u(rng, 0.16, 0.2), wheel_r=_u(rng, 0.085, 0.1), clearance=_u(rng, 1.0, 1.2),
                     nose_drop=_u(rng, 0.15, 0.25), hood_end=_u(rng, -0.26, -0.2),
                     cabin=(-0.22, _u(rng, 0.06, 0.12), _u(rng, -0.12, -0.08), _u(rng, 0.04, 0.1)),
                     roof_h=_u(rng, 0.15, 0.18), wheelbase=_u(rng, 0.62, 0.68))
    parts = car_parts(shape)
    top = shape.wheel_r * shape.clearance + shape.body_h
    bed0, wall_h, t = shape.cabin[1] + 0.03, _u(rng, 0.06, 0.09), 0.02
    for sx in (-1, 1):  # the bed's side walls and tailgate
        parts.append((box([t, 0.5 - bed0, wall_h], [sx * (W / 2 - t / 2), (bed0 + 0.5) / 2, top + wall_h / 2]), "body"))
    parts.append((box([W, t, wall_h], [0, 0.5 - t / 2, top + wall_h / 2]), "body"))
    parts.append((box([W, t, wall_h], [0, bed0 + t / 2, top + wall_h / 2]), "body"))
    return parts


def sports(rng: np.random.Generator) -> list[Part]:
    """Low and wide: a long hood, a small cabin set back, often a rear wing."""
    W = _u(rng, 0.42, 0.46)
    shape = CarShape(width=W, body_h=_u(rng, 0.09, 0.11), wheel_r=_u(rng, 0.07, 0.08), clearance=_u(rng, 0.55, 0.7),
                     nose_drop=_u(rng, 0.35, 0.5), hood_end=_u(rng, -0.1, -0.04),
                     cabin=(-0.08, _u(rng, 0.3, 0.38), _u(rng, 0.06, 0.1), _u(rng, 0.2, 0.26)),
                     roof_h=_u(rng, 0.08, 0.1), wheelbase=_u(rng, 0.58, 0.62))
    parts = car_parts(shape)
    if rng.random() < 0.6:
        top = shape.wheel_r * shape.clearance + shape.body_h
        h = _u(rng, 0.05, 0.07)
        parts.append((box([W * 0.9, 0.07, 0.012], [0, 0.44, top + h]), "trim"))
        for sx in (-1, 1):
            parts.append((box([0.015, 0.03, h], [sx * W * 0.3, 0.44, top + h / 2]), "trim"))
    return parts


def jeep(rng: np.random.Generator) -> list[Part]:
    """Boxy off-roader: a flat nose, an upright windscreen, a squared cabin and a spare wheel on the tail."""
    shape = CarShape(width=_u(rng, 0.44, 0.5), body_h=_u(rng, 0.17, 0.2), wheel_r=_u(rng, 0.1, 0.115),
                     clearance=_u(rng, 1.1, 1.3), nose_drop=_u(rng, 0.05, 0.12), hood_end=_u(rng, -0.18, -0.12),
                     cabin=(-0.14, 0.46, _u(rng, -0.13, -0.1), 0.46), roof_h=_u(rng, 0.17, 0.21),
                     wheelbase=_u(rng, 0.56, 0.62))
    parts = car_parts(shape)
    z0 = shape.wheel_r * shape.clearance
    parts.append((cylinder(shape.wheel_r * 0.9, 0.06, [0, 0.5 + 0.03, z0 + shape.body_h * 0.6], "y"), "trim"))
    for sy in (-1, 1):  # wheel-arch flares
        for sx in (-1, 1):
            parts.append((box([0.04, shape.wheel_r * 2.4, 0.025],
                              [sx * (shape.width / 2 + 0.01), sy * shape.wheelbase / 2, 2 * shape.wheel_r + 0.01]), "trim"))
    return parts


def microcar(rng: np.random.Generator) -> list[Part]:
    """Very short and tall: almost no hood, the cabin over nearly the whole length."""
    return car_parts(CarShape(width=_u(rng, 0.56, 0.64), body_h=_u(rng, 0.2, 0.24), wheel_r=_u(rng, 0.09, 0.1),
                              clearance=_u(rng, 0.75, 0.9), nose_drop=_u(rng, 0.25, 0.35),
                              hood_end=_u(rng, -0.36, -0.3), cabin=(-0.34, 0.46, _u(rng, -0.2, -0.14), 0.42),
                              roof_h=_u(rng, 0.24, 0.3), wheelbase=_u(rng, 0.66, 0.72)))


def wagon(rng: np.random.Generator) -> list[Part]:
    """A long estate: a sedan's nose with the cabin run to an upright tail."""
    return car_parts(CarShape(width=_u(rng, 0.37, 0.41), body_h=_u(rng, 0.14, 0.17), wheel_r=_u(rng, 0.07, 0.08),
                              clearance=_u(rng, 0.75, 0.9), nose_drop=_u(rng, 0.3, 0.4), hood_end=_u(rng, -0.24, -0.18),
                              cabin=(-0.22, 0.5, _u(rng, -0.08, -0.03), 0.46), roof_h=_u(rng, 0.13, 0.15),
                              wheelbase=_u(rng, 0.62, 0.66)))
