"""Bus and train subtypes: designs that differ in structure (one deck or two, a bonnet, an
articulation, luggage bays; locomotives with a hood, a boiler or a streamlined nose, multi-car
units, a tram with its pantograph), each with random proportions.

Built along y with the front at -y, the wheels on z = 0, about 1 long before the catalogue
normalises the longest extent to 1. The front carries the windscreen (glass), so that the nose is
told apart from the tail.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, ellipsoid, extrude_x, hull, polyline, rounded_box


def _wheels(ys, half_track: float, r: float, width: float = 0.04) -> list[Part]:
    """A pair of wheels at each y, their outer faces at x = +-half_track."""
    return [(cylinder(r, width, [sx * (half_track - width / 2), y, r], "x"), "trim") for y in ys for sx in (-1, 1)]


# ---- Buses ----

def _bus_body(y0: float, y1: float, W: float, z0: float, H: float, rounding: float) -> Part:
    return rounded_box([W, y1 - y0, H], [0, (y0 + y1) / 2, z0 + H / 2], rounding), "body"


def _window_band(y0: float, y1: float, W: float, z: float, h: float) -> Part:
    """A glass band round the body's sides at height z (centre) from y0 to y1."""
    return box([W * 1.02, y1 - y0, h], [0, (y0 + y1) / 2, z]), "glass"


def city_bus(rng: np.random.Generator) -> list[Part]:
    """A single-decker city bus: a tall box with a window band, a flat windscreen, two or three axles."""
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


def double_decker(rng: np.random.Generator) -> list[Part]:
    """A double-decker: a very tall body with two window bands and a windscreen on each deck."""
    L, W = 1.0, rng.uniform(0.22, 0.26)
    H = rng.uniform(0.38, 0.44)
    r = rng.uniform(0.045, 0.055)
    z0 = r * 0.8
    parts = [_bus_body(-L / 2, L / 2, W, z0, H, 0.025)]
    for frac in (0.38, 0.8):  # lower and upper deck
        parts.append(_window_band(-L / 2 + 0.04, L / 2 - 0.03, W, z0 + H * frac, H * 0.17))
        parts.append((box([W * 0.88, 0.012, H * 0.2], [0, -L / 2, z0 + H * frac]), "glass"))
    parts.append((box([W * 1.01, L * 0.98, 0.012], [0, 0, z0 + H * 0.58]), "trim"))  # the between-decks stripe
    parts += _wheels([-0.3, 0.28] if rng.random() < 0.7 else [-0.3, 0.2, 0.34], W / 2 + 0.005, r)
    return parts


def minibus(rng: np.random.Generator) -> list[Part]:
    """A minibus: a van's short sloping bonnet and raked windscreen before a tall boxy body."""
    L, W = 1.0, rng.uniform(0.3, 0.36)
    H = rng.uniform(0.34, 0.42)
    r = rng.uniform(0.06, 0.075)
    z0 = r * 0.8
    nose = rng.uniform(0.12, 0.18)
    body = extrude_x([(-L / 2, z0), (L / 2, z0), (L / 2, z0 + H), (-L / 2 + nose + 0.12, z0 + H),
                      (-L / 2 + nose, z0 + H * 0.5), (-L / 2, z0 + H * 0.4), (-L / 2, z0 + 0.02)], -W / 2, W / 2)
    parts: list[Part] = [(body, "body")]
    parts.append((hull([[sx * W * 0.44, y, z0 + H * f] for sx in (-1, 1)
                        for y, f in ((-L / 2 + nose + 0.005, 0.55), (-L / 2 + nose + 0.11, 0.95))]
                       + [[sx * W * 0.44, -L / 2 + nose - 0.01, z0 + H * 0.53] for sx in (-1, 1)]), "glass"))
    parts.append(_window_band(-L / 2 + nose + 0.14, L / 2 - 0.04, W, z0 + H * 0.72, H * 0.26))
    parts.append((box([W * 0.8, 0.02, H * 0.12], [0, -L / 2, z0 + H * 0.2]), "trim"))  # grille and bumper
    parts += _wheels([-L / 2 + nose + 0.02, L / 2 - 0.16], W / 2 + 0.005, r, 0.05)
    return parts


