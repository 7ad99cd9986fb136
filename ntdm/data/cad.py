"""Procedural CAD models per PASCAL3D+ category, and the ``CAD/{category}/NN.off`` files.

Every model is built from trimesh primitives (or, for the bicycle's instance 1, assembled from
the real bicycle that pybullet ships) with random proportions per instance, fused into
one watertight solid (manifold3d boolean union), and put in the PASCAL3D+ object frame
(ntdm.camera): z up, the front facing -y (azimuth 0 looks at the front), centred on its
bounding box and scaled so that its longest extent is 1. The parts are kept beside the fused
solid with a material role ("body", "trim", "glass", "metal") so that the image synthesis can
give wheels, windows and screens their own materials; the silhouette of the parts equals that of
the fused solid, which is what the ``.off`` file stores.

``load_cad_models(root)`` reads ``root/CAD/{category}/NN.off`` (real PASCAL3D+ or generated) with
the one mesh reader, ``ntdm.io.load_mesh``.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from ntdm.io import load_mesh, save_mesh

ROLES = ("body", "trim", "glass", "metal")


@dataclass
class CadModel:
    """One CAD instance: the fused watertight ``mesh`` and its ``parts`` [(mesh, role)]."""

    category: str
    cad_index: int  # 1-based, as PASCAL3D+
    mesh: trimesh.Trimesh
    parts: list[tuple[trimesh.Trimesh, str]]


# ---- Primitives (all in object units, z up) ----

def _box(size, center) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=size)
    m.apply_translation(center)
    return m


def _cylinder(radius, length, center, axis="z", sections=24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    m.apply_translation(center)
    return m


def _segment(p0, p1, radius, sections=12) -> trimesh.Trimesh:
    """A cylinder (tube) from point p0 to p1."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], float), sections=sections)


def _ellipsoid(radii, center, subdivisions=3) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    m.apply_scale(radii)
    m.apply_translation(center)
    return m


def _hull(points) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, float))


def _wheel_torus(radius, tube, center) -> trimesh.Trimesh:
    """A tyre: torus in the y-z plane (axle along x)."""
    m = trimesh.creation.torus(major_radius=radius, minor_radius=tube, major_sections=32, minor_sections=10)
    m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    m.apply_translation(center)
    return m


# ---- Category builders: rng -> [(part, role)], front towards -y, z up ----

def _car(rng: np.random.Generator):
    # Front (-y) and rear are told apart as on a real car: the cabin sits behind the middle, the
    # hood slopes down to a lower nose than the boot, and the nose carries a dark grille between
    # two metal headlights. (A box body with a centred cabin and one material looks the same from
    # the front and the back, which makes half of all poses ambiguous by 180 degrees.)
    L, W = 1.0, rng.uniform(0.38, 0.46)
    h = rng.uniform(0.13, 0.18)
    r = rng.uniform(0.07, 0.09)
    z0 = r * rng.uniform(0.6, 0.9)
    cab_len = rng.uniform(0.4, 0.55)
    cab_h = rng.uniform(0.11, 0.17)
    cab_y = rng.uniform(0.06, 0.14)
    nose_drop = h * rng.uniform(0.3, 0.45)  # the nose is this much lower than the boot
    top = z0 + h
    body = _hull([[sx * W / 2, y, z] for sx in (-1, 1)
                  for y, z in ((-L / 2, z0), (L / 2, z0), (L / 2, top), (-0.1, top), (-L / 2, top - nose_drop))])
    parts = [(body, "body")]
    cab = _hull([[sx * W * 0.46, cab_y + sy * cab_len / 2 * (0.7 if zz else 1.0), top + zz * cab_h]
                 for sx in (-1, 1) for sy in (-1, 1) for zz in (0, 1)])
    parts.append((cab, "glass"))
    face_h = h - nose_drop
    for sx in (-1, 1):  # headlights, just proud of the nose
        parts.append((_box([W * 0.2, 0.02, face_h * 0.35], [sx * W * 0.32, -L / 2, z0 + face_h * 0.68]), "metal"))
    parts.append((_box([W * 0.34, 0.02, face_h * 0.45], [0, -L / 2, z0 + face_h * 0.45]), "trim"))
    for sy in (-1, 1):
        for sx in (-1, 1):
            parts.append((_cylinder(r, 0.06, [sx * (W / 2 - 0.02), sy * L * 0.31, r], "x"), "trim"))
    return parts


