"""Bottle subtypes: designs that differ in structure (the profile of shoulder and neck, a ridged or a
square body, a handle, a trigger head), each with random proportions.

Built upright on z = 0 and about 1 tall (the catalogue normalises the longest extent to 1); a
handle or a spray nozzle points along y (the nozzle to the front, -y).
"""
from __future__ import annotations

import numpy as np
import trimesh

from ntdm.data.cad.primitives import Part, box, cylinder, hull, polyline, revolve, rounded_box


def wine_bottle(rng: np.random.Generator) -> list[Part]:
    """A glass bottle: a slim cylinder, a conical shoulder, a long neck with a lip, a cap and a label."""
    R = rng.uniform(0.12, 0.17)
    body_h = rng.uniform(0.45, 0.65)
    neck_r = R * rng.uniform(0.25, 0.4)
    shoulder = rng.uniform(0.1, 0.2)
    top = 1.0
    profile = [[0, 0], [R * 0.95, 0], [R, 0.02], [R, body_h], [neck_r, body_h + shoulder],
               [neck_r, top - 0.06], [neck_r * 1.15, top - 0.06], [neck_r * 1.15, top], [0, top]]
    body = trimesh.creation.revolve(np.array(profile), sections=32)
    cap = cylinder(neck_r * 1.2, 0.07, [0, 0, top - 0.03], "z", sections=24)
    label = cylinder(R * 1.01, body_h * 0.4, [0, 0, body_h * 0.5], "z", sections=32)
    return [(body, "glass"), (cap, "trim"), (label, "body")]


def water_bottle(rng: np.random.Generator) -> list[Part]:
    """A plastic bottle: a ridged body with a grip waist, a short dome, a wide screw cap."""
    R, top = rng.uniform(0.13, 0.17), 1.0
    neck_r = R * rng.uniform(0.38, 0.45)
    dome = rng.uniform(0.16, 0.22)
    body_h = top - dome - 0.08
    waist_z, waist = rng.uniform(0.4, 0.55) * body_h, rng.uniform(0.82, 0.9)
    n_ridges = int(rng.integers(5, 9))
    profile = [[0, 0], [R * 0.9, 0], [R, 0.03]]
    for z in np.linspace(0.08, body_h, 2 * n_ridges + 1)[:-1]:  # ridges: the radius steps in and out
        r = R * (waist if abs(z - waist_z) < body_h * 0.12 else 1.0)
        profile.append([r * (0.94 if len(profile) % 2 else 1.0), z])
    profile += [[R, body_h], [neck_r * 1.05, body_h + dome], [neck_r, top - 0.08], [0, top - 0.08]]
    body = revolve(profile, sections=32)
    cap = cylinder(neck_r * 1.25, 0.08, [0, 0, top - 0.04], "z", sections=24)
    label = cylinder(R * 1.01, body_h * 0.25, [0, 0, body_h * 0.75], "z", sections=32)
    return [(body, "glass"), (cap, "trim"), (label, "body")]


def jug(rng: np.random.Generator) -> list[Part]:
    """A pitcher: a wide bellied body, a short neck with a pouring lip at the front, a handle at the back."""
    R, top = rng.uniform(0.24, 0.3), 1.0
    neck_r = R * rng.uniform(0.5, 0.65)
    belly = rng.uniform(0.35, 0.5)
    profile = [[0, 0], [R * 0.8, 0], [R * 0.95, 0.05], [R, belly], [R * 0.9, belly + 0.2],
               [neck_r, top - 0.12], [neck_r * 1.08, top], [0, top]]
    body = revolve(profile, sections=32)
    spout = hull([[sx * neck_r * 0.45, -neck_r * 0.6, z] for sx in (-1, 1) for z in (top - 0.1, top - 0.01)]
                 + [[sx * neck_r * 0.25, -neck_r * 1.3, top + 0.02] for sx in (-1, 1)]
                 + [[0, -neck_r * 1.2, top - 0.05]])
    out = R + rng.uniform(0.08, 0.13)  # how far the handle stands out behind the body
    loop = [[0, R * 0.85, belly - 0.05], [0, out, belly + 0.05], [0, out, top - 0.22], [0, (out + neck_r) / 2, top - 0.1],
            [0, neck_r * 0.8, top - 0.09]]
    handle = [(m, "body") for m in polyline(loop, rng.uniform(0.025, 0.035))]
    return [(body, "glass"), (spout, "glass")] + handle


