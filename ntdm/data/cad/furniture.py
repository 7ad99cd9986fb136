"""Chair, dining table and sofa subtypes: designs that differ in structure (legs, a pedestal, a
star base, rockers, crossed frames, trestles, benches, arms, an L or a raised end), each with
random proportions.

Built standing on z = 0, the seat's front (or a table's long side) facing -y, about 1 across
before the catalogue normalises the longest extent to 1.
"""
from __future__ import annotations

import math

import numpy as np

from ntdm.data.cad.primitives import Part, arc, box, cylinder, hull, legs, polyline, revolve, rounded_box, segment


def _tubes(meshes, role: str) -> list[Part]:
    return [(m, role) for m in meshes]


# ---- Chairs ----

def dining_chair(rng: np.random.Generator) -> list[Part]:
    """Four legs, a square seat, a slab backrest, sometimes arms."""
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


def office_chair(rng: np.random.Generator) -> list[Part]:
    """A swivel chair: a five-star base on castors, a gas column, a padded seat and back, mostly armrests."""
    R = rng.uniform(0.28, 0.34)  # the star's radius
    seat_h = rng.uniform(0.45, 0.52)
    hub = np.array([0.0, 0.0, 0.09])
    parts: list[Part] = [(cylinder(0.05, 0.06, hub, "z"), "trim")]
    a0 = rng.uniform(0, 2 * math.pi / 5)
    for k in range(5):
        a = a0 + 2 * math.pi * k / 5
        tip = np.array([R * math.cos(a), R * math.sin(a), 0.065])
        parts.append((segment(hub, tip, 0.022), "trim"))
        parts.append((cylinder(0.028, 0.03, tip + [0, 0, -0.035], "x"), "trim"))  # castor
    parts.append((cylinder(0.025, seat_h - 0.12, [0, 0, (seat_h + 0.1) / 2], "z"), "metal"))
    S = rng.uniform(0.46, 0.52)
    parts.append((rounded_box([S, S * 0.95, 0.08], [0, 0, seat_h + 0.02], 0.03), "body"))
    back_h, recline = rng.uniform(0.45, 0.6), rng.uniform(0.04, 0.1)
    by = S * 0.45
    parts.append((box([0.05, 0.03, 0.2], [0, by + 0.02, seat_h + 0.08]), "metal"))  # the back's stem
    parts.append((hull([[sx * S * 0.44, by + dy, seat_h + 0.12] for sx in (-1, 1) for dy in (0, 0.05)]
                       + [[sx * S * 0.4, by + recline + dy, seat_h + 0.12 + back_h] for sx in (-1, 1) for dy in (0, 0.05)]),
                  "body"))
    if rng.random() < 0.75:
        for sx in (-1, 1):
            parts.append((box([0.03, 0.03, 0.2], [sx * S * 0.46, 0.02, seat_h + 0.1]), "trim"))
            parts.append((rounded_box([0.06, S * 0.5, 0.03], [sx * S * 0.46, 0.0, seat_h + 0.21], 0.012), "trim"))
    return parts


def bar_stool(rng: np.random.Generator) -> list[Part]:
    """A tall stool: a round seat on four splayed legs with a foot ring, a low curved backrest."""
    seat_h = rng.uniform(0.7, 0.8)
    R = rng.uniform(0.18, 0.22)
    foot = R * rng.uniform(1.0, 1.2)
    parts: list[Part] = [(cylinder(R, 0.05, [0, 0, seat_h], "z", sections=32), "body")]
    ring_z = seat_h * rng.uniform(0.3, 0.38)
    ring_r = (foot * (seat_h - ring_z) + R * 0.7 * ring_z) / seat_h
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        d = np.array([math.cos(a), math.sin(a), 0.0])
        parts.append((segment(d * foot, d * R * 0.7 + [0, 0, seat_h - 0.02], 0.016), "metal"))
    parts += _tubes(polyline(arc([0, 0, ring_z], ring_r, 0, 2 * math.pi, 13, plane="xy"), 0.01), "metal")
    back_h = rng.uniform(0.2, 0.28)
    top = arc([0, 0, seat_h + back_h], R * 0.95, math.pi * 0.15, math.pi * 0.85, 7, plane="xy")
    parts += _tubes(polyline(top, 0.018), "body")
    for p in (top[0], top[-1], top[3]):
        parts.append((segment([p[0] * 0.95, p[1] * 0.95, seat_h], p, 0.012), "metal"))
    return parts