def school_bus(rng: np.random.Generator) -> list[Part]:
    """A North American school bus: a long box body behind a protruding engine bonnet and fenders."""
    L, W = 1.0, rng.uniform(0.2, 0.24)
    H = rng.uniform(0.25, 0.3)
    r = rng.uniform(0.045, 0.055)
    z0 = r * 0.9
    bonnet = rng.uniform(0.12, 0.16)
    parts = [_bus_body(-L / 2 + bonnet, L / 2, W, z0, H, 0.02)]
    bh = H * rng.uniform(0.42, 0.5)
    parts.append((extrude_x([(-L / 2, z0 + 0.01), (-L / 2 + bonnet + 0.01, z0), (-L / 2 + bonnet + 0.01, z0 + bh),
                             (-L / 2 + 0.03, z0 + bh * 0.92), (-L / 2, z0 + bh * 0.8)], -W * 0.33, W * 0.33), "body"))
    for sx in (-1, 1):  # front fenders over the front wheels
        parts.append((hull([[sx * x, y, z] for x in (W * 0.3, W * 0.49) for y, z in
                            ((-L / 2 + 0.02, z0 + 0.02), (-L / 2 + bonnet + 0.01, z0 + 0.02),
                             (-L / 2 + bonnet + 0.01, z0 + bh * 0.6), (-L / 2 + 0.05, z0 + bh * 0.55))]), "body"))
    parts.append((box([W * 0.7, 0.01, bh * 0.5], [0, -L / 2 - 0.003, z0 + bh * 0.45]), "trim"))
    parts.append((box([W * 0.9, 0.012, H * 0.3], [0, -L / 2 + bonnet - 0.003, z0 + H * 0.68]), "glass"))
    parts.append(_window_band(-L / 2 + bonnet + 0.05, L / 2 - 0.04, W, z0 + H * 0.68, H * 0.26))
    for z in (0.3, 0.45):  # the rub rails along the sides
        parts.append((box([W * 1.02, L - bonnet - 0.04, 0.008], [0, bonnet / 2, z0 + H * z]), "trim"))
    parts += _wheels([-L / 2 + bonnet * 0.45, L / 2 - 0.18], W / 2 + 0.005, r)
    return parts


def articulated_bus(rng: np.random.Generator) -> list[Part]:
    """An articulated (bendy) bus: two low bodies joined by a bellows, three axles."""
    L, W = 1.0, rng.uniform(0.14, 0.16)
    H = rng.uniform(0.16, 0.19)
    r = rng.uniform(0.028, 0.034)
    z0 = r * 0.8
    joint, gap = rng.uniform(-0.1, -0.02), 0.05
    parts = [_bus_body(-L / 2, joint - gap / 2, W, z0, H, 0.012), _bus_body(joint + gap / 2, L / 2, W, z0, H, 0.012)]
    parts.append((box([W * 0.92, gap + 0.02, H * 0.9], [0, joint, z0 + H * 0.5]), "trim"))  # the bellows
    for y0, y1 in ((-L / 2 + 0.02, joint - gap / 2 - 0.01), (joint + gap / 2 + 0.01, L / 2 - 0.02)):
        parts.append(_window_band(y0, y1, W, z0 + H * 0.62, H * 0.36))
    parts.append((box([W * 0.88, 0.008, H * 0.45], [0, -L / 2, z0 + H * 0.6]), "glass"))
    parts += _wheels([-L / 2 + 0.11, joint - 0.07, L / 2 - 0.1], W / 2 + 0.003, r, 0.025)
    return parts


