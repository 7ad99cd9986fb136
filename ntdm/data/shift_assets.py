"""The assets of the domain-shift pipeline (ntdm.data.shift): materials, lights, backdrops, occluders.

Nothing here is shared with the training pipeline (ntdm.data.synth, photos, occluders): its
materials are Mitsuba's stock ``diffuse``, ``plastic``, ``roughplastic``, ``roughconductor``,
``roughdielectric`` and ``dielectric`` BSDFs (training: ``principled``) with the procedural
textures of :mod:`ntdm.data.shift_textures` (training: photos, noise, stripes, checker); its
lights are a ``directional`` sun, ``spot`` and ``point`` lamps and a ``constant`` procedural sky,
in colour temperatures (training: a photo environment map and a rectangle area light); its
backgrounds are 3D geometry in the scene (a ground plane, a back wall, building blocks) instead
of composited photos; its occluders are 3D solids (boxes, poles, spheres, slabs, fences, logs and
pybullet's random blobs) instead of pasted 2D patches.

Every builder takes a numpy Generator and returns Mitsuba dict fragments or trimesh meshes; the
occluder builders return meshes in a local frame (x right, y away from the camera, z up) whose
farthest vertex lies at distance 1 from the origin, so that ntdm.data.shift_placement can scale
them.
"""
from __future__ import annotations

import colorsys
import functools
from pathlib import Path

import numpy as np
import trimesh

from ntdm.data.shift_textures import PATTERNS
from ntdm.io import to_list

BSDFS = {  # per part role of ntdm.data.cad, and for the scene around the object
    "body": ("roughplastic", "plastic", "diffuse", "roughconductor"),
    "trim": ("diffuse", "roughplastic"),
    "glass": ("roughdielectric", "dielectric", "roughconductor"),
    "metal": ("roughconductor",),
    "ground": ("diffuse", "roughplastic"),
    "backdrop": ("diffuse", "roughplastic"),
    "occluder": ("diffuse", "roughplastic", "plastic", "roughconductor"),
}
CONDUCTORS = ("Al", "Ag", "Cr", "Cu", "Au", "Ni_palik", "TiN", "W")  # Mitsuba presets that ship
EMITTERS = ("directional", "constant", "spot", "point")
LIGHTINGS = ("sun", "dusk", "overcast", "studio", "night")
BACKDROPS = ("open", "street", "studio", "sky")
GROUNDS = {"pavement": "tiles", "parquet": "tiles", "pavers": "hexagons", "terrazzo": "dots", "stone": "marble",
           "field": "camo", "deck": "wood"}
OCCLUDERS = ("box", "poles", "sphere", "slab", "fence", "log", "blob")
BLOBS = 1000  # pybullet_data/random_urdfs/000..999


# ---- Colours ----

def linear(rgb) -> list[float]:
    """Display colour (gamma 2.2) -> linear RGB list."""
    return [float(np.clip(c, 0.0, 1.0)) ** 2.2 for c in rgb]


def hsv(h: float, s: float, v: float) -> list[float]:
    """A linear RGB colour from hue (degrees), saturation and value."""
    return linear(colorsys.hsv_to_rgb((h % 360.0) / 360.0, s, v))


def kelvin(t: float) -> np.ndarray:
    """Linear RGB of a black body at ``t`` kelvin (Tanner Helland's fit), unit luminance."""
    t = t / 100.0
    r = 1.0 if t <= 66 else 1.2929 * (t - 60) ** -0.1332
    g = 0.3901 * np.log(t) - 0.6318 if t <= 66 else 1.1299 * (t - 60) ** -0.0755
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else 0.5432 * np.log(t - 10) - 1.1962)
    rgb = np.array(linear([r, g, b]))
    return rgb / max(float(rgb @ [0.2126, 0.7152, 0.0722]), 1e-6)


def random_colour(rng: np.random.Generator, sat=(0.2, 0.9), val=(0.25, 0.95)) -> list[float]:
    return hsv(rng.uniform(0, 360), rng.uniform(*sat), rng.uniform(*val))


# ---- Textures (ntdm.data.shift_textures) ----

def _yaw_rows(angle: float) -> dict:
    c, s = np.cos(angle), np.sin(angle)
    return {"rx": [c, s, 0.0], "ry": [-s, c, 0.0], "rz": [0.0, 0.0, 1.0]}


