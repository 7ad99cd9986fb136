"""Photo-realistic image synthesis of a CAD model with Mitsuba 3's stock path tracer.

The scene: the model's parts grouped by material role, each a principled BSDF (random colours,
image textures on the body, dark glossy glass, metal, rubber), lit by an environment map made
from a real photo plus a rectangular area light (soft shadows on the object); the film is RGBA
with a box filter and directly visible emitters hidden, so that alpha is the pixel coverage used
for compositing. The amodal mask is a ray cast of the scene through the pixel centres
(:func:`ray_cast_mask`), the renderers' G-buffer convention. The object is composited over a
background with a planar contact shadow (ntdm.data.silhouette.planar_shadow) from the area
light's direction.

Cost: every image is a new scene, so Dr.Jit compiles its path-tracing kernel anew (the
principled BSDF specialises on its values, so even opaque parameters change the kernel), which
takes longer than rendering the image at the demo's size.

The sensor (:func:`sensor_dict`) reproduces :meth:`ntdm.camera.Camera.project` exactly: Mitsuba's
camera space has +x left, +y up and looks down +z, ours +x right, +y up, looking down -z, so
``to_world = [R^T diag(-1, 1, -1) | C]``; the horizontal field of view is
``2 atan(W / (2 focal))`` and the principal point offset is ``((W/2 - px) / W, (H/2 - py) / H)``
(Mitsuba measures it in film fractions, positive towards -col and -row).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ntdm.camera import Camera
from ntdm.data.cad import ROLES, CadModel
from ntdm.data.photos import photo, procedural_texture, random_crop
from ntdm.data.silhouette import planar_shadow
from ntdm.io import to_list, to_numpy
from ntdm.variant import mitsuba


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def sensor_dict(camera: Camera, spp: int = 16) -> dict:
    """A Mitsuba ``perspective`` sensor whose projection equals ``camera.project`` (batch shape []);
    ``spp`` random samples per pixel, box filtered."""
    if camera.batch_shape != torch.Size([]):
        raise ValueError(f"camera: expected batch shape [], got {tuple(camera.batch_shape)}")
    mi = mitsuba()
    cam = camera.detach()
    R = to_numpy(cam.rotation().double())
    C = to_numpy(cam.center().double())
    M = np.eye(4)
    M[:3, :3] = R.T @ np.diag([-1.0, 1.0, -1.0])
    M[:3, 3] = C
    W, H = cam.width, cam.height
    px, py = (float(v) for v in cam.principal)
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(W / (2.0 * cam.focal))),
        "principal_point_offset_x": (W / 2.0 - px) / W,
        "principal_point_offset_y": (H / 2.0 - py) / H,
        "near_clip": 0.01,
        "far_clip": 1000.0,
        "to_world": mi.ScalarTransform4f(to_list(M)),
        "film": {"type": "hdrfilm", "width": W, "height": H, "pixel_format": "rgba",
                 "rfilter": {"type": "box"}, "component_format": "float32"},
        "sampler": {"type": "independent", "sample_count": int(spp)},
    }


@dataclass
class Look:
    """Everything random about an image's appearance (materials, lighting); drawn by :func:`draw_look`."""

    body_rgb: np.ndarray  # [3] linear base colour of the body
    body_texture: np.ndarray | None  # HxWx3 uint8 texture on the body, or None for plain paint
    roughness: float
    metallic: float
    env: np.ndarray  # HxWx3 uint8 photo used as the environment map
    env_scale: float
    env_rotation: float  # degrees about z
    light_dir: np.ndarray  # [3] unit direction from the object to the area light
    light_power: float