def armchair(rng: np.random.Generator) -> list[Part]:
    """An upholstered armchair: a deep low seat cushion, thick arms and a high padded back."""
    W, D = rng.uniform(0.75, 0.9), rng.uniform(0.75, 0.85)
    base_h, seat_h = rng.uniform(0.08, 0.12), rng.uniform(0.38, 0.44)
    arm_w, arm_h = rng.uniform(0.12, 0.18), seat_h + rng.uniform(0.18, 0.24)
    back_h = rng.uniform(0.75, 0.9)
    parts: list[Part] = [(rounded_box([W, D, seat_h - 0.1 - base_h], [0, 0, (seat_h - 0.1 + base_h) / 2], 0.03), "body")]
    parts.append((rounded_box([W - 2 * arm_w, D * 0.8, 0.12], [0, -D * 0.08, seat_h - 0.05], 0.04), "trim"))
    for sx in (-1, 1):
        parts.append((rounded_box([arm_w, D, arm_h - base_h], [sx * (W - arm_w) / 2, 0, (arm_h + base_h) / 2], 0.05),
                      "body"))
    parts.append((rounded_box([W, 0.18, back_h - base_h], [0, D / 2 - 0.09, (back_h + base_h) / 2], 0.06), "body"))
    parts += legs(W / 2 - 0.05, D / 2 - 0.05, base_h + 0.01, 0.05, "metal", round_legs=True)
    return parts


def folding_chair(rng: np.random.Generator) -> list[Part]:
    """A folding chair: two crossed tube frames at the sides, a thin seat and a back panel between uprights."""
    S = rng.uniform(0.4, 0.46)
    seat_h = rng.uniform(0.42, 0.47)
    back_top = seat_h + rng.uniform(0.35, 0.42)
    splay = rng.uniform(0.22, 0.28)
    r = 0.012
    parts: list[Part] = []
    for sx in (-1, 1):
        x = sx * S / 2
        # the front leg runs up to the backrest's top, the rear leg crosses it to the seat's front
        parts.append((segment([x, -splay, 0.0], [x, S * 0.42, back_top], r), "metal"))
        parts.append((segment([x, splay, 0.0], [x, -S * 0.45, seat_h], r), "metal"))
        parts.append((segment([x, -S * 0.45, seat_h], [x, S * 0.3, seat_h], r), "metal"))
    parts.append((segment([-S / 2, -splay, 0.02], [S / 2, -splay, 0.02], r), "metal"))
    parts.append((segment([-S / 2, splay, 0.02], [S / 2, splay, 0.02], r), "metal"))
    parts.append((box([S, S * 0.78, 0.02], [0, -S * 0.08, seat_h + 0.015]), "body"))
    bz = back_top - 0.1
    by = S * 0.42 * (bz / back_top) - splay * (1 - bz / back_top)
    parts.append((box([S, 0.02, 0.14], [0, by, bz]), "body"))
    return parts