def _random_rows(rng: np.random.Generator) -> dict:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return {"rx": to_list(q[0]), "ry": to_list(q[1]), "rz": to_list(q[2])}


def pattern(kind: str, rng: np.random.Generator, scale: float, a=None, b=None, c=None, upright: bool = True) -> dict:
    """A ``shift_{kind}`` texture dict with random colours, frame and parameters; ``upright``
    turns the frame about z only (tiles stay level), else anywhere."""
    if kind not in PATTERNS:
        raise ValueError(f"kind: expected one of {PATTERNS}, got {kind!r}")
    a = a or random_colour(rng)
    b = b or random_colour(rng, val=(0.05, 0.5))
    tex = {"type": f"shift_{kind}", "a": a, "b": b, "scale": float(scale), "seed": int(rng.integers(2 ** 31)),
           "offset": to_list(rng.uniform(-10, 10, 3)),
           **(_yaw_rows(rng.uniform(0, 2 * np.pi)) if upright else _random_rows(rng))}
    if kind in ("camo", "windows"):
        tex["c"] = c or random_colour(rng)
    extra = {"tiles": lambda: {"grout": rng.uniform(0.03, 0.1), "bond": float(rng.choice([0.0, 0.5])),
                               "aspect": float(rng.choice([1.0, 1.0, 2.0, 4.0])), "jitter": rng.uniform(0.05, 0.4)},
             "hexagons": lambda: {"border": rng.uniform(0.03, 0.1), "jitter": rng.uniform(0.05, 0.4)},
             "dots": lambda: {"radius": rng.uniform(0.12, 0.42), "jitter": rng.uniform(0.0, 0.1)},
             "wood": lambda: {"rings": rng.uniform(3, 10), "warp": rng.uniform(0.3, 1.2)},
             "marble": lambda: {"veins": rng.uniform(1.5, 5), "turbulence": rng.uniform(2, 7)},
             "camo": lambda: {"split": rng.uniform(0.35, 0.55), "split2": rng.uniform(0.35, 0.65)},
             "windows": lambda: {"margin": rng.uniform(0.12, 0.3), "aspect": rng.uniform(1.0, 1.8),
                                 "lit": rng.uniform(0.0, 0.4)}}[kind]()
    return {**tex, **{k: float(v) for k, v in extra.items()}}


def solid(rgb) -> dict:
    return {"type": "shift_solid", "a": [float(x) for x in rgb]}


# ---- Materials ----

def material(role: str, rng: np.random.Generator, texture: dict | None = None, kind: str | None = None) -> dict:
    """A random BSDF dict for ``role`` (a key of :data:`BSDFS`), of plugin type ``kind`` when
    given; ``texture`` (a texture dict) colours it where the BSDF has a diffuse colour, else a
    random plain colour does. Roughness stays >= 0.15: the pipeline samples lights only, and a
    sharper lobe under the sampled sky gives fireflies."""
    kind = kind or str(rng.choice(BSDFS[role]))
    colour = texture or solid(random_colour(rng))
    if role == "trim":
        colour = texture or solid([rng.uniform(0.01, 0.06)] * 3)
    if kind == "diffuse":
        return {"type": "diffuse", "reflectance": colour}
    if kind in ("plastic", "roughplastic"):
        out = {"type": kind, "diffuse_reflectance": colour, "int_ior": float(rng.uniform(1.4, 1.65)),
               "nonlinear": bool(rng.random() < 0.5)}
        if kind == "roughplastic":
            out.update(alpha=float(rng.uniform(0.15, 0.5)), distribution=str(rng.choice(["beckmann", "ggx"])))
        return out
    if kind == "roughconductor":
        if role == "glass":  # a dark, tinted mirror-like window
            return {"type": kind, "material": "none", "alpha": float(rng.uniform(0.2, 0.35)),
                    "specular_reflectance": solid(rng.uniform(0.03, 0.2, 3))}
        return {"type": kind, "material": str(rng.choice(CONDUCTORS)), "alpha": float(rng.uniform(0.25, 0.55)),
                "distribution": str(rng.choice(["beckmann", "ggx"]))}
    if kind == "roughdielectric":
        return {"type": kind, "int_ior": float(rng.uniform(1.33, 1.6)), "alpha": float(rng.uniform(0.2, 0.4))}
    if kind == "dielectric":  # light sampling sees only its black interior: a dark window
        return {"type": kind, "int_ior": float(rng.uniform(1.33, 1.6))}
    raise AssertionError(kind)


