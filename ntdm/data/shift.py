"""The domain-shift image pipeline: a second, independent renderer of the benchmark's images.

The ``shift`` and ``shiftval`` splits (ntdm.data.generate) come from here; the training images
from ntdm.data.synth (+ photos, occluders). The two share the CAD models, the camera convention
(the ``perspective`` sensor of :func:`ntdm.data.synth.sensor_dict`, ``hdrfilm``) and the
annotation format, and nothing else:

=============  =====================================  ==============================================
               training (ntdm.data.synth)             shift (this module)
=============  =====================================  ==============================================
integrator     ``path``, max depth 5                  ``direct`` (one light sample per sample)
sampler        ``independent``, box filter            ``stratified`` / ``multijitter``, ``gaussian``
                                                      / ``tent`` filter, :data:`SPP` samples
materials      ``principled`` per role, photo /       ``diffuse``, ``plastic``, ``roughplastic``,
               noise textures (``bitmap``)            ``roughconductor``, ``roughdielectric``,
                                                      ``dielectric`` with the Dr.Jit patterns of
                                                      ntdm.data.shift_textures
lights         photo ``envmap`` + ``rectangle`` area  ``directional`` sun, ``spot`` / ``point``
                                                      lamps, ``constant`` procedural sky; colour
                                                      temperatures
background     photo / noise composited behind,       3D: textured ground plane, back wall or
               a 2D planar shadow                     buildings, sky; real shadows; sometimes
                                                      no ground (object in the sky)
occluders      2D patches pasted on (photos, noise,   3D solids in the scene (ntdm.data.shift_assets
               stripes, checker, brick/grass/gravel)  .OCCLUDERS, pybullet blobs), lit and shadowing
camera         clamp + sRGB curve                     white balance, exposure metering, defocus,
                                                      vignetting, Poisson-Gaussian noise, filmic
                                                      tone curve, gamma
=============  =====================================  ==============================================

Occluders are 3D assemblies placed between the camera and the object and sized by bisection
on cheap ray casts so that each level's covered fraction lies near the middle of its band
(ntdm.data.shift_placement). Each level is its own render of one scene (same lights, view and
materials) in which the other levels' occluders are shrunk to nothing, so that one compiled
kernel renders all levels; L0 is always rendered, since its metering sets the exposure of all.
The appearance comes from the job's generator, occluders and sensor noise from child generators
of the seed, so a level's image does not depend on which other levels were asked for.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ntdm.camera import Camera
from ntdm.data import shift_assets as assets
from ntdm.data.cad import ROLES, CadModel
from ntdm.data.dataset import LEVELS
from ntdm.data.occluders import BANDS
from ntdm.data.shift_placement import (
    STREAM,
    ObjectView,
    Placement,
    cast,
    mi_mesh,
    place_with_retries,
    shape_id,
    view_frame,
)
from ntdm.io import to_numpy
from ntdm.variant import mitsuba

mi = mitsuba()
import ntdm.data.shift_textures  # noqa: E402, F401  (registers the shift_* texture plugins)

SPP = 16
# Light samples only: BSDF samples (for MIS with the sky) doubled the kernel and its compile time
# (5.7k -> 2.8k and 14k -> 5.2k operations on two scenes); smooth glass renders dark without them
INTEGRATOR = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
SAMPLERS = ("stratified", "multijitter")
FILTERS = ("gaussian", "tent")
TONE_CURVES = ("hable", "aces", "reinhard")
MIN_AREA = 20  # pixels an object needs to be occluded


# ---- Appearance ----

@dataclass
class CameraFx:
    """The camera's own post-process, drawn per image (:meth:`develop`)."""

    white_balance: np.ndarray  # [3] gains on linear RGB
    key: float  # the exposure maps the metered log-average luminance to this
    blur: float  # defocus, Gaussian sigma in pixels
    vignette: float  # light fall-off at the corners (0 none)
    full_well: float  # electrons at white: Poisson shot noise
    read_noise: float  # Gaussian read noise, fraction of white
    curve: str  # one of TONE_CURVES
    gamma: float

    def exposure(self, linear: np.ndarray, amodal: np.ndarray) -> float:
        """A centre-weighted metering on the L0 render: a quarter the frame's log-average
        luminance, three quarters the object's."""
        lum = np.log(1e-3 + linear @ np.array([0.2126, 0.7152, 0.0722], np.float32))
        metered = 0.25 * float(lum.mean()) + 0.75 * float(lum[amodal].mean() if amodal.any() else lum.mean())
        return self.key / math.exp(metered)

    def develop(self, linear: np.ndarray, exposure: float, rng: np.random.Generator) -> np.ndarray:
        """Linear radiance [H, W, 3] -> HxWx3 uint8: white balance, exposure, defocus, vignetting,
        sensor noise, tone curve and gamma."""
        H, W, _ = linear.shape
        x = np.maximum(linear, 0.0) * (self.white_balance * exposure)[None, None].astype(np.float32)
        if self.blur > 0.05:
            x = cv2.GaussianBlur(x, (0, 0), sigmaX=self.blur)
        rows, cols = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((rows + 0.5 - H / 2) ** 2 + (cols + 0.5 - W / 2) ** 2) / ((H / 2) ** 2 + (W / 2) ** 2)
        x = x * ((1.0 - self.vignette * r2) ** 2)[..., None]
        x = rng.poisson(np.clip(x, 0.0, 8.0) * self.full_well) / self.full_well
        x = x + rng.normal(0.0, self.read_noise, x.shape)
        x = np.maximum(x, 0.0)
        if self.curve == "hable":
            def f(v):
                return (v * (0.15 * v + 0.05) + 0.004) / (v * (0.15 * v + 0.5) + 0.06) - 0.0667
            y = f(2.0 * x) / f(11.2)
        elif self.curve == "aces":
            y = x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)
        else:
            y = x * (1.0 + x / 4.0) / (1.0 + x)  # extended Reinhard, white at 2
        y = np.clip(y, 0.0, 1.0) ** (1.0 / self.gamma)
        return (y * 255.0 + 0.5).astype(np.uint8)