def _bus(rng):
    L, W = 1.0, rng.uniform(0.22, 0.28)
    H = rng.uniform(0.26, 0.36)
    r = rng.uniform(0.045, 0.06)
    z0 = r * 0.8
    parts = [(_box([W, L, H], [0, 0, z0 + H / 2]), "body")]
    band_h = H * rng.uniform(0.3, 0.4)
    parts.append((_box([W * 1.03, L * 0.96, band_h], [0, 0.01, z0 + H * 0.62]), "glass"))
    parts.append((_box([W * 0.9, 0.01, H * 0.35], [0, -L / 2 - 0.003, z0 + H * 0.65]), "glass"))
    axles = [-0.32, 0.3] if rng.random() < 0.6 else [-0.32, 0.22, 0.36]
    for y in axles:
        for sx in (-1, 1):
            parts.append((_cylinder(r, 0.04, [sx * (W / 2 - 0.01), y * L, r], "x"), "trim"))
    return parts


def _train(rng):
    n = int(rng.integers(1, 4))
    W = rng.uniform(0.16, 0.22)
    H = rng.uniform(0.2, 0.28)
    gap = 0.02
    car_len = (1.0 - gap * (n - 1)) / n
    parts = []
    for i in range(n):
        y = -0.5 + car_len / 2 + i * (car_len + gap)
        parts.append((_box([W, car_len, H], [0, y, 0.06 + H / 2]), "body"))
        parts.append((_box([W * 1.02, car_len * 0.85, H * 0.25], [0, y, 0.06 + H * 0.7]), "glass"))
        for dy in (-0.3, 0.3):
            parts.append((_box([W * 0.9, car_len * 0.2, 0.07], [0, y + dy * car_len, 0.035]), "trim"))
        if i < n - 1:
            parts.append((_box([W * 0.4, gap * 1.5, H * 0.5], [0, y + car_len / 2 + gap / 2, 0.06 + H * 0.4]), "trim"))
    nose = _hull([[sx * W / 2, -0.5 - 0.001, 0.06 + z] for sx in (-1, 1) for z in (0, H * 0.6)]
                 + [[sx * W / 2, -0.5 + 0.08, 0.06 + H] for sx in (-1, 1)])
    parts.append((nose, "glass"))
    return parts


def _aeroplane(rng):
    L = 1.0
    R = rng.uniform(0.045, 0.07)
    span = rng.uniform(0.75, 1.0)
    chord = rng.uniform(0.12, 0.2)
    wing_y = rng.uniform(-0.08, 0.05)
    sweep = rng.uniform(0.0, 0.12)
    z = R + 0.05
    parts = [(_ellipsoid([R, L / 2, R * 1.05], [0, 0, z]), "body")]
    wing = _hull([[0, wing_y - chord / 2, z], [0, wing_y + chord / 2, z],
                  [span / 2, wing_y + sweep, z + 0.02], [span / 2, wing_y + sweep + chord * 0.4, z + 0.02],
                  [-span / 2, wing_y + sweep, z + 0.02], [-span / 2, wing_y + sweep + chord * 0.4, z + 0.02],
                  [0, wing_y, z + 0.012], [0, wing_y, z - 0.012]])
    parts.append((wing, "body"))
    fin_h = rng.uniform(0.12, 0.2)
    parts.append((_hull([[0, L * 0.36, z], [0, L * 0.49, z], [0, L * 0.48, z + fin_h], [0, L * 0.44, z + fin_h],
                         [0.008, L * 0.42, z], [-0.008, L * 0.42, z]]), "body"))
    tail = span * rng.uniform(0.25, 0.4)
    parts.append((_hull([[sx * tail / 2, L * 0.45, z + 0.01] for sx in (-1, 1)]
                        + [[0, L * 0.38, z + 0.01], [0, L * 0.49, z + 0.01], [0, L * 0.43, z + 0.02], [0, L * 0.43, z]]), "body"))
    if rng.random() < 0.7:
        for sx in (-1, 1):
            parts.append((_cylinder(R * 0.45, 0.12, [sx * span * 0.22, wing_y - 0.04, z - 0.035], "y"), "metal"))
    parts.append((_ellipsoid([R * 0.7, 0.06, R * 0.4], [0, -L / 2 + 0.09, z + R * 0.6]), "glass"))
    return parts


