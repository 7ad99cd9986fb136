"""Where the domain-shift pipeline's occluders go (ntdm.data.shift): ray casts and placement.

An occluder assembly (ntdm.data.shift_assets.occluder) is centred on the line of sight through a
point of the object (nearer the object's centre for higher levels), somewhere between the camera
and the object's bounding box, turned to face the camera, and scaled about its centre. The
largest admissible scale keeps every point of it (surface samples and vertices) :data:`MARGIN`
outside the object's bounding box and :data:`NEAR` (view depth) in front of the camera: a
geometric scan of scales finds the first that breaks either, bisection refines it. Then
bisection on the scale finds a covered fraction ``|amodal & first hit occluder| / |amodal|``
near the middle of the level's band; each step is one ray cast of the object's pixels against
the assembly alone in its own frame (the rays move, the mesh does not: no BVH rebuild, and no
kernel recompiles, the ray arrays being data), the object's own distances along the same rays
deciding what lies in front. A draw that cannot reach its band raises ``_Miss``;
:func:`place_with_retries` draws again from child generators ``(seed, level, attempt)``, as
ntdm.data.generate's ``_occlude_with_retries`` does for the training pipeline, and raises a
RuntimeError naming the level, band and reasons after :data:`ATTEMPTS` draws.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from ntdm.camera import Camera
from ntdm.data import shift_assets as assets
from ntdm.data.cad import CadModel
from ntdm.data.dataset import LEVELS
from ntdm.data.occluders import BANDS
from ntdm.io import to_numpy
from ntdm.variant import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402

NEAR = 0.3  # occluders stay this far (view depth) in front of the camera
MARGIN = 0.03  # and this far outside the object's bounding box
ATTEMPTS = 8  # draws per level before RuntimeError
STREAM = 0x5F1F  # separates the child generators here from every other (seed, level, attempt) one
# the kinds that can cover 40-80 % of an object in one piece (fences and poles leave gaps)
SOLID_KINDS = ("box", "sphere", "slab", "blob", "log")


def view_frame(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up): horizontal unit vectors from the camera towards the object and to
    its right, and z."""
    a = float(camera.azimuth)
    return np.array([-math.sin(a), math.cos(a), 0.0]), np.array([math.cos(a), math.sin(a), 0.0]), np.array([0.0, 0, 1])


# ---- Ray casts ----

def mi_mesh(name: str, meshes: list, bsdf: dict | None, smooth: bool = False):
    """One Mitsuba mesh from trimesh meshes (no uv: the shift textures are solid)."""
    V = np.concatenate([np.asarray(m.vertices, np.float32) for m in meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    F = np.concatenate([np.asarray(m.faces, np.uint32) + o for m, o in zip(meshes, offsets)])
    mesh = mi.Mesh(name, len(V), len(F), has_vertex_normals=smooth, props=mi.Properties())
    params = mi.traverse(mesh)
    params["vertex_positions"] = V.ravel()
    params["faces"] = F.ravel()
    params.update()
    if bsdf is not None:
        mesh.set_bsdf(mi.load_dict(bsdf))
    return mesh


def shape_id(shape) -> int:
    """The id that ``si.shape`` carries for ``shape`` in a ray cast (:func:`cast`)."""
    return int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape)))[0])