@dataclass
class ShiftLook:
    """Everything random about a shift image's appearance; drawn by :func:`draw_look`."""

    materials: dict  # role -> BSDF dict
    lighting: str  # one of shift_assets.LIGHTINGS
    emitters: dict  # name -> emitter dict
    backdrop: str  # one of shift_assets.BACKDROPS
    ground: str | None  # one of shift_assets.GROUNDS, None without a ground plane
    scenery: list  # [(trimesh, BSDF dict)]: ground, wall, buildings
    occluder_style: tuple  # (BSDF type, pattern or None) of every occluder (shift_assets.occluder_style)
    sampler: dict  # {"type": one of SAMPLERS}; the sample count is the render's spp
    rfilter: dict
    fx: CameraFx


def draw_look(model: CadModel, camera: Camera, rng: np.random.Generator) -> ShiftLook:
    """Random materials per part role, lights, backdrop, sampler and camera post-process."""
    C = to_numpy(camera.center().double())
    lighting = str(rng.choice(assets.LIGHTINGS))
    emitters = assets.lights(lighting, rng, C)
    materials = {}
    for role in ROLES:
        tex, kind = None, None
        if role == "body" and rng.random() < 0.55:
            kinds = [p for p in assets.PATTERNS if p != "windows"]
            tex = assets.pattern(str(rng.choice(kinds)), rng, rng.uniform(3, 12), upright=rng.random() < 0.5)
        if role == "body" and lighting in ("studio", "night"):  # a metal body would mirror the dark
            kind = str(rng.choice([k for k in assets.BSDFS["body"] if k != "roughconductor"]))
        materials[role] = assets.material(role, rng, tex, kind)
    z = float(model.mesh.bounds[0][2]) - 1e-3  # just under the object: the ground never hides it
    above = C[2] > z + 0.05
    backdrop = str(rng.choice(assets.BACKDROPS if above else ("sky", "studio")))
    scenery, ground = [], None
    if above and backdrop != "sky":
        mesh, bsdf, ground = assets.ground(rng, z)
        scenery.append((mesh, bsdf))
    forward, right, _ = view_frame(camera)
    radius = float(np.linalg.norm(model.mesh.vertices, axis=1).max())
    scenery += assets.backdrop(backdrop, rng, z, forward, right, radius + 0.3)
    sampler = {"type": str(rng.choice(SAMPLERS))}
    f = str(rng.choice(FILTERS))
    rfilter = {"type": f, **({"stddev": float(rng.uniform(0.35, 0.6))} if f == "gaussian"
                             else {"radius": float(rng.uniform(0.7, 1.2))})}
    fx = CameraFx(white_balance=np.array([rng.uniform(0.85, 1.15), 1.0, rng.uniform(0.85, 1.15)]),
                  key=float(rng.uniform(0.12, 0.25)), blur=float(rng.uniform(0.0, 0.9)) * camera.width / 240,
                  vignette=float(rng.uniform(0.05, 0.45)),
                  full_well=float(np.exp(rng.uniform(np.log(300), np.log(4000)))),
                  read_noise=float(rng.uniform(0.001, 0.01)), curve=str(rng.choice(TONE_CURVES)),
                  gamma=float(rng.uniform(2.0, 2.4)))
    return ShiftLook(materials, lighting, emitters, backdrop, ground, scenery, assets.occluder_style(rng), sampler,
                     rfilter, fx)


# ---- The scene and its levels ----