def _boat(rng):
    L, W = 1.0, rng.uniform(0.25, 0.38)
    D = rng.uniform(0.1, 0.16)
    bow = rng.uniform(0.15, 0.3)
    deck = [[sx * W / 2, y, D] for sx in (-1, 1) for y in (L / 2, -L / 2 + bow)] + [[0, -L / 2, D * 1.15]]
    keel = [[sx * W * 0.25, y, 0.0] for sx in (-1, 1) for y in (L / 2 * 0.95, -L / 2 + bow * 1.3)]
    parts = [(_hull(deck + keel), "body")]
    cab_l = rng.uniform(0.2, 0.35)
    cab_h = rng.uniform(0.08, 0.15)
    cy = rng.uniform(0.0, 0.2)
    parts.append((_box([W * 0.6, cab_l, cab_h], [0, cy, D + cab_h / 2 - 0.005]), "glass"))
    if rng.random() < 0.5:
        parts.append((_cylinder(0.012, rng.uniform(0.25, 0.4), [0, cy - 0.05, D + 0.15], "z"), "metal"))
    return parts


def _bottle(rng):
    R = rng.uniform(0.13, 0.22)
    body_h = rng.uniform(0.45, 0.65)
    neck_r = R * rng.uniform(0.25, 0.4)
    shoulder = rng.uniform(0.1, 0.2)
    top = 1.0
    profile = [[0, 0], [R * 0.95, 0], [R, 0.02], [R, body_h], [neck_r, body_h + shoulder],
               [neck_r, top - 0.06], [neck_r * 1.15, top - 0.06], [neck_r * 1.15, top], [0, top]]
    body = trimesh.creation.revolve(np.array(profile), sections=32)
    cap = _cylinder(neck_r * 1.2, 0.07, [0, 0, top - 0.03], "z", sections=24)
    label = _cylinder(R * 1.01, body_h * 0.4, [0, 0, body_h * 0.5], "z", sections=32)
    return [(body, "glass"), (cap, "trim"), (label, "body")]


def _legs(rng, sx, sy, h, t, role="metal", round_legs=False):
    parts = []
    for x in (-sx, sx):
        for y in (-sy, sy):
            if round_legs:
                parts.append((_cylinder(t / 2, h, [x, y, h / 2], "z", sections=12), role))
            else:
                parts.append((_box([t, t, h], [x, y, h / 2]), role))
    return parts


def _chair(rng):
    S = rng.uniform(0.4, 0.5)  # seat width and depth
    seat_h = rng.uniform(0.4, 0.5)
    t = rng.uniform(0.03, 0.05)
    back_h = rng.uniform(0.4, 0.55)
    parts = _legs(rng, S / 2 - t, S / 2 - t, seat_h, t, "metal", rng.random() < 0.5)
    parts.append((_box([S, S, 0.05], [0, 0, seat_h + 0.025]), "body"))
    tilt = rng.uniform(0.0, 0.08)
    back = _hull([[sx * S / 2, S / 2 - 0.04 + dy, seat_h + 0.04] for sx in (-1, 1) for dy in (0, 0.04)]
                 + [[sx * S / 2 * 0.95, S / 2 - 0.04 + tilt + dy, seat_h + back_h] for sx in (-1, 1) for dy in (0, 0.04)])
    parts.append((back, "body"))
    if rng.random() < 0.4:
        for sx in (-1, 1):
            parts.append((_box([0.04, S * 0.8, 0.04], [sx * S / 2, 0, seat_h + 0.22]), "metal"))
            parts.append((_box([0.03, 0.03, 0.2], [sx * S / 2, -S * 0.35, seat_h + 0.11]), "metal"))
    return parts


def _diningtable(rng):
    L = 1.0
    W = rng.uniform(0.5, 0.8)
    H = rng.uniform(0.55, 0.7)
    top_t = rng.uniform(0.03, 0.06)
    parts = [(_box([W, L, top_t], [0, 0, H - top_t / 2]), "body")]
    if rng.random() < 0.75:
        t = rng.uniform(0.04, 0.07)
        parts += _legs(rng, W / 2 - t, L / 2 - t, H - top_t + 0.001, t, "metal", rng.random() < 0.4)
        parts.append((_box([W - 2 * t, L - 2 * t, 0.06], [0, 0, H - top_t - 0.03]), "body"))
    else:
        parts.append((_cylinder(0.05, H, [0, 0, H / 2], "z"), "metal"))
        parts.append((_box([W * 0.6, L * 0.6, 0.04], [0, 0, 0.02]), "metal"))
    return parts