def cast(scene, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hits of rays [N, 3] (origins [N, 3] or [3]): (distance [N], inf on a miss; shape id
    [N] (:func:`shape_id`), 0 on a miss)."""
    d = np.asarray(directions, np.float64)
    o = np.broadcast_to(np.asarray(origins, np.float64), d.shape)
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(np.ascontiguousarray(o[:, k])) for k in range(3))),
                   mi.Vector3f(*(mi.Float(np.ascontiguousarray(d[:, k])) for k in range(3))))
    si = scene.ray_intersect(ray)
    valid = np.array(si.is_valid(), dtype=bool)
    t = np.where(valid, np.array(si.t, dtype=np.float64), np.inf)
    ids = np.where(valid, np.array(dr.reinterpret_array(mi.UInt32, si.shape)), 0)
    return t, ids


@dataclass
class ObjectView:
    """The object alone seen by the camera: rays through the pixel centres and their first hits."""

    camera: Camera
    centre: np.ndarray  # [3] camera centre
    axis: np.ndarray  # [3] viewing direction
    directions: np.ndarray  # [H*W, 3] unit rays (Camera.ray_directions)
    depth: np.ndarray  # [H*W] distance to the object along each ray, inf off it
    box: tuple[np.ndarray, np.ndarray]  # the object's bounding box (lo, hi)

    @property
    def amodal(self) -> np.ndarray:
        return np.isfinite(self.depth).reshape(self.camera.height, self.camera.width)

    @staticmethod
    def of(model: CadModel, camera: Camera) -> ObjectView:
        cam = camera.detach()
        scene = mi.load_dict({"type": "scene", "object": mi_mesh("object", [m for m, _ in model.parts], None)})
        C = to_numpy(cam.center().double())
        d = to_numpy(cam.ray_directions().double()).reshape(-1, 3)
        depth, _ = cast(scene, C, d)
        axis = -to_numpy(cam.rotation().double())[2]
        return ObjectView(cam, C, axis, d, depth, (model.mesh.bounds[0].copy(), model.mesh.bounds[1].copy()))


# ---- Occluders ----

@dataclass
class Placement:
    """A level's occluder assembly in the world: [(trimesh, BSDF dict, smooth)] and its covered
    fraction by the assembly's own ray cast (the final one comes from the rendered scene)."""

    level: str
    kind: str
    parts: list
    coverage: float
    attempt: int


class _Miss(Exception):
    """This draw cannot reach the band."""


def place_occluder(view: ObjectView, band: tuple[float, float], rng: np.random.Generator, style: tuple,
                   level: str = "", attempt: int = 0) -> Placement:
    """One draw of an occluder assembly covering a fraction of the object inside ``band``
    (module doc); raises _Miss when it cannot."""
    lo, hi = band
    width = hi - lo
    kind = str(rng.choice(assets.OCCLUDERS if lo < 0.4 else SOLID_KINDS))
    parts = assets.occluder(kind, rng, style)
    local = mi.load_dict({"type": "scene",
                          **{f"p{i}": mi_mesh(f"p{i}", [m], None) for i, (m, _, _) in enumerate(parts)}})
    samples = np.concatenate([trimesh.sample.sample_surface(m, 500, seed=int(rng.integers(2 ** 31)))[0]
                              for m, _, _ in parts] + [m.vertices for m, _, _ in parts])
    # ---- Where: on the line of sight through a point of the object, before its bounding box ----
    W = view.camera.width
    on = np.flatnonzero(np.isfinite(view.depth))
    rc = np.stack(np.divmod(on, W), -1).astype(float)
    mean = rc.mean(0)
    aim = mean + rng.uniform(0.0, 1.0 - lo) * (rc[int(rng.integers(len(on)))] - mean)
    d_aim = view.directions[on[np.argmin(((rc - aim) ** 2).sum(1))]]
    box_lo, box_hi = view.box[0] - MARGIN, view.box[1] + MARGIN
    with np.errstate(divide="ignore"):
        t1, t2 = (box_lo - view.centre) / d_aim, (box_hi - view.centre) / d_aim
    t_front = float(np.minimum(t1, t2).max())
    t_near = NEAR / float(d_aim @ view.axis) + 0.5
    if t_front - 0.1 <= t_near:
        raise _Miss("the object's box reaches the camera")
    centre = view.centre + (t_near + rng.uniform(0.3, 0.95) * (t_front - 0.1 - t_near)) * d_aim
    forward, right, up = view_frame(view.camera)
    yaw = rng.uniform(-0.5, 0.5)
    Q = np.stack([math.cos(yaw) * right + math.sin(yaw) * forward, -math.sin(yaw) * right + math.cos(yaw) * forward,
                  up], 1)  # local -> world rotation (columns)

    def feasible(s: float) -> bool:
        X = centre + s * samples @ Q.T
        clear = (np.any(X < box_lo, axis=1) | np.any(X > box_hi, axis=1)).all()
        return bool(clear and ((X - view.centre) @ view.axis >= NEAR).all())

    # ---- How large it may be: the first infeasible scale of a geometric scan, refined ----
    scales = 0.01 * 1.25 ** np.arange(35)
    bad = next((i for i, s in enumerate(scales) if not feasible(s)), len(scales))
    if bad == 0:
        raise _Miss("no room for the occluder")
    s_ok, s_bad = scales[bad - 1], scales[min(bad, len(scales) - 1)]
    for _ in range(12 if bad < len(scales) else 0):
        m = 0.5 * (s_ok + s_bad)
        s_ok, s_bad = (m, s_bad) if feasible(m) else (s_ok, m)

    # ---- How large it must be: bisection of the covered fraction ----
    rays = view.directions[on]
    d_local, t_obj = rays @ Q, view.depth[on]

    def covered(s: float) -> float:
        t, _ = cast(local, ((view.centre - centre) @ Q) / s, d_local)
        return float((s * t < t_obj).mean())

    target = lo + width * rng.uniform(0.35, 0.65)
    a, b, f = 0.0, s_ok, covered(s_ok)
    if f < lo + 0.2 * width:
        raise _Miss(f"{kind} covers at most {f:.2f}")
    best = (abs(f - target), s_ok, f)
    for _ in range(18):
        if best[0] <= 0.1 * width:
            break
        m = 0.5 * (a + b)
        f = covered(m)
        best = min(best, (abs(f - target), m, f))
        a, b = (m, b) if f < target else (a, m)
    _, s, f = best
    if not lo + 0.15 * width <= f <= hi - 0.15 * width:
        raise _Miss(f"{kind}: bisection reached {f:.2f}")
    world = []
    for m, bsdf, smooth in parts:
        m = m.copy()
        m.apply_transform(np.block([[s * Q, centre[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
        world.append((m, bsdf, smooth))
    return Placement(level, kind, world, f, attempt)


def place_with_retries(view: ObjectView, level: str, seed: int, style: tuple, attempts: int = ATTEMPTS) -> Placement:
    """:func:`place_occluder` with a fresh child generator (seed, level, attempt) per draw;
    RuntimeError after ``attempts`` draws."""
    reasons = []
    for attempt in range(attempts):
        rng = np.random.default_rng([int(seed), LEVELS.index(level), attempt, STREAM])
        try:
            return place_occluder(view, BANDS[level], rng, style, level, attempt)
        except _Miss as miss:
            reasons.append(str(miss))
    raise RuntimeError(f"shift: no occluder reached the {level} band {BANDS[level]} after {attempts} draws "
                       f"(object of {int(view.amodal.sum())} pixels): {'; '.join(reasons)}")
