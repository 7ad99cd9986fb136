"""Mesh primitives the CAD builders assemble, in object units with z up and the front towards -y.

Every function returns one closed trimesh; a builder returns a list of ``(mesh, role)`` parts
(roles: :data:`ROLES`) that :func:`ntdm.data.cad.catalog.build_cad_model` fuses into one
watertight solid.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import trimesh

ROLES = ("body", "trim", "glass", "metal")  # material roles the image synthesis gives their own looks

Part = tuple[trimesh.Trimesh, str]


def box(size, center) -> trimesh.Trimesh:
    """An axis-aligned box of extents ``size`` [3] centred at ``center`` [3]."""
    m = trimesh.creation.box(extents=size)
    m.apply_translation(center)
    return m


def cylinder(radius: float, length: float, center, axis: str = "z", sections: int = 24) -> trimesh.Trimesh:
    """A cylinder along the x, y or z axis centred at ``center``."""
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    elif axis != "z":
        raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")
    m.apply_translation(center)
    return m


def segment(p0, p1, radius: float, sections: int = 12) -> trimesh.Trimesh:
    """A tube of ``radius`` from point ``p0`` to ``p1``."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], float), sections=sections)


def rounded_box(size, center, radius: float) -> trimesh.Trimesh:
    """A box of extents ``size`` [3] centred at ``center`` with edges rounded by ``radius`` (a
    cushion, a screen's case): the hull of a small ball in each corner."""
    half = np.asarray(size, float) / 2
    r = min(float(radius), float(half.min()))
    ball = trimesh.creation.icosphere(subdivisions=1, radius=r).vertices
    corners = [np.array(s) * (half - r) for s in itertools.product((-1, 1), repeat=3)]
    return hull(np.concatenate([ball + c for c in corners]) + np.asarray(center, float))