def rocking_chair(rng: np.random.Generator) -> list[Part]:
    """A rocking chair: curved rockers under the legs, a spindle back with a top rail, armrests."""
    S = rng.uniform(0.46, 0.54)
    seat_h = rng.uniform(0.4, 0.46)
    rocker_r = rng.uniform(0.9, 1.2)
    back_h = rng.uniform(0.5, 0.65)
    t = 0.03
    parts: list[Part] = []
    ang = math.asin(min(0.5 / rocker_r, 0.9))
    for sx in (-1, 1):
        x = sx * (S / 2 - t / 2)
        rocker = arc([x, 0.0, rocker_r + 0.018], rocker_r, -math.pi / 2 - ang, -math.pi / 2 + ang, 9)
        parts += _tubes(polyline(rocker, 0.018), "metal")
        for y in (-S * 0.4, S * 0.4):
            foot = rocker_r + 0.018 - math.sqrt(rocker_r ** 2 - y ** 2)
            parts.append((box([t, t, seat_h - foot], [x, y, foot + (seat_h - foot) / 2]), "metal"))
        top = np.array([x, S / 2 + 0.08, seat_h + back_h])
        parts.append((segment([x, S * 0.4, seat_h], top, 0.018), "metal"))  # back posts
        parts.append((box([0.05, S * 0.85, 0.03], [x, 0.0, seat_h + 0.22]), "metal"))  # armrests
        parts.append((box([0.025, 0.025, 0.22], [x, -S * 0.35, seat_h + 0.11]), "metal"))
    parts.append((box([S, S, 0.04], [0, 0, seat_h + 0.02]), "body"))
    parts.append((box([S, 0.04, 0.06], [0, S / 2 + 0.08, seat_h + back_h - 0.03]), "body"))  # the top rail
    for x in np.linspace(-S * 0.35, S * 0.35, int(rng.integers(4, 7))):  # spindles
        parts.append((segment([x, S * 0.42, seat_h + 0.03], [x, S / 2 + 0.08, seat_h + back_h - 0.05], 0.009), "body"))
    return parts


# ---- Dining tables ----

def rectangular_table(rng: np.random.Generator) -> list[Part]:
    """A rectangular top on four corner legs joined by an apron."""
    L = 1.0
    W = rng.uniform(0.5, 0.8)
    H = rng.uniform(0.55, 0.7)
    top_t = rng.uniform(0.03, 0.06)
    t = rng.uniform(0.04, 0.07)
    parts = [(box([L, W, top_t], [0, 0, H - top_t / 2]), "body")]
    parts += legs(L / 2 - t, W / 2 - t, H - top_t + 0.001, t, "metal", rng.random() < 0.4)
    parts.append((box([L - 2 * t, W - 2 * t, 0.06], [0, 0, H - top_t - 0.03]), "body"))
    return parts


def pedestal_table(rng: np.random.Generator) -> list[Part]:
    """A round top on a turned central column standing on three or four splayed feet."""
    R = rng.uniform(0.45, 0.55)
    H = rng.uniform(0.68, 0.76)
    top_t = rng.uniform(0.03, 0.05)
    c = rng.uniform(0.05, 0.07)
    parts: list[Part] = [(cylinder(R, top_t, [0, 0, H - top_t / 2], "z", sections=40), "body")]
    profile = [[0, 0.08], [c * 1.6, 0.08], [c * 1.2, 0.2], [c, 0.35], [c * 1.3, H * 0.6], [c, H - top_t - 0.05],
               [c * 1.8, H - top_t + 0.002], [0, H - top_t + 0.002]]
    parts.append((revolve(profile, sections=20), "metal"))
    n = 4 if rng.random() < 0.6 else 3
    foot = R * rng.uniform(0.55, 0.7)
    a0 = rng.uniform(0, math.pi / 2)
    for k in range(n):
        a = a0 + 2 * math.pi * k / n
        d, side = np.array([math.cos(a), math.sin(a), 0.0]), np.array([-math.sin(a), math.cos(a), 0.0])
        parts.append((hull([d * c * 0.5 + side * 0.03 * w + [0, 0, z] for w in (-1, 1) for z in (0.0, 0.14)]
                           + [d * foot + side * 0.025 * w + [0, 0, z] for w in (-1, 1) for z in (0.0, 0.03)]), "metal"))
    return parts