def draw_look(rng: np.random.Generator, novel_materials: bool = False, view_dir=None) -> Look:
    """Random appearance. ``novel_materials`` (OOD "texture"): procedural stripes/checkers and
    metallic paints that the training looks never use (they use plain paint and photo/noise textures).
    ``view_dir`` (object to camera): the area light is kept >= 25 degrees off the viewing line,
    so that it never appears in (or right behind) the frame."""
    hsv = np.array([rng.uniform(0, 360), rng.uniform(0.2, 0.9), rng.uniform(0.25, 0.95)], np.float32)
    import cv2

    rgb = cv2.cvtColor(hsv[None, None], cv2.COLOR_HSV2RGB)[0, 0]
    tex = None
    if novel_materials:
        tex = procedural_texture(128, 128, rng, str(rng.choice(["stripes", "checker"])))
        metallic, rough = rng.uniform(0.6, 1.0), rng.uniform(0.05, 0.25)
    else:
        if rng.random() < 0.35:
            tex = (procedural_texture(128, 128, rng, "noise") if rng.random() < 0.5
                   else random_crop(photo(str(rng.choice(["brick", "gravel", "coffee", "chelsea"]))), 128, 128, rng))
        metallic, rough = rng.uniform(0.0, 0.3), rng.uniform(0.25, 0.8)
    v = None if view_dir is None else np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    while True:
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(np.radians(25), np.radians(75))
        light_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if v is None or abs(float(light_dir @ v)) < np.cos(np.radians(25)):
            break
    env = photo(str(rng.choice(["astronaut", "coffee", "rocket", "china", "grace_hopper", "chelsea"])))
    return Look(body_rgb=srgb_to_linear(rgb.astype(np.float64)), body_texture=tex, roughness=float(rough),
                metallic=float(metallic), env=env, env_scale=float(rng.uniform(0.6, 1.4)),
                env_rotation=float(rng.uniform(0, 360)), light_dir=light_dir,
                light_power=float(rng.uniform(2.0, 6.0)))


def _role_bsdf(role: str, look: Look, rng: np.random.Generator) -> dict:
    mi = mitsuba()
    if role == "body":
        if look.body_texture is not None:
            base = {"type": "bitmap", "bitmap": mi.Bitmap(look.body_texture), "raw": False}
        else:
            base = {"type": "rgb", "value": to_list(look.body_rgb)}
        return {"type": "principled", "base_color": base, "roughness": look.roughness,
                "metallic": look.metallic, "specular": 0.5, "clearcoat": float(rng.uniform(0, 0.5))}
    if role == "trim":
        g = float(rng.uniform(0.01, 0.05))
        return {"type": "principled", "base_color": {"type": "rgb", "value": [g, g, g]},
                "roughness": float(rng.uniform(0.5, 0.9))}
    if role == "glass":
        g = rng.uniform(0.01, 0.06, 3)
        return {"type": "principled", "base_color": {"type": "rgb", "value": to_list(g)},
                "roughness": float(rng.uniform(0.03, 0.15)), "specular": 1.0}
    if role == "metal":
        g = float(rng.uniform(0.3, 0.8))
        return {"type": "principled", "base_color": {"type": "rgb", "value": [g, g, g * 0.97]},
                "metallic": 1.0, "roughness": float(rng.uniform(0.15, 0.45))}
    raise ValueError(f"role: expected one of {ROLES}, got {role!r}")


def _mesh(name: str, meshes: list, bsdf: dict):
    """One Mitsuba mesh from trimesh parts, with cylindrical uv (u around z, v along z)."""
    mi = mitsuba()
    verts, faces, off = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices, np.float32))
        faces.append(np.asarray(m.faces, np.uint32) + off)
        off += len(m.vertices)
    V, F = np.concatenate(verts), np.concatenate(faces)
    uv = np.stack([np.arctan2(V[:, 1], V[:, 0]) / (2 * np.pi) + 0.5, V[:, 2] + 0.5], -1).astype(np.float32)
    mesh = mi.Mesh(name, len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=True,
                   props=mi.Properties())
    params = mi.traverse(mesh)
    params["vertex_positions"] = V.ravel()
    params["faces"] = F.ravel()
    params["vertex_texcoords"] = uv.ravel()
    params.update()
    mesh.set_bsdf(mi.load_dict(bsdf))
    return mesh