def spray_bottle(rng: np.random.Generator) -> list[Part]:
    """A trigger sprayer: a round body, a neck collar, a trigger head with a forward nozzle and a trigger."""
    R, body_h = rng.uniform(0.15, 0.19), rng.uniform(0.55, 0.65)
    neck_r = R * rng.uniform(0.35, 0.45)
    profile = [[0, 0], [R * 0.95, 0], [R, 0.03], [R, body_h], [neck_r * 1.1, body_h + 0.08],
               [neck_r, body_h + 0.12], [0, body_h + 0.12]]
    body = revolve(profile, sections=32)
    collar_z = body_h + 0.15
    collar = cylinder(neck_r * 1.4, 0.07, [0, 0, collar_z], "z", sections=24)
    head_h, reach = rng.uniform(0.16, 0.2), rng.uniform(0.2, 0.26)
    z0 = collar_z + 0.03
    head = hull([[sx * neck_r * 1.1, y, z] for sx in (-1, 1) for y, z in
                 ((neck_r, z0), (neck_r * 1.3, z0 + head_h), (-reach, z0 + head_h * 0.95),
                  (-reach + 0.02, z0 + head_h * 0.5), (-neck_r, z0))])
    nozzle = cylinder(0.025, 0.04, [0, -reach - 0.015, z0 + head_h * 0.75], "y")
    trigger = hull([[sx * neck_r * 0.5, y, z] for sx in (-1, 1) for y, z in
                    ((-reach * 0.55, z0 + head_h * 0.45), (-reach * 0.75, z0 + head_h * 0.4),
                     (-reach * 0.6, z0 - 0.12), (-reach * 0.52, z0 - 0.11))])
    return [(body, "glass"), (collar, "trim"), (head, "body"), (nozzle, "trim"), (trigger, "trim")]


def liquor_bottle(rng: np.random.Generator) -> list[Part]:
    """A spirits bottle: a square body with rounded edges, a short neck and a tall stopper."""
    Wd, Dp = rng.uniform(0.28, 0.36), rng.uniform(0.2, 0.28)
    body_h, top = rng.uniform(0.6, 0.7), 1.0
    neck_r = rng.uniform(0.05, 0.07)
    body = rounded_box([Wd, Dp, body_h], [0, 0, body_h / 2], rng.uniform(0.02, 0.05))
    shoulder = hull([[sx * Wd / 2 * 0.92, sy * Dp / 2 * 0.92, body_h - 0.02] for sx in (-1, 1) for sy in (-1, 1)]
                    + [[sx * neck_r, sy * neck_r, body_h + 0.06] for sx in (-1, 1) for sy in (-1, 1)])
    neck = cylinder(neck_r, top - body_h - 0.12, [0, 0, (body_h + top - 0.1) / 2 + 0.02], "z", sections=20)
    stopper = cylinder(neck_r * 1.35, 0.1, [0, 0, top - 0.05], "z", sections=20)
    label = box([Wd * 0.7, Dp + 0.01, body_h * 0.4], [0, 0, body_h * 0.45])
    return [(body, "glass"), (shoulder, "glass"), (neck, "glass"), (stopper, "trim"), (label, "body")]


def beer_bottle(rng: np.random.Generator) -> list[Part]:
    """A beer bottle: a shorter body, a long curved shoulder into the neck, a crown cap, two labels."""
    R = rng.uniform(0.14, 0.18)
    body_h = rng.uniform(0.4, 0.5)
    neck_r = R * rng.uniform(0.3, 0.36)
    top = 1.0
    neck_z = body_h + rng.uniform(0.25, 0.32)
    profile = [[0, 0], [R * 0.95, 0], [R, 0.02], [R, body_h], [R * 0.9, body_h + 0.07], [R * 0.62, body_h + 0.16],
               [neck_r, neck_z], [neck_r, top - 0.05], [neck_r * 1.2, top - 0.045], [neck_r * 1.2, top - 0.02],
               [neck_r * 0.9, top], [0, top]]
    body = revolve(profile, sections=32)
    cap = cylinder(neck_r * 1.25, 0.035, [0, 0, top - 0.015], "z", sections=20)
    label = cylinder(R * 1.01, body_h * 0.45, [0, 0, body_h * 0.5], "z", sections=32)
    neck_label = cylinder(neck_r * 1.06, 0.08, [0, 0, neck_z + 0.06], "z", sections=20)
    return [(body, "glass"), (cap, "trim"), (label, "body"), (neck_label, "body")]