def _sofa(rng):
    L = 1.0  # along x: sofas are wide; the front faces -y
    D = rng.uniform(0.4, 0.55)
    seat_h = rng.uniform(0.2, 0.28)
    back_h = rng.uniform(0.25, 0.4)
    arm_w = rng.uniform(0.06, 0.12)
    arm_h = rng.uniform(0.12, 0.22)
    parts = [(_box([L, D, seat_h], [0, 0, 0.04 + seat_h / 2]), "body"),
             (_box([L, D * 0.25, back_h + seat_h], [0, D * 0.375, 0.04 + (back_h + seat_h) / 2]), "body")]
    for sx in (-1, 1):
        parts.append((_box([arm_w, D, seat_h + arm_h], [sx * (L / 2 - arm_w / 2), 0, 0.04 + (seat_h + arm_h) / 2]), "body"))
    n = int(rng.integers(2, 4))
    cw = (L - 2 * arm_w) / n
    for i in range(n):
        x = -L / 2 + arm_w + cw * (i + 0.5)
        parts.append((_box([cw * 0.97, D * 0.72, 0.06], [x, -D * 0.12, 0.04 + seat_h + 0.025]), "trim"))
    parts += _legs(rng, L / 2 - 0.05, D / 2 - 0.05, 0.045, 0.04, "metal")
    return parts


def _tvmonitor(rng):
    Wd = 1.0
    Hs = Wd * rng.uniform(0.55, 0.8)
    T = rng.uniform(0.04, 0.12)
    neck_h = rng.uniform(0.08, 0.2)
    parts = [(_box([Wd, T, Hs], [0, 0, neck_h + Hs / 2]), "body"),
             (_box([Wd * 0.92, 0.01, Hs * 0.88], [0, -T / 2 - 0.004, neck_h + Hs / 2]), "glass")]
    if rng.random() < 0.6:
        parts.append((_box([Wd * 0.5, T * 1.2, Hs * 0.6], [0, T * 0.5, neck_h + Hs / 2]), "body"))
    parts.append((_box([0.06, 0.04, neck_h + 0.01], [0, T * 0.3, neck_h / 2]), "metal"))
    parts.append((_box([Wd * rng.uniform(0.3, 0.5), 0.25, 0.02], [0, 0.0, 0.01]), "metal"))
    return parts


def _two_wheeler(rng, motor: bool):
    r = rng.uniform(0.15, 0.19) if not motor else rng.uniform(0.14, 0.17)
    tube = 0.012 if not motor else rng.uniform(0.03, 0.045)
    wb = 1.0 - 2 * r - 2 * tube  # wheel base so that the length is about 1
    yf, yr = -wb / 2, wb / 2
    parts = [(_wheel_torus(r, tube, [0, y, r + tube]), "trim") for y in (yf, yr)]
    hub = r + tube
    if motor:
        parts.append((_ellipsoid([0.09, 0.26, 0.1], [0, 0.0, hub + 0.12]), "body"))
        parts.append((_box([0.12, 0.3, 0.05], [0, 0.12, hub + 0.2]), "trim"))
        parts.append((_ellipsoid([0.08, 0.12, 0.1], [0, -0.05, hub - 0.02]), "metal"))
        parts.append((_segment([0, yf, hub], [0, yf + 0.12, hub + 0.35], 0.02), "metal"))
        parts.append((_segment([-0.2, yf + 0.12, hub + 0.35], [0.2, yf + 0.12, hub + 0.35], 0.015), "metal"))
        parts.append((_segment([0, yr, hub], [0, 0.1, hub + 0.05], 0.025), "metal"))
    else:
        seat_z = hub + rng.uniform(0.3, 0.38)
        head = [0, yf + 0.1, hub + rng.uniform(0.32, 0.38)]
        crank = [0, 0.02, hub]
        seat = [0, yr - 0.18, seat_z]
        for a, b in ((head, crank), (crank, seat), (seat, head), (crank, [0, yr, hub]), (seat, [0, yr, hub]),
                     ([0, yf, hub], head)):
            parts.append((_segment(a, b, 0.014), "body"))
        parts.append((_segment([-0.18, head[1] + 0.03, head[2] + 0.05], [0.18, head[1] + 0.03, head[2] + 0.05], 0.011), "metal"))
        parts.append((_segment(head, [0, head[1] + 0.03, head[2] + 0.05], 0.012), "metal"))
        parts.append((_box([0.07, 0.16, 0.03], [0, seat[1], seat_z + 0.02]), "trim"))
        for y in (yf, yr):
            parts.append((_cylinder(0.02, 0.05, [0, y, hub], "x"), "metal"))
            for ang in np.linspace(0, math.pi, 4, endpoint=False):
                d = np.array([0, math.cos(ang), math.sin(ang)]) * r
                parts.append((_segment(np.array([0, y, hub]) - d, np.array([0, y, hub]) + d, 0.004, sections=6), "metal"))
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