# ---- Lights ----

def sky(rng: np.random.Generator, zenith, horizon, ground, sun_dir, glow: float, scale: float) -> dict:
    """The ``constant`` emitter with a procedural ``shift_sky`` gradient (display colours, times ``scale``)."""
    return {"type": "constant", "radiance": {
        "type": "shift_sky",
        **{k: to_list(scale * np.array(linear(c))) for k, c in zip("abc", (zenith, horizon, ground))},
        "sun": [float(x) for x in sun_dir], "glow": to_list(scale * glow * kelvin(rng.uniform(3500, 6000))),
        "exponent": float(rng.uniform(0.3, 0.8)), "glow_size": float(rng.uniform(20, 80))}}


def _direction(az: float, el: float) -> np.ndarray:
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def lights(kind: str, rng: np.random.Generator, view_dir: np.ndarray) -> dict:
    """Emitter dicts of a lighting ``kind`` (:data:`LIGHTINGS`); ``view_dir`` points from the object to the camera."""
    az = rng.uniform(0, 2 * np.pi)
    out = {}
    if kind in ("sun", "dusk", "overcast"):
        el = np.radians({"sun": rng.uniform(25, 70), "dusk": rng.uniform(4, 18), "overcast": rng.uniform(30, 80)}[kind])
        sun = _direction(az, el)
        temp = {"sun": (4800, 6500), "dusk": (2200, 3500), "overcast": (6500, 8500)}[kind]
        power = {"sun": rng.uniform(2.5, 5.0), "dusk": rng.uniform(1.5, 3.5), "overcast": rng.uniform(0.2, 0.8)}[kind]
        out["sun"] = {"type": "directional", "direction": to_list(-sun),
                      "irradiance": {"type": "shift_solid", "a": to_list(power * kelvin(rng.uniform(*temp)))}}
        if kind == "dusk":
            zenith, horizon = hsv(rng.uniform(210, 260), 0.6, 0.45), hsv(rng.uniform(10, 40), 0.7, 0.95)
        elif kind == "overcast":
            g = rng.uniform(0.6, 0.85)
            zenith, horizon = hsv(210, 0.08, g), hsv(210, 0.04, g + 0.1)
        else:
            zenith, horizon = hsv(rng.uniform(195, 225), rng.uniform(0.4, 0.8), 0.8), hsv(200, 0.15, 0.95)
        out["sky"] = sky(rng, zenith, horizon, hsv(rng.uniform(20, 60), 0.3, 0.35), sun,
                         {"sun": 3.0, "dusk": 6.0, "overcast": 0.0}[kind],
                         {"sun": rng.uniform(0.5, 1.0), "dusk": rng.uniform(0.4, 0.8),
                          "overcast": rng.uniform(1.0, 1.8)}[kind])
        return out
    # lamps around the object: a key light off the viewing line, optionally a coloured fill
    v = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    v_az = np.arctan2(v[1], v[0])
    for i in range(int(rng.integers(1, 3)) if kind == "studio" else int(rng.integers(2, 4))):
        a = v_az + rng.choice([-1, 1]) * rng.uniform(np.radians(30), np.radians(110))
        pos = _direction(a, np.radians(rng.uniform(20, 65))) * rng.uniform(2.5, 5.0)
        temp = rng.uniform(2800, 7500) if kind == "studio" else float(rng.choice([1900, 2700, 4000, 9000]))
        power = rng.uniform(15, 40) * (1.0 if i == 0 else 0.4)
        colour = {"type": "shift_solid", "a": to_list(power * kelvin(temp))}
        if rng.random() < 0.6:
            out[f"lamp{i}"] = {"type": "spot", "intensity": colour, "cutoff_angle": float(rng.uniform(25, 50)),
                               "to_world": _look_at(pos, rng.normal(0, 0.1, 3))}
        else:
            out[f"lamp{i}"] = {"type": "point", "position": to_list(pos), "intensity": colour}
    dark = kind == "night"
    out["sky"] = sky(rng, hsv(rng.uniform(200, 250), 0.5, 0.15 if dark else 0.5),
                     hsv(rng.uniform(180, 260), 0.2, 0.25 if dark else 0.7), hsv(0, 0.0, 0.1), -v, 0.0,
                     rng.uniform(0.05, 0.2) if dark else rng.uniform(0.15, 0.4))
    return out