def coach(rng: np.random.Generator) -> list[Part]:
    """A touring coach: a high floor over luggage bays, a raked windscreen, mirror arms, a tag axle."""
    L, W = 1.0, rng.uniform(0.19, 0.22)
    H = rng.uniform(0.27, 0.31)
    r = rng.uniform(0.04, 0.048)
    z0 = r * 0.7
    rake = rng.uniform(0.03, 0.05)
    body = extrude_x([(-L / 2, z0), (L / 2, z0), (L / 2, z0 + H - 0.02), (L / 2 - 0.02, z0 + H),
                      (-L / 2 + rake, z0 + H), (-L / 2, z0 + H * 0.5)], -W / 2, W / 2)
    parts: list[Part] = [(body, "body")]
    parts.append((hull([[sx * W * 0.45, y, z] for sx in (-1, 1) for y, z in
                        ((-L / 2 - 0.004, z0 + H * 0.5), (-L / 2 + rake - 0.004, z0 + H * 0.97),
                         (-L / 2 + 0.01, z0 + H * 0.5))]), "glass"))
    parts.append(_window_band(-L / 2 + rake + 0.03, L / 2 - 0.03, W, z0 + H * 0.74, H * 0.32))
    for y in np.linspace(-0.2, 0.1, int(rng.integers(3, 5))):  # luggage bay doors
        parts.append((box([W * 1.02, 0.07, H * 0.22], [0, y, z0 + H * 0.22]), "trim"))
    for sx in (-1, 1):  # the mirrors hang forward on curved arms
        parts += [(m, "metal") for m in polyline([[sx * W / 2, -L / 2 + 0.02, z0 + H * 0.9],
                                                  [sx * (W / 2 + 0.03), -L / 2 - 0.02, z0 + H * 0.88],
                                                  [sx * (W / 2 + 0.03), -L / 2 - 0.025, z0 + H * 0.7]], 0.005)]
        parts.append((box([0.012, 0.02, 0.05], [sx * (W / 2 + 0.03), -L / 2 - 0.03, z0 + H * 0.68]), "trim"))
    parts += _wheels([-L / 2 + 0.14, L / 2 - 0.26, L / 2 - 0.16], W / 2 + 0.004, r)
    return parts


# ---- Trains ----

def _bogie(y: float, W: float, r: float, top: float, axles: int = 2, spacing: float = 0.07) -> list[Part]:
    """A bogie centred at y: a frame from the axles up to the underframe at height ``top`` and
    ``axles`` wheel pairs of radius r."""
    ys = [y + spacing * (k - (axles - 1) / 2) for k in range(axles)]
    frame = box([W * 0.85, spacing * axles, top - r * 0.6], [0, y, (top + r * 0.6) / 2])
    return [(frame, "trim")] + _wheels(ys, W * 0.45, r, 0.02)


def commuter_train(rng: np.random.Generator) -> list[Part]:
    """One to three box-shaped passenger cars with a window band, bogies and a sloped glass cab front."""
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


def diesel_locomotive(rng: np.random.Generator) -> list[Part]:
    """A road-switcher locomotive: a narrow engine hood on a wide deck, a cab near the front, handrails, a fuel tank."""
    L, W = 1.0, rng.uniform(0.2, 0.24)
    r = rng.uniform(0.04, 0.05)
    deck_z = r * 2.6
    parts: list[Part] = [(box([W, L, 0.035], [0, 0, deck_z]), "trim")]
    cab_y0, cab_len = -L / 2 + rng.uniform(0.1, 0.16), rng.uniform(0.16, 0.2)
    H = rng.uniform(0.26, 0.3)
    parts.append((box([W * 0.96, cab_len, H], [0, cab_y0 + cab_len / 2, deck_z + H / 2]), "body"))
    parts.append((box([W * 0.98, cab_len * 0.8, H * 0.25], [0, cab_y0 + cab_len / 2, deck_z + H * 0.7]), "glass"))
    parts.append((box([W * 0.8, 0.01, H * 0.25], [0, cab_y0 - 0.002, deck_z + H * 0.7]), "glass"))
    nose_h = H * rng.uniform(0.4, 0.55)
    parts.append((box([W * 0.66, cab_y0 + L / 2 - 0.02, nose_h], [0, (cab_y0 - L / 2) / 2 + 0.01, deck_z + nose_h / 2]),
                  "body"))  # the short hood before the cab
    hood_h = H * rng.uniform(0.75, 0.88)
    y1 = cab_y0 + cab_len
    parts.append((box([W * 0.62, L / 2 - 0.03 - y1, hood_h], [0, (y1 + L / 2 - 0.03) / 2, deck_z + hood_h / 2]), "body"))
    for y in np.linspace(y1 + 0.08, L / 2 - 0.1, 2):  # exhaust stacks
        parts.append((cylinder(0.015, 0.04, [0, y, deck_z + hood_h + 0.015], "z"), "metal"))
    for sx in (-1, 1):  # handrails along the walkways
        parts += [(m, "metal") for m in polyline([[sx * W * 0.47, y1, deck_z], [sx * W * 0.47, y1 + 0.01, deck_z + 0.08],
                                                  [sx * W * 0.47, L / 2 - 0.01, deck_z + 0.08],
                                                  [sx * W * 0.47, L / 2 - 0.01, deck_z]], 0.004)]
    parts.append((rounded_box([W * 0.75, L * 0.3, r * 1.6], [0, 0.0, r * 1.6], r * 0.6), "metal"))  # the fuel tank
    for y in (-L / 2 + 0.17, L / 2 - 0.17):
        parts += _bogie(y, W, r, deck_z, axles=3, spacing=0.075)
    return parts