def trestle_table(rng: np.random.Generator) -> list[Part]:
    """A long plank top on two trestle ends (feet, a post, a cross-beam) joined by a stretcher."""
    L = 1.0
    W = rng.uniform(0.35, 0.5)
    H = rng.uniform(0.38, 0.45)
    top_t = rng.uniform(0.03, 0.05)
    parts: list[Part] = [(box([L, W, top_t], [0, 0, H - top_t / 2]), "body")]
    inset = rng.uniform(0.12, 0.2)
    post = rng.uniform(0.05, 0.08)
    for sx in (-1, 1):
        x = sx * (L / 2 - inset)
        parts.append((box([post * 1.2, W * 0.9, 0.05], [x, 0, 0.025]), "metal"))  # the foot
        parts.append((box([post, post * 1.5, H - top_t - 0.05], [x, 0, (H - top_t) / 2 + 0.01]), "metal"))
        parts.append((box([post * 1.2, W * 0.8, 0.04], [x, 0, H - top_t - 0.02]), "metal"))  # the cross-beam
    parts.append((box([L - 2 * inset, post * 0.8, 0.06], [0, 0, H * rng.uniform(0.3, 0.45)]), "metal"))
    return parts


def picnic_table(rng: np.random.Generator) -> list[Part]:
    """A picnic table: a slatted top and two benches carried by A-frame legs and cross-beams."""
    L = 1.0
    W = rng.uniform(0.32, 0.4)
    H = rng.uniform(0.36, 0.42)
    bench_h, bench_out = H * rng.uniform(0.55, 0.62), W / 2 + rng.uniform(0.14, 0.2)
    slats = int(rng.integers(3, 6))
    sw = W / slats
    parts: list[Part] = [(box([L, sw * 0.88, 0.025], [0, -W / 2 + sw * (k + 0.5), H - 0.0125]), "body")
                         for k in range(slats)]
    for sy in (-1, 1):  # benches
        parts.append((box([L * 0.96, 0.12, 0.025], [0, sy * bench_out, bench_h]), "body"))
    for sx in (-1, 1):
        x = sx * (L / 2 - 0.12)
        parts.append((box([0.05, W * 0.9, 0.04], [x, 0, H - 0.045]), "metal"))
        parts.append((box([0.05, 2 * bench_out + 0.12, 0.04], [x, 0, bench_h - 0.03]), "metal"))
        for sy in (-1, 1):  # the A-frame legs splay from under the top to the ground beyond the benches
            parts.append((segment([x, sy * W * 0.3, H - 0.05], [x, sy * (bench_out + 0.04), 0.02], 0.022), "metal"))
    return parts


def oval_table(rng: np.random.Generator) -> list[Part]:
    """An oval top over an oval apron on four round, tapered legs set in from the ends."""
    L = 1.0
    W = rng.uniform(0.55, 0.7)
    H = rng.uniform(0.58, 0.7)
    top_t = rng.uniform(0.03, 0.05)
    top = cylinder(0.5, top_t, [0, 0, 0], "z", sections=40)
    top.apply_scale([L, W, 1.0])
    top.apply_translation([0, 0, H - top_t / 2])
    apron = cylinder(0.5, 0.06, [0, 0, 0], "z", sections=40)
    apron.apply_scale([L * 0.8, W * 0.75, 1.0])
    apron.apply_translation([0, 0, H - top_t - 0.03])
    parts: list[Part] = [(top, "body"), (apron, "body")]
    t = rng.uniform(0.035, 0.05)
    lx, ly = L * rng.uniform(0.28, 0.33), W * 0.25
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append((revolve([[0, 0], [t * 0.35, 0], [t * 0.5, H * 0.5], [t * 0.5, H - top_t], [0, H - top_t]],
                                  center=[sx * lx, sy * ly, 0], sections=12), "metal"))
    return parts


# ---- Sofas ----

def classic_sofa(rng: np.random.Generator) -> list[Part]:
    """A box sofa: a seat base, a back, two box arms, two or three seat cushions, short feet."""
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