def _look_at(origin, target):
    from ntdm.variant import mitsuba

    mi = mitsuba()
    return mi.ScalarTransform4f().look_at(origin=[float(x) for x in origin], target=[float(x) for x in target],
                                          up=[0.0, 0.0, 1.0])


# ---- Backdrops ----

def _quad(corner: np.ndarray, u: np.ndarray, v: np.ndarray) -> trimesh.Trimesh:
    vs = np.array([corner, corner + u, corner + u + v, corner + v])
    return trimesh.Trimesh(vs, [[0, 1, 2], [0, 2, 3]], process=False)


def _box(centre, extents, yaw: float = 0.0) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents)
    m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    m.apply_translation(centre)
    return m


def ground(rng: np.random.Generator, z: float) -> tuple[trimesh.Trimesh, dict, str]:
    """A textured ground plane at height ``z`` (80 x 80 units): (mesh, BSDF dict, kind)."""
    kind = str(rng.choice(list(GROUNDS)))
    plan = {"pavement": dict(scale=rng.uniform(1.5, 4)), "parquet": dict(scale=rng.uniform(3, 6)),
            "pavers": dict(scale=rng.uniform(2, 6)), "terrazzo": dict(scale=rng.uniform(6, 14)),
            "stone": dict(scale=rng.uniform(0.3, 1.0)), "deck": dict(scale=rng.uniform(0.5, 1.5)),
            "field": dict(scale=rng.uniform(0.4, 1.5), a=hsv(rng.uniform(70, 130), 0.6, 0.45),
                          b=hsv(rng.uniform(25, 50), 0.5, 0.35), c=hsv(rng.uniform(60, 100), 0.5, 0.6))}[kind]
    tex = pattern(GROUNDS[kind], rng, upright=True, **plan)
    if kind == "parquet":
        tex.update(aspect=5.0, bond=0.5)
    if kind == "deck":  # rings about a horizontal axis: boards along it
        yaw = rng.uniform(0, np.pi)
        tex.update(rx=[0.0, 0.0, 1.0], ry=[np.cos(yaw), np.sin(yaw), 0.0], rz=[-np.sin(yaw), np.cos(yaw), 0.0])
    mesh = _quad(np.array([-40.0, -40.0, z]), np.array([80.0, 0, 0]), np.array([0, 80.0, 0]))
    return mesh, material("ground", rng, tex), kind


def backdrop(kind: str, rng: np.random.Generator, z: float, forward: np.ndarray, right: np.ndarray,
             depth: float) -> list[tuple[trimesh.Trimesh, dict]]:
    """Geometry behind the object: every point lies at least ``depth`` beyond the object's centre
    along the horizontal ``forward`` (from the camera), so none of it can come between the camera
    and the object. "studio": a back wall; "street": blocks of buildings; else nothing."""
    up = np.array([0.0, 0.0, 1.0])
    bsdf = str(rng.choice(BSDFS["backdrop"]))  # one type for all: one shading routine to compile
    if kind == "studio":
        d = depth + rng.uniform(0.0, 3.0)
        wall = _quad(forward * d - right * 20 + up * z, right * 40, up * 20)
        tex = pattern(str(rng.choice(["tiles", "marble", "hexagons", "dots", "wood"])), rng, rng.uniform(0.8, 4))
        return [(wall, material("backdrop", rng, tex, bsdf))]
    if kind == "street":
        out = []
        d0 = depth + rng.uniform(0.5, 6.0)
        x = -rng.uniform(8, 12)
        while x < 12:
            w, h, dep = rng.uniform(1.5, 5), rng.uniform(1.5, 9), rng.uniform(1.5, 5)
            centre = forward * (d0 + rng.uniform(0, 3) + dep / 2) + right * (x + w / 2) + up * (z + h / 2)
            m = _box(centre, [w, dep, h], np.arctan2(right[1], right[0]))
            tex = pattern("windows", rng, rng.uniform(1.0, 3.0), a=random_colour(rng, (0.05, 0.4), (0.3, 0.9)),
                          b=hsv(rng.uniform(190, 230), 0.3, rng.uniform(0.05, 0.25)),
                          c=hsv(rng.uniform(30, 50), 0.6, 0.95))
            out.append((m, material("backdrop", rng, tex, bsdf)))
            x += w + rng.uniform(0.0, 1.5)
        return out
    return []


# ---- Occluders ----