def high_speed_train(rng: np.random.Generator) -> list[Part]:
    """A high-speed train: a long tapered aerodynamic nose with a swept windscreen, skirts, a second car."""
    W, H = rng.uniform(0.1, 0.12), rng.uniform(0.12, 0.14)
    z0 = 0.03
    nose = rng.uniform(0.22, 0.3)
    front_len = rng.uniform(0.5, 0.55)
    y0 = -0.5
    ys = np.linspace(0, 1, 7)
    rings = []
    for t in ys:  # cross-sections shrinking towards the tip, the tip low
        yy = y0 + nose * t
        s = np.sqrt(t) if t > 0 else 0.08
        zc = z0 + H * (0.25 + 0.25 * s)
        rings += [[sx * W / 2 * max(s, 0.08), yy, zc + sz * H / 2 * max(s, 0.12) * (0.55 + 0.45 * s)]
                  for sx in (-1, 1) for sz in (-1, 1)]
    parts: list[Part] = [(hull(rings + [[sx * W / 2, y0 + front_len, z] for sx in (-1, 1) for z in (z0, z0 + H)]), "body")]
    parts.append((hull([[sx * W * 0.3, y0 + nose * 0.55, z0 + H * 0.72] for sx in (-1, 1)]
                       + [[sx * W * 0.42, y0 + nose * 0.95, z0 + H * 0.98] for sx in (-1, 1)]
                       + [[0, y0 + nose * 0.5, z0 + H * 0.7 + 0.004], [0, y0 + nose * 0.9, z0 + H + 0.006]]), "glass"))
    parts.append(_window_band(y0 + nose + 0.03, y0 + front_len - 0.02, W, z0 + H * 0.68, H * 0.2))
    gap = 0.015
    car1 = y0 + front_len + gap
    parts.append((rounded_box([W, 0.5 - car1, H], [0, (car1 + 0.5) / 2, z0 + H / 2], 0.015), "body"))
    parts.append(_window_band(car1 + 0.03, 0.47, W, z0 + H * 0.68, H * 0.2))
    parts.append((box([W * 0.9, gap + 0.02, H * 0.85], [0, car1 - gap / 2, z0 + H * 0.48]), "trim"))
    parts.append((box([W * 0.98, 1.0 - nose * 0.4, 0.03], [0, nose * 0.2, z0 + 0.01]), "trim"))  # skirts over the bogies
    if rng.random() < 0.6:  # a pantograph on the second car
        base = np.array([0.0, (car1 + 0.5) / 2, z0 + H])
        parts += [(m, "metal") for m in polyline([base, base + [0, -0.05, 0.05], base + [0, 0.0, 0.08]], 0.003)]
        parts.append((box([W * 0.6, 0.01, 0.006], base + [0, 0, 0.082]), "metal"))
    return parts


def tram(rng: np.random.Generator) -> list[Part]:
    """A low-floor tram: three short rounded sections with large windows, a pantograph on the roof."""
    W, H = rng.uniform(0.1, 0.12), rng.uniform(0.14, 0.17)
    z0 = 0.02
    gap = 0.012
    sec = (1.0 - 2 * gap) / 3
    parts: list[Part] = []
    for k in range(3):
        y = -0.5 + sec / 2 + k * (sec + gap)
        parts.append((rounded_box([W, sec, H], [0, y, z0 + H / 2], 0.02), "body"))
        parts.append((box([W * 1.02, sec * 0.8, H * 0.42], [0, y, z0 + H * 0.58]), "glass"))
        if k < 2:
            parts.append((box([W * 0.85, gap + 0.02, H * 0.9], [0, y + sec / 2 + gap / 2, z0 + H * 0.48]), "trim"))
    parts.append((hull([[sx * W * 0.42, -0.5 - 0.006, z0 + H * f] for sx in (-1, 1) for f in (0.35, 0.88)]
                       + [[sx * W * 0.42, -0.5 + 0.02, z0 + H * f] for sx in (-1, 1) for f in (0.35, 0.9)]), "glass"))
    base = np.array([0.0, -0.5 + sec / 2 + sec + gap, z0 + H])
    arm = rng.uniform(0.08, 0.11)
    parts.append((box([W * 0.5, 0.06, 0.015], base + [0, 0, 0.007]), "metal"))
    parts += [(m, "metal") for m in polyline([base + [0, 0.02, 0.01], base + [0, -arm * 0.6, arm * 0.55],
                                              base + [0, 0.0, arm]], 0.003)]
    parts.append((box([W * 0.7, 0.012, 0.006], base + [0, 0, arm + 0.003]), "metal"))
    parts.append((box([W * 1.01, 0.98, 0.015], [0, 0, z0 + 0.006]), "trim"))
    return parts