def _block(xa: float, xb: float, ya: float, yb: float, z0: float, h: float, role: str = "body",
           rounding: float = 0.02) -> Part:
    """An upholstered block over x in [xa, xb] (either order), y in [ya, yb], from z0 up by h."""
    x0, x1 = sorted((xa, xb))
    return rounded_box([x1 - x0, yb - ya, h], [(x0 + x1) / 2, (ya + yb) / 2, z0 + h / 2], rounding), role


def _feet(xs, ys, h: float, r: float = 0.02) -> list[Part]:
    return [(cylinder(r, h, [x, y, h / 2], "z", sections=12), "metal") for x in xs for y in ys]


def corner_sofa(rng: np.random.Generator) -> list[Part]:
    """An L-shaped corner sofa: a long seat with a back, a wing coming forward at one end, one arm."""
    L, D = 1.0, rng.uniform(0.3, 0.36)
    wing = rng.uniform(0.55, 0.7)  # how far the wing reaches forward from the back
    seat_h, back_h, z0 = rng.uniform(0.16, 0.2), rng.uniform(0.2, 0.26), 0.03
    s = 1  # the wing's end, x = s * L / 2: one handedness, so that instances differ in proportion only
    end, back_t, rear = s * L / 2, 0.09, D / 2
    front = rear - wing
    parts: list[Part] = [_block(-L / 2, L / 2, -D / 2, rear, z0, seat_h),
                         _block(end, end - s * D, front, rear, z0, seat_h),
                         _block(-L / 2, L / 2, rear - back_t, rear, z0, seat_h + back_h),  # the back along the rear
                         _block(end, end - s * back_t, front, rear, z0, seat_h + back_h),  # and along the wing
                         _block(-end, -end + s * 0.1, -D / 2, rear, z0, seat_h + back_h * 0.5)]  # the open end's arm
    n = int(rng.integers(2, 4))
    x0, x1 = -end + s * 0.1, end - s * D
    for i in range(n):
        xa, xb = x0 + (x1 - x0) * i / n, x0 + (x1 - x0) * (i + 1) / n
        parts.append(_block(xa + s * 0.005, xb - s * 0.005, -D / 2 + 0.01, rear - back_t, z0 + seat_h - 0.01, 0.06,
                            "trim"))
    parts.append(_block(end - s * back_t, end - s * D, front + 0.01, rear - back_t, z0 + seat_h - 0.01, 0.06, "trim"))
    parts += _feet((-L / 2 + 0.04, L / 2 - 0.04), (-D / 2 + 0.04, rear - 0.04), z0 + 0.005)
    parts += _feet((end - s * 0.04, end - s * (D - 0.04)), (front + 0.04,), z0 + 0.005)
    return parts


def chaise_longue(rng: np.random.Generator) -> list[Part]:
    """A chaise longue: a long narrow seat with one raised, scrolled end and a half-length back."""
    L, D = 1.0, rng.uniform(0.32, 0.4)
    seat_h, z0 = rng.uniform(0.18, 0.24), rng.uniform(0.06, 0.1)
    head_h = seat_h + rng.uniform(0.22, 0.3)
    s = -1  # the raised end, x = s * L / 2: one handedness, so that instances differ in proportion only
    end, slope = s * L / 2, rng.uniform(0.12, 0.2)
    parts: list[Part] = [_block(-L / 2, L / 2, -D / 2, D / 2, z0, seat_h)]
    parts.append((hull([[end - s * dx, y, z0] for dx in (0.0, slope + 0.08) for y in (-D / 2, D / 2)]
                       + [[end - s * dx, y, z0 + h] for dx, h in ((0.0, head_h - 0.04), (0.05, head_h),
                                                                  (slope + 0.08, seat_h)) for y in (-D / 2, D / 2)]),
                  "body"))
    parts.append((cylinder(0.05, D, [end + s * 0.01, 0, z0 + head_h - 0.03], "y"), "body"))  # the scroll
    parts.append(_block(end, end - s * L * rng.uniform(0.45, 0.6), D / 2 - 0.07, D / 2, z0,
                        seat_h + rng.uniform(0.16, 0.22)))
    parts.append(_block(end - s * (slope + 0.06), -end + s * 0.03, -D / 2 + 0.02, D / 2 - 0.07, z0 + seat_h - 0.01, 0.05,
                        "trim"))
    for x in (-L / 2 + 0.06, L / 2 - 0.06):
        for y in (-D / 2 + 0.05, D / 2 - 0.05):
            parts.append((revolve([[0, 0], [0.02, 0], [0.03, z0 * 0.6], [0.025, z0 + 0.01], [0, z0 + 0.01]],
                                  center=[x, y, 0], sections=12), "metal"))
    return parts