def ellipsoid(radii, center, subdivisions: int = 3) -> trimesh.Trimesh:
    """An ellipsoid with semi-axes ``radii`` [3] centred at ``center``."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    m.apply_scale(radii)
    m.apply_translation(center)
    return m


def hull(points) -> trimesh.Trimesh:
    """The convex hull of points [N, 3]; refuses points that are (nearly) coplanar, whose hull is
    flat and could not be fused into a solid."""
    pts = np.asarray(points, float)
    spread = np.linalg.svd(pts - pts.mean(0), compute_uv=False)  # extents along the principal axes
    if len(spread) < 3 or not spread[2] > 1e-9 * spread[0]:
        raise ValueError(f"hull: expected points spanning a volume, got {len(pts)} (nearly) coplanar points")
    return trimesh.convex.convex_hull(pts)


def revolve(profile, center=(0.0, 0.0, 0.0), sections: int = 32) -> trimesh.Trimesh:
    """A solid of revolution about the vertical axis through ``center`` (a bottle, a pedestal):
    the side profile [(r, z), ...] runs from the axis at the bottom (r = 0) up to the axis at the
    top; it need not be convex."""
    m = trimesh.creation.revolve(np.asarray(profile, float), sections=sections)
    m.apply_translation(center)
    return m


def arc(center, radius: float, start: float, stop: float, n: int, plane: str = "yz") -> np.ndarray:
    """``n`` points [n, 3] on a circular arc about ``center`` from angle ``start`` to ``stop``
    (radians) in the ``plane`` "xy", "yz" or "xz", the angle measured from the plane's first axis
    towards its second (a mudguard, a rocker, a handle)."""
    axes = {"xy": (0, 1), "yz": (1, 2), "xz": (0, 2)}
    if plane not in axes:
        raise ValueError(f"plane: expected 'xy', 'yz' or 'xz', got {plane!r}")
    a = np.linspace(start, stop, n)
    pts = np.tile(np.asarray(center, float), (n, 1))
    i, j = axes[plane]
    pts[:, i] += radius * np.cos(a)
    pts[:, j] += radius * np.sin(a)
    return pts


def polyline(points, radius: float, sections: int = 12) -> list[trimesh.Trimesh]:
    """A bent tube of ``radius`` through ``points`` [N, 3] (a handlebar, a tubular frame): one
    segment per leg and a ball at every inner bend, so that the bends are closed."""
    pts = np.asarray(points, float)
    tubes = [segment(a, b, radius, sections) for a, b in zip(pts[:-1], pts[1:])]
    balls = []
    for p in pts[1:-1]:
        ball = trimesh.creation.icosphere(subdivisions=1, radius=radius)
        ball.apply_translation(p)
        balls.append(ball)
    return tubes + balls


def extrude_x(profile, x0: float, x1: float) -> trimesh.Trimesh:
    """The convex hull of a side profile [(y, z), ...] swept from x = x0 to x = x1 (a car's or a
    boat's body seen from the side)."""
    return hull([[x, y, z] for x in (x0, x1) for y, z in profile])


def wheel(radius: float, width: float, center, axis: str = "x") -> trimesh.Trimesh:
    """A wheel (a short cylinder) with its axle along ``axis``."""
    return cylinder(radius, width, center, axis, sections=24)


def tyre(radius: float, tube: float, center) -> trimesh.Trimesh:
    """A thin tyre: a torus in the y-z plane (axle along x), as a two-wheeler's."""
    m = trimesh.creation.torus(major_radius=radius, minor_radius=tube, major_sections=32, minor_sections=10)
    m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    m.apply_translation(center)
    return m


def wing(root_y: float, root_chord: float, span: float, tip_chord: float, sweep: float, z: float,
         thickness: float, dihedral: float = 0.0, x0: float = 0.0) -> list[trimesh.Trimesh]:
    """A symmetric pair of flat wings (or tailplanes): one hull per side, joined at the root.

    The root spans y in [root_y - root_chord / 2, root_y + root_chord / 2] at x = +-x0, the tips at
    x = +-span / 2 start ``sweep`` behind the root's leading edge (+y is aft) with chord
    ``tip_chord``, raised by ``dihedral`` (object units).
    """
    parts = []
    lead = root_y - root_chord / 2
    for sx in (-1, 1):
        pts = []
        for dz in (-thickness / 2, thickness / 2):
            pts += [[sx * x0, lead, z + dz], [sx * x0, lead + root_chord, z + dz],
                    [sx * span / 2, lead + sweep, z + dihedral + dz * 0.5],
                    [sx * span / 2, lead + sweep + tip_chord, z + dihedral + dz * 0.5]]
        parts.append(hull(pts))
    if x0 > 0:
        parts.append(box([2 * x0, root_chord, thickness], [0, root_y, z]))
    return parts


def fin(y0: float, root_chord: float, height: float, tip_chord: float, sweep: float, z: float,
        thickness: float, x: float = 0.0, cant: float = 0.0) -> trimesh.Trimesh:
    """A vertical fin at x = ``x`` from height ``z`` up by ``height``: root chord from y0 aft,
    tip ``sweep`` further aft; ``cant`` leans the tip outwards (x offset at the top)."""
    pts = []
    for dx in (-thickness / 2, thickness / 2):
        pts += [[x + dx, y0, z], [x + dx, y0 + root_chord, z],
                [x + cant + dx * 0.5, y0 + sweep, z + height], [x + cant + dx * 0.5, y0 + sweep + tip_chord, z + height]]
    return hull(pts)


def fuselage(length: float, radius: float, z: float, nose: float = 0.25, tail: float = 0.35,
             tail_radius: float = 0.25, tail_rise: float = 0.0, y_center: float = 0.0,
             sections: int = 16) -> list[trimesh.Trimesh]:
    """A round fuselage along y (nose at -y): a tube of ``radius`` whose nose (the first ``nose``
    fraction of the length) rounds to a point and whose tail (the last ``tail`` fraction) narrows to
    ``tail_radius * radius`` and rises by ``tail_rise``: the convex hulls of consecutive rings
    (overlapping pieces that the CAD fusion joins)."""
    ys = np.linspace(-length / 2, length / 2, 17) + y_center
    t = (ys - ys[0]) / length
    r = np.full_like(t, radius)
    zc = np.full_like(t, z)
    front = t < nose
    r[front] = radius * np.sqrt(np.clip(1 - ((nose - t[front]) / nose) ** 2, 0.02, 1))
    back = t > 1 - tail
    u = (t[back] - (1 - tail)) / tail
    r[back] = radius * (1 - (1 - tail_radius) * u)
    zc[back] = z + tail_rise * u ** 1.5
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    rings = [np.stack([ri * np.cos(ang), np.full_like(ang, y), zi + ri * np.sin(ang)], -1)
             for y, ri, zi in zip(ys, r, zc)]
    return [hull(np.concatenate([a, b])) for a, b in zip(rings[:-1], rings[1:])]


def legs(sx: float, sy: float, h: float, t: float, role: str = "metal", round_legs: bool = False) -> list[Part]:
    """Four legs of height ``h`` and thickness ``t`` at (+-sx, +-sy), standing on z = 0."""
    parts = []
    for x in (-sx, sx):
        for y in (-sy, sy):
            leg = cylinder(t / 2, h, [x, y, h / 2], "z", sections=12) if round_legs else box([t, t, h], [x, y, h / 2])
            parts.append((leg, role))
    return parts