def scene_dict(model: CadModel, camera: Camera, look: Look, rng: np.random.Generator, spp: int = 16) -> dict:
    """The Mitsuba scene description of one image (object, lights, sensor, path tracer)."""
    mi = mitsuba()
    scene = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 5, "hide_emitters": True},
        "sensor": sensor_dict(camera, spp),
        "env": {"type": "envmap",
                "bitmap": mi.Bitmap(srgb_to_linear(look.env.astype(np.float32) / 255.0).astype(np.float32)),
                "scale": look.env_scale,
                # Mitsuba's envmap is y-up; our world is z-up
                "to_world": mi.ScalarTransform4f().rotate([0, 0, 1], look.env_rotation).rotate([1, 0, 0], 90)},
    }
    d = look.light_dir * 4.0
    scene["light"] = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().look_at(origin=to_list(d), target=[0, 0, 0], up=[0, 0, 1]).scale([0.8, 0.8, 1]),
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [look.light_power * 4.0] * 3}},
    }
    for role in ROLES:
        parts = [m for m, r in model.parts if r == role]
        if parts:
            scene[f"part_{role}"] = _mesh(f"part_{role}", parts, _role_bsdf(role, look, rng))
    return scene


def ray_cast_mask(scene, camera: Camera) -> np.ndarray:
    """Amodal mask [H, W] bool: the ray through each pixel centre (Camera.ray_directions) hits a
    non-emitting shape of ``scene``. A plain intersection kernel, so it compiles in milliseconds."""
    mi = mitsuba()
    cam = camera.detach()
    d = to_numpy(cam.ray_directions().double()).reshape(-1, 3)
    o = np.broadcast_to(to_numpy(cam.center().double()), d.shape)
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(np.ascontiguousarray(o[:, k])) for k in range(3))),
                   mi.Vector3f(*(mi.Float(np.ascontiguousarray(d[:, k])) for k in range(3))))
    si = scene.ray_intersect(ray)
    hit = si.is_valid() & ~si.shape.is_emitter()
    return np.array(hit, dtype=bool).reshape(cam.height, cam.width)


def render_object(model: CadModel, camera: Camera, look: Look, rng: np.random.Generator,
                  spp: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path-trace the object alone.

    Returns (linear premultiplied RGB [H, W, 3] float32, alpha coverage [H, W] float32 (box
    filter), amodal mask [H, W] bool from :func:`ray_cast_mask`).
    """
    mi = mitsuba()
    scene = mi.load_dict(scene_dict(model, camera, look, rng, spp))
    img = np.array(mi.render(scene, seed=int(seed) % (2 ** 31)), dtype=np.float32)
    return img[..., :3], img[..., 3], ray_cast_mask(scene, camera)


def composite(rgb_premul: np.ndarray, alpha: np.ndarray, background: np.ndarray,
              shadow: np.ndarray | None = None, shadow_strength: float = 0.5) -> np.ndarray:
    """Object over a uint8 background (sRGB) with an optional soft shadow mask -> HxWx3 uint8."""
    import cv2

    bg = background.astype(np.float32) / 255.0
    if shadow is not None and shadow.any():
        soft = cv2.GaussianBlur(shadow.astype(np.float32), (0, 0), sigmaX=max(1.0, 0.012 * bg.shape[1]))
        bg = bg * (1.0 - shadow_strength * soft[..., None])
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    colour = np.where(a > 1e-4, rgb_premul / np.maximum(a, 1e-4), 0.0)
    out = a * linear_to_srgb(colour) + (1.0 - a) * bg
    return (np.clip(out, 0, 1) * 255.0 + 0.5).astype(np.uint8)


def synthesize(model: CadModel, camera: Camera, background: np.ndarray, look: Look,
               rng: np.random.Generator, spp: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One photo-realistic image: (HxWx3 uint8 RGB, amodal mask HxW bool, ray cast at pixel centres)."""
    rgb, alpha, hit = render_object(model, camera, look, rng, spp, seed)
    shadow = planar_shadow(model.mesh.vertices, model.mesh.faces, camera, look.light_dir)
    image = composite(rgb, alpha, background, shadow, float(rng.uniform(0.3, 0.6)))
    return image, hit
