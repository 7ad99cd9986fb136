"""Boat subtypes: designs that differ in structure (open or decked, a cabin, masts and sails,
stacked decks and funnels, a wheelhouse with fishing gear), each with random proportions.

Built along y with the bow at -y, the keel on z = 0, about 1 long before the catalogue normalises
the longest extent (for a sailboat that may be the mast) to 1.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box, cylinder, hull, polyline, rounded_box, segment


def hull_shape(length: float, beam: float, depth: float, bow: float, keel: float = 0.25,
               sheer: float = 0.15, stern: float = 1.0, bow_rake: float = 0.0) -> list[list[float]]:
    """Points of a decked hull whose convex hull is the boat: the deck outline at ``depth``
    (widest ``beam`` from the stern to ``bow`` from the bow tip, ``stern`` x the beam at the
    transom, the tip raised by ``sheer`` x depth) and a keel ``keel`` x beam wide on z = 0 that
    starts ``bow_rake`` behind the tip."""
    L, W, D = length, beam, depth
    deck = [[sx * W / 2 * stern, L / 2, D] for sx in (-1, 1)] + [[sx * W / 2, -L / 2 + bow, D] for sx in (-1, 1)]
    deck += [[0, -L / 2, D * (1 + sheer)]]
    keel_pts = [[sx * W * keel / 2, y, 0.0] for sx in (-1, 1) for y in (L / 2 * 0.92, -L / 2 + bow * 1.2 + bow_rake)]
    transom = [[sx * W / 2 * stern * 0.9, L / 2, D * 0.35] for sx in (-1, 1)]
    return deck + keel_pts + transom


def cabin_cruiser(rng: np.random.Generator) -> list[Part]:
    """A motor boat: a pointed decked hull with a cabin amidships, sometimes a short mast."""
    L, W = 1.0, rng.uniform(0.25, 0.38)
    D = rng.uniform(0.1, 0.16)
    bow = rng.uniform(0.15, 0.3)
    deck = [[sx * W / 2, y, D] for sx in (-1, 1) for y in (L / 2, -L / 2 + bow)] + [[0, -L / 2, D * 1.15]]
    keel = [[sx * W * 0.25, y, 0.0] for sx in (-1, 1) for y in (L / 2 * 0.95, -L / 2 + bow * 1.3)]
    parts = [(hull(deck + keel), "body")]
    cab_l = rng.uniform(0.2, 0.35)
    cab_h = rng.uniform(0.08, 0.15)
    cy = rng.uniform(0.0, 0.2)
    parts.append((box([W * 0.6, cab_l, cab_h], [0, cy, D + cab_h / 2 - 0.005]), "glass"))
    if rng.random() < 0.5:
        parts.append((cylinder(0.012, rng.uniform(0.25, 0.4), [0, cy - 0.05, D + 0.15], "z"), "metal"))
    return parts


def sailboat(rng: np.random.Generator) -> list[Part]:
    """A sloop: a slender hull on a fin keel, a tall mast with a boom, a mainsail and a jib."""
    W, D = rng.uniform(0.24, 0.3), rng.uniform(0.08, 0.1)
    fin_d = rng.uniform(0.12, 0.18)  # the fin keel hangs below the hull; the boat stands on its tip
    parts: list[Part] = [(hull([[p[0], p[1], p[2] + fin_d] for p in hull_shape(1.0, W, D, 0.35, keel=0.2, stern=0.7)]),
                          "body")]
    parts.append((hull([[sx * 0.012, y, z] for sx in (-1, 1) for y, z in
                        ((-0.05, fin_d + 0.01), (0.12, fin_d + 0.01), (0.0, 0.0), (0.08, 0.0))]), "trim"))
    parts.append((hull([[sx * 0.008, y, z] for sx in (-1, 1) for y, z in
                        ((0.42, fin_d + 0.01), (0.49, fin_d + 0.01), (0.44, fin_d * 0.35), (0.47, fin_d * 0.35))]),
                  "trim"))  # the rudder
    deck = fin_d + D
    mast_y, mast_h = rng.uniform(-0.12, -0.04), rng.uniform(0.9, 1.2)
    parts.append((cylinder(0.01, mast_h, [0, mast_y, deck + mast_h / 2], "z"), "metal"))
    boom_z, boom_end = deck + rng.uniform(0.08, 0.12), rng.uniform(0.3, 0.4)
    parts.append((segment([0, mast_y, boom_z], [0, boom_end, boom_z], 0.008), "metal"))
    t = 0.004  # sails are thin plates
    parts.append((hull([[sx * t, y, z] for sx in (-1, 1) for y, z in
                        ((mast_y + 0.012, boom_z + 0.01), (boom_end, boom_z + 0.01), (mast_y + 0.012, deck + mast_h * 0.97),
                         (mast_y + 0.03, deck + mast_h * 0.9))]), "body"))
    jib_top = deck + mast_h * rng.uniform(0.7, 0.85)
    parts.append((hull([[sx * t, y, z] for sx in (-1, 1) for y, z in
                        ((mast_y - 0.012, jib_top), (-0.46, deck + 0.03), (mast_y - 0.03, deck + 0.04),
                         (mast_y - 0.02, jib_top - 0.05))]), "body"))
    parts.append((box([W * 0.45, 0.16, 0.05], [0, mast_y + 0.14, deck + 0.02]), "glass"))  # the coach roof
    return parts


def rowboat(rng: np.random.Generator) -> list[Part]:
    """An open rowing boat: plank sides round an open hull, thwarts across it, two oars."""
    L, W, D = 1.0, rng.uniform(0.34, 0.42), rng.uniform(0.12, 0.16)
    t = 0.014  # plank thickness
    ys = np.linspace(-L / 2, L / 2, 9)
    u = (ys + L / 2) / L
    half = W / 2 * np.clip(np.sqrt(np.clip(u / 0.45, 0, 1)), 0.05, 1) * (1 - 0.25 * np.clip((u - 0.7) / 0.3, 0, 1))
    keel_half = half * 0.4
    sheer = D * (1 + 0.3 * np.clip((0.3 - u) / 0.3, 0, 1))
    parts: list[Part] = []
    for k in range(len(ys) - 1):
        for sx in (-1, 1):  # one side plank per station: outer and inner faces
            pts = []
            for j in (k, k + 1):
                pts += [[sx * half[j], ys[j], sheer[j]], [sx * keel_half[j], ys[j], 0.0],
                        [sx * (half[j] - t), ys[j], sheer[j]], [sx * max(keel_half[j] - t, 0.0), ys[j], t]]
            parts.append((hull(pts), "body"))
        parts.append((hull([[sx * keel_half[j], ys[j], z] for sx in (-1, 1) for j in (k, k + 1) for z in (0.0, t)]),
                      "body"))
    parts.append((box([2 * half[-1], t * 1.5, sheer[-1] * 0.85], [0, L / 2 - t, sheer[-1] * 0.5]), "body"))  # transom
    for y in np.linspace(-0.15, 0.3, int(rng.integers(2, 4))) + rng.uniform(-0.03, 0.03):
        k = int(np.clip(np.searchsorted(ys, y), 1, len(ys) - 1))
        parts.append((box([2 * half[k] - t, 0.06, 0.015], [0, y, sheer[k] * 0.7]), "trim"))
    oar_len = rng.uniform(0.55, 0.7)
    for sx in (-1, 1):  # shipped oars lying on the thwarts, blades towards the stern
        x, z = sx * half[4] * 0.55, sheer[4] * 0.7 + 0.02
        parts.append((segment([x, 0.3 - oar_len, z], [x, 0.3, z], 0.008), "metal"))
        parts.append((box([0.04, 0.12, 0.008], [x, 0.3 + 0.04, z]), "metal"))
    return parts


def ferry(rng: np.random.Generator) -> list[Part]:
    """A passenger ship: a long blunt hull, stacked decks with window bands, a bridge and a funnel."""
    L, W, D = 1.0, rng.uniform(0.16, 0.2), rng.uniform(0.08, 0.1)
    parts: list[Part] = [(hull(hull_shape(L, W, D, rng.uniform(0.15, 0.22), keel=0.6, sheer=0.2, stern=0.95)), "body")]
    decks = int(rng.integers(2, 4))
    z, length, y0 = D, rng.uniform(0.6, 0.7), rng.uniform(-0.05, 0.05)
    for k in range(decks):
        h = rng.uniform(0.045, 0.06)
        parts.append((box([W * (0.92 - 0.06 * k), length, h], [0, y0 + 0.02 * k, z + h / 2]), "body"))
        parts.append((box([W * (0.92 - 0.06 * k) + 0.006, length * 0.94, h * 0.4], [0, y0 + 0.02 * k, z + h * 0.55]),
                      "glass"))
        z += h
        length *= rng.uniform(0.7, 0.85)
    bridge_y = y0 - 0.2
    parts.append((box([W * 0.8, 0.06, 0.04], [0, bridge_y, z + 0.02]), "glass"))
    fr, fh = rng.uniform(0.022, 0.03), rng.uniform(0.08, 0.12)
    fy = y0 + rng.uniform(0.05, 0.15)
    parts.append((rounded_box([fr * 2, fr * 3.2, fh], [0, fy, z + fh / 2 - 0.005], fr * 0.8), "trim"))
    parts.append((cylinder(0.004, 0.08, [0, bridge_y + 0.03, z + 0.08], "z"), "metal"))
    for sx in (-1, 1):  # lifeboats at the top deck's sides
        parts.append((rounded_box([0.025, 0.07, 0.025], [sx * W * 0.42, y0 + 0.1, D + 0.07], 0.01), "trim"))
    return parts


def speedboat(rng: np.random.Generator) -> list[Part]:
    """An open runabout: a low V hull, a raked windscreen before an open cockpit, an outboard motor."""
    L, W, D = 1.0, rng.uniform(0.3, 0.36), rng.uniform(0.1, 0.13)
    parts: list[Part] = [(hull(hull_shape(L, W, D, rng.uniform(0.3, 0.4), keel=0.08, sheer=0.2, stern=0.85,
                                          bow_rake=0.1)), "body")]
    ws_y = rng.uniform(-0.12, -0.04)
    ws_h = rng.uniform(0.08, 0.11)
    for sx in (-1, 1):  # a windscreen in two raked panes meeting at the centre line
        parts.append((hull([[sx * x, y, z] for x, y, z in
                            ((0.0, ws_y - 0.04, D), (0.0, ws_y - 0.035, D), (W * 0.42, ws_y + 0.03, D),
                             (W * 0.42, ws_y + 0.035, D), (0.0, ws_y + 0.02, D + ws_h), (0.0, ws_y + 0.025, D + ws_h),
                             (W * 0.38, ws_y + 0.08, D + ws_h * 0.8), (W * 0.38, ws_y + 0.085, D + ws_h * 0.8))]),
                      "glass"))
    for y in (ws_y + 0.15, ws_y + 0.32):  # seat backs
        parts.append((box([W * 0.6, 0.04, rng.uniform(0.05, 0.07)], [0, y, D + 0.02]), "trim"))
    parts.append((rounded_box([0.07, 0.09, 0.09], [0, L / 2 + 0.03, D + 0.03], 0.02), "trim"))
    parts.append((box([0.025, 0.04, D], [0, L / 2 + 0.05, D / 2]), "metal"))  # the outboard's leg, to the keel
    parts.append((box([0.03, 0.07, 0.025], [0, L / 2 + 0.04, 0.0125]), "metal"))
    return parts


def fishing_boat(rng: np.random.Generator) -> list[Part]:
    """A trawler: a high-bowed decked hull, a wheelhouse forward, a mast, a gantry and a net drum aft."""
    L, W, D = 1.0, rng.uniform(0.3, 0.36), rng.uniform(0.13, 0.17)
    parts: list[Part] = [(hull(hull_shape(L, W, D, rng.uniform(0.2, 0.28), keel=0.35, sheer=0.45, stern=0.85)), "body")]
    wh_y, wh_l, wh_h = rng.uniform(-0.2, -0.1), rng.uniform(0.16, 0.22), rng.uniform(0.12, 0.16)
    parts.append((box([W * 0.62, wh_l, wh_h], [0, wh_y, D + wh_h / 2 - 0.005]), "body"))
    parts.append((box([W * 0.64, wh_l * 0.8, wh_h * 0.3], [0, wh_y, D + wh_h * 0.7]), "glass"))
    parts.append((box([W * 0.66, wh_l * 1.1, 0.015], [0, wh_y, D + wh_h]), "trim"))
    mast_h = rng.uniform(0.3, 0.4)
    parts.append((cylinder(0.01, mast_h, [0, wh_y + wh_l / 2 + 0.03, D + mast_h / 2], "z"), "metal"))
    parts.append((segment([0, wh_y + wh_l / 2 + 0.03, D + mast_h * 0.8], [0, 0.3, D + 0.05], 0.006), "metal"))
    gy, gh = L / 2 - 0.04, rng.uniform(0.18, 0.24)
    parts += [(m, "metal") for m in polyline([[-W * 0.38, gy, D], [-W * 0.3, gy + 0.02, D + gh],
                                              [W * 0.3, gy + 0.02, D + gh], [W * 0.38, gy, D]], 0.01)]
    parts.append((cylinder(0.05, W * 0.5, [0, gy - 0.12, D + 0.05], "x"), "trim"))  # the net drum
    parts.append((box([W * 0.8, 0.05, 0.05], [0, gy - 0.12, D + 0.015]), "metal"))
    return parts