BUILDERS: dict[str, Callable[[np.random.Generator], list]] = {
    "aeroplane": _aeroplane,
    "bicycle": lambda rng: _two_wheeler(rng, motor=False),
    "boat": _boat,
    "bottle": _bottle,
    "bus": _bus,
    "car": _car,
    "chair": _chair,
    "diningtable": _diningtable,
    "motorbike": lambda rng: _two_wheeler(rng, motor=True),
    "sofa": _sofa,
    "train": _train,
    "tvmonitor": _tvmonitor,
}
CATEGORIES = tuple(sorted(BUILDERS))
SHIPPED = {"bicycle": pybullet_bicycle}  # real meshes from installed packages: they are cad_index 1


def _normalise(parts: list[tuple[trimesh.Trimesh, str]]) -> list[tuple[trimesh.Trimesh, str]]:
    """Centre on the bounding box, longest extent 1 (the PASCAL3D+ frame)."""
    lo = np.min([p.bounds[0] for p, _ in parts], 0)
    hi = np.max([p.bounds[1] for p, _ in parts], 0)
    s = 1.0 / float((hi - lo).max())
    c = (lo + hi) / 2
    out = []
    for p, role in parts:
        q = p.copy()
        q.apply_translation(-c)
        q.apply_scale(s)
        out.append((q, role))
    return out


def build_cad_model(category: str, cad_index: int, seed: int) -> CadModel:
    """Build instance ``cad_index`` (1-based) of ``category``; the same arguments give the same mesh.

    Where a package ships a real mesh of the category (SHIPPED), it is instance 1 and the
    procedural ones follow.
    """
    if category not in BUILDERS:
        raise ValueError(f"category: expected one of {list(CATEGORIES)}, got {category!r}")
    if cad_index < 1:
        raise ValueError(f"cad_index: expected >= 1 (1-based as PASCAL3D+), got {cad_index}")
    rng = np.random.default_rng([seed, CATEGORIES.index(category), cad_index])
    shipped = SHIPPED.get(category)
    parts = _normalise(shipped() if shipped is not None and cad_index == 1 else BUILDERS[category](rng))
    fused = trimesh.boolean.union([p for p, _ in parts], engine="manifold")
    if not fused.is_watertight:
        raise RuntimeError(f"{category} #{cad_index}: the fused CAD mesh is not watertight")
    return CadModel(category, cad_index, fused, parts)


# ---- Files ----

def write_off(mesh: trimesh.Trimesh, path: str | os.PathLike) -> None:
    """Write ``mesh`` as the CAD file ``path`` (``CAD/{category}/NN.off``) with :func:`ntdm.io.save_mesh`."""
    save_mesh(path, mesh.vertices, mesh.faces)


def load_cad_models(root: str | os.PathLike) -> dict[str, list[trimesh.Trimesh]]:
    """``root/CAD/{category}/NN.off`` -> {category: [mesh of cad_index 1, 2, ...]}.

    ``root`` may also be the ``CAD`` folder itself. Indices must run 1..N without gaps, so that
    ``models[category][cad_index - 1]`` is the annotated CAD model. Each file is read by
    :func:`ntdm.io.load_mesh` (coordinates as stored, duplicate vertices merged, faces that
    repeat a vertex dropped; its docstring has the full convention).
    """
    root = Path(root)
    cad = root / "CAD" if (root / "CAD").is_dir() else root
    if not cad.is_dir():
        raise FileNotFoundError(f"{root}: no CAD folder (expected {root / 'CAD'}/{{category}}/NN.off)")
    out: dict[str, list[trimesh.Trimesh]] = {}
    for cat_dir in sorted(p for p in cad.iterdir() if p.is_dir()):
        files = {int(m.group(1)): f for f in cat_dir.iterdir() if (m := re.fullmatch(r"(\d+)\.off", f.name))}
        if not files:
            continue
        expected = list(range(1, len(files) + 1))
        if sorted(files) != expected:
            raise ValueError(f"{cat_dir}: CAD indices must be 01..{len(files):02d}, got {sorted(files)}")
        out[cat_dir.name] = [load_mesh(files[i]) for i in expected]
    if not out:
        raise FileNotFoundError(f"{cad}: no {{category}}/NN.off files")
    return out