def steam_locomotive(rng: np.random.Generator) -> list[Part]:
    """A steam locomotive: a boiler with chimney and dome, a cab, big driving wheels, a cowcatcher, a tender."""
    L = 1.0
    W = rng.uniform(0.14, 0.17)
    R_b = rng.uniform(0.05, 0.06)
    drive_r = rng.uniform(0.06, 0.075)
    frame_z = drive_r * 1.1
    loco_len = rng.uniform(0.6, 0.66)
    y0, y1 = -L / 2, -L / 2 + loco_len
    boiler_z = frame_z + 0.02 + R_b
    parts: list[Part] = [(box([W * 0.8, loco_len, 0.03], [0, (y0 + y1) / 2, frame_z]), "trim")]
    parts.append((cylinder(R_b, loco_len * 0.7, [0, y0 + 0.04 + loco_len * 0.35, boiler_z], "y"), "body"))
    parts.append((cylinder(R_b * 1.08, 0.06, [0, y0 + 0.05, boiler_z], "y"), "trim"))  # the smokebox
    chim_h = rng.uniform(0.07, 0.1)
    parts.append((cylinder(R_b * 0.35, chim_h, [0, y0 + 0.07, boiler_z + R_b + chim_h / 2 - 0.01], "z"), "trim"))
    parts.append((ellipsoid([R_b * 0.45, R_b * 0.5, R_b * 0.5], [0, y0 + loco_len * 0.4, boiler_z + R_b * 0.9]), "metal"))
    cab_len, cab_h = rng.uniform(0.14, 0.18), rng.uniform(0.2, 0.24)
    cab_y = y1 - cab_len / 2
    parts.append((box([W, cab_len, cab_h], [0, cab_y, frame_z + cab_h / 2]), "body"))
    parts.append((box([W * 1.02, cab_len * 0.5, cab_h * 0.25], [0, cab_y, frame_z + cab_h * 0.72]), "glass"))
    parts.append((box([W * 1.1, cab_len * 1.2, 0.012], [0, cab_y, frame_z + cab_h]), "trim"))
    for k in range(3):  # driving wheels
        parts += _wheels([y0 + 0.2 + k * (2 * drive_r + 0.01)], W * 0.45, drive_r, 0.02)
    parts += _wheels([y0 + 0.07], W * 0.4, drive_r * 0.55, 0.02)
    for sx in (-1, 1):  # coupling rods
        parts.append((box([0.008, 4 * drive_r + 0.04, 0.012], [sx * W * 0.47, y0 + 0.2 + 2 * drive_r + 0.01, drive_r]),
                      "metal"))
        parts.append((cylinder(0.028, 0.07, [sx * W * 0.35, y0 + 0.09, frame_z - 0.01], "y"), "metal"))  # cylinders
    parts.append((hull([[sx * W * 0.45, y0 + 0.02, frame_z] for sx in (-1, 1)] + [[sx * W * 0.1, y0 - 0.05, 0.01]
                                                                                  for sx in (-1, 1)]
                       + [[sx * W * 0.45, y0 + 0.03, 0.01] for sx in (-1, 1)]), "metal"))  # the cowcatcher
    t0 = y1 + 0.02  # the tender
    tender_h = cab_h * rng.uniform(0.6, 0.75)
    parts.append((box([W * 0.95, L / 2 - t0, tender_h], [0, (t0 + L / 2) / 2, frame_z + tender_h / 2]), "body"))
    parts.append((box([W * 0.5, 0.05, 0.03], [0, y1 + 0.01, frame_z]), "trim"))
    parts += _wheels(np.linspace(t0 + 0.05, L / 2 - 0.05, 3), W * 0.45, drive_r * 0.6, 0.02)
    return parts