def _normalised(meshes: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Centre the assembly on its bounding box and scale its farthest vertex to distance 1."""
    v = np.concatenate([m.vertices for m in meshes])
    c = (v.min(0) + v.max(0)) / 2
    r = float(np.linalg.norm(v - c, axis=1).max())
    out = []
    for m in meshes:
        m = m.copy()
        m.apply_translation(-c)
        m.apply_scale(1.0 / r)
        out.append(m)
    return out


@functools.lru_cache(maxsize=64)
def blob(index: int) -> trimesh.Trimesh:
    """pybullet's random blob ``random_urdfs/{index:03d}/{index:03d}.obj`` as a trimesh."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.obj"
    return trimesh.load(path, force="mesh", process=False)


def occluder(kind: str, rng: np.random.Generator,
             style: tuple[str, str | None]) -> list[tuple[trimesh.Trimesh, dict, bool]]:
    """One occluder assembly of ``kind`` (:data:`OCCLUDERS`) in the local frame (x right, y away
    from the camera, z up; farthest vertex at distance 1) in the :func:`occluder_style` ``style``:
    [(mesh, BSDF dict, smooth normals)]."""
    parts: list[tuple[trimesh.Trimesh, str, bool]] = []  # (mesh, texture group, smooth)
    if kind == "box":
        parts.append((_box([0, 0, 0], rng.uniform(0.4, 1.0, 3), rng.uniform(-0.7, 0.7)), "a", False))
    elif kind == "poles":
        n = int(rng.integers(1, 4))
        r = rng.uniform(0.05, 0.15) * (1.6 if n == 1 else 1.0)
        for x in (np.arange(n) - (n - 1) / 2) * rng.uniform(0.3, 0.6):
            parts.append((trimesh.creation.cylinder(r, 2.0, sections=24).apply_translation([x, 0, 0]), "a", False))
    elif kind == "sphere":
        m = trimesh.creation.icosphere(3, 1.0)
        m.apply_scale(rng.uniform(0.6, 1.0, 3))
        parts.append((m, "a", True))
    elif kind == "slab":
        m = _box([0, 0, 0], [rng.uniform(1.0, 1.8), rng.uniform(0.05, 0.15), rng.uniform(0.6, 1.2)])
        m.apply_transform(trimesh.transformations.euler_matrix(rng.uniform(-0.3, 0.3), 0, rng.uniform(-0.4, 0.4)))
        parts.append((m, "a", False))
    elif kind == "fence":
        n, width = int(rng.integers(4, 9)), rng.uniform(1.2, 2.0)
        pitch = width / n
        slat = pitch * rng.uniform(0.55, 0.85)
        for i in range(n):
            x = -width / 2 + (i + 0.5) * pitch
            parts.append((_box([x, 0, 0], [slat, 0.04, 1.0]), "a", False))
        for zr in (-0.3, 0.3):
            parts.append((_box([0, 0.04, zr], [width, 0.04, 0.08]), "b", False))
    elif kind == "log":
        m = trimesh.creation.cylinder(rng.uniform(0.15, 0.35), 2.0, sections=24)
        m.apply_transform(trimesh.transformations.euler_matrix(0, np.pi / 2, rng.uniform(-0.5, 0.5)))
        parts.append((m, "a", False))
    elif kind == "blob":
        for i in range(int(rng.integers(1, 3))):
            m = blob(int(rng.integers(BLOBS))).copy()
            m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
            m.apply_scale(1.0 / float(m.extents.max()))
            m.apply_translation([i * rng.uniform(0.4, 0.7), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)])
            parts.append((m, "a", True))
    else:
        raise ValueError(f"kind: expected one of {OCCLUDERS}, got {kind!r}")
    meshes = _normalised([m for m, _, _ in parts])
    bsdf, texture = style
    looks = {g: material("occluder", rng, None if texture is None else
                         pattern(texture, rng, rng.uniform(2, 8), upright=kind not in ("sphere", "blob")), bsdf)
             for g in ("a", "b")}
    return [(m, looks[g], smooth) for m, (_, g, smooth) in zip(meshes, parts)]


def occluder_style(rng: np.random.Generator) -> tuple[str, str | None]:
    """The (BSDF plugin type, pattern or None) that every occluder of an image is made of: the
    colours and parameters vary per occluder, the shading routines (and so the kernel) do not."""
    return str(rng.choice(BSDFS["occluder"])), (str(rng.choice(PATTERNS)) if rng.random() < 0.7 else None)