def armless_sofa(rng: np.random.Generator) -> list[Part]:
    """An armless bench sofa: a slim seat on tall thin legs, a row of back cushions, no arms."""
    L, D = 1.0, rng.uniform(0.36, 0.44)
    leg_h = rng.uniform(0.12, 0.18)
    seat_t = rng.uniform(0.1, 0.14)
    parts: list[Part] = [(rounded_box([L, D, seat_t], [0, 0, leg_h + seat_t / 2], 0.025), "body")]
    n = int(rng.integers(2, 5))
    cw = L / n
    back_h = rng.uniform(0.2, 0.28)
    for i in range(n):
        x = -L / 2 + cw * (i + 0.5)
        parts.append((rounded_box([cw * 0.95, 0.1, back_h], [x, D / 2 - 0.06, leg_h + seat_t + back_h / 2 - 0.01], 0.04),
                      "trim"))
    parts.append((box([L * 0.98, 0.03, back_h * 0.7], [0, D / 2 - 0.01, leg_h + seat_t + back_h * 0.3]), "body"))
    splay = rng.uniform(0.0, 0.04)
    for sx in (-1, 1):
        for sy in (-1, 1):
            top = np.array([sx * (L / 2 - 0.08), sy * (D / 2 - 0.06), leg_h + 0.01])
            parts.append((segment(top + [sx * splay, sy * splay, -leg_h - 0.01], top, 0.014), "metal"))
    return parts


def chesterfield(rng: np.random.Generator) -> list[Part]:
    """A Chesterfield: rolled arms as high as the curved back, deep seat cushions, bun feet."""
    L, D = 1.0, rng.uniform(0.42, 0.5)
    z0, seat_h = rng.uniform(0.04, 0.06), rng.uniform(0.2, 0.24)
    top = seat_h + rng.uniform(0.2, 0.26)  # arms and back share this height
    arm_w = rng.uniform(0.12, 0.16)
    parts: list[Part] = [_block(-L / 2, L / 2, -D / 2, D / 2, z0, seat_h)]
    parts.append(_block(-L / 2, L / 2, D / 2 - 0.12, D / 2, z0, top))
    parts.append((cylinder(0.065, L, [0, D / 2 - 0.06, z0 + top], "x"), "body"))
    for sx in (-1, 1):
        x = sx * (L / 2 - arm_w / 2)
        parts.append(_block(x - arm_w / 2, x + arm_w / 2, -D / 2, D / 2, z0, top - 0.02))
        parts.append((cylinder(arm_w * 0.62, D, [sx * (L / 2 - arm_w * 0.55), 0, z0 + top - 0.02], "y"), "body"))
    n = int(rng.integers(2, 4))
    cw = (L - 2 * arm_w) / n
    for i in range(n):
        x = -L / 2 + arm_w + cw * (i + 0.5)
        parts.append((rounded_box([cw * 0.96, D * 0.7, 0.07], [x, -D * 0.1, z0 + seat_h + 0.02], 0.03), "trim"))
    return parts + _feet((-L / 2 + 0.06, L / 2 - 0.06), (-D / 2 + 0.06, D / 2 - 0.06), z0 + 0.01, 0.035)