def scene_dict(model: CadModel, camera: Camera, look: ShiftLook, placements: list[Placement] = (),
               spp: int = SPP) -> dict:
    """The Mitsuba scene of one shift image with every placement's occluders (their vertices as
    placed; :class:`LevelScene` shrinks them)."""
    from ntdm.data.synth import sensor_dict  # the camera convention of the annotations

    sensor = sensor_dict(camera, spp)
    sensor["sampler"] = dict(look.sampler, sample_count=int(spp))
    sensor["film"] = dict(sensor["film"], pixel_format="rgb", rfilter=look.rfilter)
    scene = {"type": "scene", "integrator": dict(INTEGRATOR), "sensor": sensor, **look.emitters}
    for role in ROLES:
        parts = [m for m, r in model.parts if r == role]
        if parts:
            scene[f"part_{role}"] = mi_mesh(f"part_{role}", parts, look.materials[role])
    for i, (mesh, bsdf) in enumerate(look.scenery):
        scene[f"scenery{i}"] = mi_mesh(f"scenery{i}", [mesh], bsdf)
    for p in placements:
        for i, (mesh, bsdf, smooth) in enumerate(p.parts):
            scene[f"occ_{p.level}_{i}"] = mi_mesh(f"occ_{p.level}_{i}", [mesh], bsdf, smooth)
    return scene


class LevelScene:
    """One loaded scene whose occluders are switched per level by moving their vertices (all of a
    hidden assembly's vertices 1e-6 of the way from the origin, inside the object), so that every
    level reuses the kernel the first render compiled."""

    def __init__(self, model: CadModel, view: ObjectView, look: ShiftLook, placements: list[Placement], spp: int = SPP):
        self.view = view
        self.scene = mi.load_dict(scene_dict(model, view.camera, look, placements, spp))
        self.params = mi.traverse(self.scene)
        self.placements = {p.level: p for p in placements}
        shapes = {s.id(): s for s in self.scene.shapes()}
        self.object_ids = {shape_id(s) for k, s in shapes.items() if k.startswith("part_")}
        self.occluder_ids = {p.level: {shape_id(shapes[f"occ_{p.level}_{i}"]) for i in range(len(p.parts))}
                             for p in placements}
        self.level = ""
        self.show(None)

    def show(self, level: str | None) -> None:
        """Occluders of ``level`` in place, every other level's shrunk (None: none shown)."""
        if level == self.level:
            return
        for p in self.placements.values():
            for i, (mesh, _, _) in enumerate(p.parts):
                v = np.asarray(mesh.vertices, np.float32) * (1.0 if p.level == level else 1e-6)
                self.params[f"occ_{p.level}_{i}.vertex_positions"] = v.ravel()
        self.params.update()
        self.level = level

    def labels(self) -> np.ndarray:
        """First hit per pixel centre [H, W] int8: 0 nothing or scenery, 1 the object, 2 an occluder."""
        _, ids = cast(self.scene, self.view.centre, self.view.directions)
        out = np.isin(ids, list(self.object_ids)).astype(np.int8)
        out[np.isin(ids, list(self.occluder_ids.get(self.level, ())))] = 2
        return out.reshape(self.view.camera.height, self.view.camera.width)

    def render(self, seed: int) -> np.ndarray:
        """Linear RGB [H, W, 3] float32 of the current level."""
        return np.array(mi.render(self.scene, seed=int(seed) % (2 ** 31)), dtype=np.float32)[..., :3]


def render_levels(model: CadModel, camera: Camera, subsets, rng: np.random.Generator, seed: int,
                  spp: int = SPP) -> tuple[np.ndarray, dict]:
    """The shift pipeline for one view: (amodal mask [H, W] bool, ray cast of the object alone at
    the pixel centres; {subset: (image HxWx3 uint8 RGB, occluder mask [H, W] bool or None for
    L0, covered fraction)}) for ``subsets`` among "L0".."L3". The appearance comes from ``rng``,
    the occluders and the noise from child generators of ``seed``, so a level does not depend
    on which other levels are asked for."""
    bad = [s for s in subsets if s not in LEVELS]
    if bad:
        raise ValueError(f"subsets: expected levels among {list(LEVELS)}, got {list(subsets)}")
    look = draw_look(model, camera, rng)
    view = ObjectView.of(model, camera)
    amodal = view.amodal
    wanted = [lv for lv in LEVELS if lv in subsets]
    occluded = [lv for lv in wanted if lv in BANDS]
    if occluded and amodal.sum() < MIN_AREA:
        raise RuntimeError(f"shift: the object covers only {int(amodal.sum())} pixels, too few to occlude")
    placements = [place_with_retries(view, lv, seed, look.occluder_style) for lv in occluded]
    scene = LevelScene(model, view, look, placements, spp)
    clean = scene.render(seed)
    exposure = look.fx.exposure(clean, amodal)
    levels = {}
    for lv in wanted:
        noise = np.random.default_rng([int(seed), LEVELS.index(lv), STREAM + 1])
        if lv not in BANDS:
            levels[lv] = (look.fx.develop(clean, exposure, noise), None, 0.0)
            continue
        scene.show(lv)
        occ = scene.labels() == 2
        ratio = float((occ & amodal).sum() / amodal.sum())
        lo, hi = BANDS[lv]
        if not lo <= ratio <= hi:
            raise RuntimeError(f"shift: the rendered {lv} occluder covers {ratio:.3f}, outside {BANDS[lv]}")
        linear = scene.render(int(seed) + 7919 * LEVELS.index(lv))
        levels[lv] = (look.fx.develop(linear, exposure, noise), occ, ratio)
    return amodal, levels
