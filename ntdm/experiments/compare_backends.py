"""The backend comparison: forward agreement, gradient fidelity and speed, Mitsuba vs raster.

``compare_backends(out, seed)`` renders the same scenes with both backends and writes
``out/comparison.json``, ``out/comparison.md`` and plots (``grad_errors.png``, ``sigma_sweep.png``,
``speed.png``). Finished scenes are kept in ``out/scenes/*.json``, so a rerun with the same settings
and code resumes (ntdm.fingerprint; other settings stop, ``overwrite=True`` recomputes).

Scenes: three meshes (a sphere, a deformed sphere, a procedural CAD car from ntdm.data.cad) x
poses x two textures (smooth random unit features, and a constant one), rendered at 80 x 100
pixels with the stride-8 camera (focal 375, distance 5). The loss is the similarity loss
``1 - mean(score)`` in mode "plain" (see LOSS_MODE) against a feature map rendered at a nearby pose.

Parameters: pose (azimuth, elevation, theta, distance), a uniform scale and three smooth radial
vertex bumps, each in "pixel units" (one unit moves the object's rim by about one pixel), so that
gradient vectors are comparable across parameters and cosines mean something. The scenes come
from ntdm.experiments.scenes, the differences from ntdm.experiments.finite_diff, the markdown and
plots from ntdm.experiments.report.

Gradient references are central differences with a step of half a unit:

- each backend's own reference: the raster backend's *hard* forward at 8 x 8 samples per pixel
  (the box-filtered image its soft silhouette approximates), and the Mitsuba forward at high spp
  with common random numbers;
- the Mitsuba FD reference, the unbiased one (an estimate of the derivative of the true pixel
  average), against which both backends are also scored.

The Mitsuba gradient is the mean of a few independent default-settings estimates (noise falls as
1/sqrt(n)); the raster gradient is deterministic.

Bias and variance of the soft rasterizer as sigma varies: for sub-pixel shifts of the principal
point (which change which pixel centres fall near the rim, not the scene), the error of the soft
gradient against the hard-FD reference of the same shift splits into the mean over shifts
(bias: what sigma does to every image) and the spread around it (variance: pixel-grid aliasing).
"""
from __future__ import annotations

import json
import os
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from ntdm.camera import Camera
from ntdm.experiments.finite_diff import GradCheck, central_difference, check_gradient, vector_agreement
from ntdm.experiments.report import markdown_report, plot_report
from ntdm.experiments.scenes import Mesh, cad_car, constant_texture, deformed_sphere, smooth_texture, unit
from ntdm.io import to_list, write_text
from ntdm.renderer import make_renderer
from ntdm.settings import NON_NEGATIVE_INT, POSITIVE_INT, POSITIVE_NUMBER, Check, Settings, setting
from ntdm.template import icosphere

SETTINGS = Check(lambda v: isinstance(v, dict), "a dict of the backend's settings fields")
SIGMAS = Check(lambda v: isinstance(v, tuple) and len(v) > 0 and all(POSITIVE_NUMBER.ok(x) for x in v),
               "a non-empty tuple of positive numbers")

N_PARAMS = 8
PARAM_NAMES = ("azimuth", "elevation", "theta", "distance", "scale", "bump0", "bump1", "bump2")
FORMAT_VERSION = 1
# "plain" (f.F' on the object, f.beta off it) is linear in the rendered features, so its gradient
# is the renderers' own; "max" is flat wherever the object grows over pixels that prefer the
# background (its FD is then exactly 0) and mixes the max's kinks into the comparison.
LOSS_MODE = "plain"


@dataclass(frozen=True)
class CompareSettings(Settings):
    """What the comparison runs; the defaults are the backends' own (paper) defaults."""

    height: int = setting(80, POSITIVE_INT)
    width: int = setting(100, POSITIVE_INT)
    focal: float = setting(375.0, POSITIVE_NUMBER)  # 3000 / 8: the stride-8 feature camera
    distance: float = setting(5.0, POSITIVE_NUMBER)
    channels: int = setting(16, POSITIVE_INT)
    texture_size: int = setting(64, POSITIVE_INT)
    poses: int = setting(2, POSITIVE_INT)  # per mesh
    fd_step: float = setting(0.5, POSITIVE_NUMBER)  # pixel units
    raster_fd_supersample: int = setting(8, POSITIVE_INT)
    mitsuba_fd_spp: int = setting(256, POSITIVE_INT)
    mitsuba_forward_spp: int = setting(64, POSITIVE_INT)
    mitsuba_estimates: int = setting(4, POSITIVE_INT)
    raster: dict = setting(default_factory=dict, check=SETTINGS)  # RasterSettings overrides (default: the backend's)
    mitsuba: dict = setting(default_factory=dict, check=SETTINGS)  # MitsubaSettings overrides
    sigmas: tuple = setting((0.05, 0.1, 0.2, 0.5, 1.0, 2.0), SIGMAS)
    shifts: int = setting(4, NON_NEGATIVE_INT)  # sub-pixel principal-point shifts in the sigma sweep
    speed_reps: int = setting(7, POSITIVE_INT)
    speed_channels: int = setting(128, POSITIVE_INT)
    speed_texture_size: int = setting(256, POSITIVE_INT)


# ---- Scenes ----

@dataclass
class Scene:
    """One comparison scene: a mesh with its bump fields, texture and pose, and the pixel units."""

    name: str
    verts: Tensor  # [V, 3] at parameters 0
    faces: Tensor  # [F, 3]
    uv: Tensor  # [V, 3] template positions (polar uv)
    bumps: Tensor  # [3, V, 3] displacement fields, 1 at their peak
    texture: Tensor  # [b, q, q, C]
    background: Tensor  # [C]
    pose: tuple[float, float, float]  # azimuth, elevation, theta (radians)
    unit_angle: float  # radians per pixel unit (rotating by it moves the rim ~1 px)
    unit_scale: float  # relative scale change per pixel unit
    unit_distance: float  # object units of camera distance per pixel unit
    unit_length: float  # object units of vertex displacement per pixel unit (bumps)


def _meshes(seed: int) -> list[tuple[str, Mesh]]:
    """The three test meshes (longest extent ~1): a sphere, a deformed sphere and the CAD car."""
    t, f = icosphere(4)
    return [("sphere", Mesh(t, f, t * 0.4)), ("deformed", deformed_sphere(seed, 4, style="blobs")),
            ("car", cad_car(seed))]


def build_scenes(seed: int, st: CompareSettings) -> list[Scene]:
    """Meshes x ``st.poses`` poses x (textured, constant); textures and backgrounds drawn in order
    from one generator seeded by ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    poses = [(0.5, 0.25, 0.1), (2.3, 0.15, -0.15), (-1.3, 0.45, 0.25), (3.0, 0.05, 0.0)][: st.poses]
    scenes = []
    for mname, (tmpl, f, v) in _meshes(seed):
        extent = float((v.amax(0) - v.amin(0)).max())
        radius_px = st.focal * 0.5 * extent / st.distance  # rough rim radius in pixels
        normals = unit(tmpl)
        for k, pose in enumerate(poses):
            cam_dir = Camera.from_pose(*pose, st.distance, st.height, st.width, focal=st.focal).center() / st.distance
            facing = torch.argsort(unit(v) @ cam_dir, descending=True)
            peaks = v[facing[torch.tensor([0, len(v) // 20, len(v) // 8])]]
            d2 = ((v[None] - peaks[:, None]) ** 2).sum(-1)  # [3, V]
            bumps = torch.exp(-d2 / (0.04 * extent ** 2))[..., None] * normals[None]
            for tname in ("textured", "constant"):
                C, q = st.channels, st.texture_size
                tex = smooth_texture(gen, 7, q, C) if tname == "textured" else constant_texture(gen, 7, q, C)
                bg = unit(torch.randn(C, generator=gen))
                scenes.append(Scene(f"{mname}/{tname}/pose{k}", v, f, tmpl, bumps, tex, bg, pose,
                                    unit_angle=1.0 / radius_px, unit_scale=1.0 / radius_px,
                                    unit_distance=st.distance / radius_px, unit_length=st.distance / st.focal))
    return scenes


def scene_geometry(sc: Scene, p: Tensor, st: CompareSettings, principal: Tensor | None = None) -> tuple[Tensor, Camera]:
    """Vertices and camera at parameters p [8] (pixel units)."""
    a, e, t = sc.pose
    u = sc.unit_angle
    verts = sc.verts * (1.0 + p[4] * sc.unit_scale) + (p[5:8, None, None] * sc.bumps).sum(0) * sc.unit_length
    if principal is None:
        principal = torch.tensor([st.width / 2.0, st.height / 2.0], device=p.device)
    cam = Camera.from_pose(a + p[0] * u, e + p[1] * u, t + p[2] * u, st.distance + p[3] * sc.unit_distance,
                           st.height, st.width, focal=st.focal, principal=principal)
    return verts, cam


def target_features(sc: Scene, st: CompareSettings) -> Tensor:
    """The image feature map: the scene at a nearby pose (hard raster, 4x4 samples), unit per pixel."""
    r = make_renderer("raster", st.height, st.width, soft=False, supersample=4)
    p = torch.tensor([2.0, -1.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    verts, cam = scene_geometry(sc, p, st)
    with torch.no_grad():
        out = r.render(verts, sc.faces, sc.uv, sc.texture, cam, sc.background)
    return unit(out.features.permute(1, 2, 0)).permute(2, 0, 1).contiguous()


# ---- Gradients ----

def scene_loss(renderer, sc: Scene, fmap: Tensor, st: CompareSettings, p: Tensor,
               principal: Tensor | None = None) -> Tensor:
    """The similarity loss (mode LOSS_MODE) of scene ``sc`` at parameters ``p`` [8] (pixel units)."""
    verts, cam = scene_geometry(sc, p, st, principal)
    return renderer.similarity(verts, sc.faces, sc.uv, sc.texture, cam, fmap, sc.background, mode=LOSS_MODE).loss


def autograd_gradient(renderer, sc: Scene, fmap: Tensor, st: CompareSettings, principal: Tensor | None = None,
                      p: Tensor | None = None) -> Tensor:
    """``[8]`` float64: the renderer's gradient of the loss at ``p`` (default 0)."""
    p = (torch.zeros(N_PARAMS, device=sc.verts.device) if p is None else p).detach().clone().requires_grad_(True)
    (g,) = torch.autograd.grad(scene_loss(renderer, sc, fmap, st, p, principal), p)
    return g.double()


def loss_value(renderer, sc: Scene, fmap: Tensor, st: CompareSettings, p: Tensor,
               principal: Tensor | None = None) -> float:
    with torch.no_grad():
        return float(scene_loss(renderer, sc, fmap, st, p, principal))


def fd_gradient(renderer, sc: Scene, fmap: Tensor, st: CompareSettings, principal: Tensor | None = None) -> Tensor:
    """``[8]`` float64: central differences (step ``st.fd_step``) of the renderer's loss."""
    return central_difference(lambda p: loss_value(renderer, sc, fmap, st, p, principal), N_PARAMS, st.fd_step)


def own_check(grad_renderer, fd_renderer, sc: Scene, fmap: Tensor, st: CompareSettings,
              estimates: int = 1) -> GradCheck:
    """One backend's gradient (mean of ``estimates`` calls of ``grad_renderer``, whose noise is its
    own: Mitsuba draws a new seed per call) against central differences of ``fd_renderer``."""
    return check_gradient(lambda p, _: loss_value(fd_renderer, sc, fmap, st, p),
                          lambda p, _: autograd_gradient(grad_renderer, sc, fmap, st, p=p),
                          N_PARAMS, st.fd_step, grad_samples=estimates, names=PARAM_NAMES)


# ---- Forward ----

def forward_metrics(raster, mitsuba, sc: Scene, st: CompareSettings) -> dict:
    verts, cam = scene_geometry(sc, torch.zeros(N_PARAMS), st)
    with torch.no_grad():
        a = raster.render(verts, sc.faces, sc.uv, sc.texture, cam, sc.background)
        b = mitsuba.render(verts, sc.faces, sc.uv, sc.texture, cam, sc.background)
    ma, mb = a.mask > 0.5, b.mask > 0.5
    iou = float((ma & mb).sum()) / max(1, int((ma | mb).sum()))
    # The rim of the raster mask: pixels within one pixel (8-neighbourhood) of its boundary, where
    # a pixel-centre test and a coverage > 0.5 test may disagree; off it they must not.
    m = ma[None, None].float()
    rim = (F.max_pool2d(m, 3, 1, 1) != -F.max_pool2d(-m, 3, 1, 1))[0, 0]
    common = ma & mb
    diff = (a.features - b.features).norm(dim=0)[common]
    scale = b.features.norm(dim=0)[common].mean().clamp_min(1e-12)
    return {"mask_iou": iou, "mask_disagree_off_rim": int(((ma != mb) & ~rim).sum()),
            "feat_l2": float(diff.mean()), "feat_l2_rel": float(diff.mean() / scale),
            "gbuffer_face_agreement": float((a.face == b.face).float().mean())}


# ---- Files ----

OWNED = ("scenes", "sigma_sweep.json", "speed.json", "comparison.json", "comparison.md", "grad_errors.png",
         "sigma_sweep.png", "speed.png")


def compare_stage(out: Path, st: CompareSettings, seed: int):
    """The ntdm.fingerprint stage of a comparison folder: the settings, the seed and the torch
    threads (the speed measurement depends on them)."""
    from ntdm.fingerprint import Stage

    return Stage(out, "compare-backends", {"format_version": FORMAT_VERSION, "seed": seed, "settings": asdict(st),
                                           "threads": torch.get_num_threads()}, owned=OWNED)


# ---- The comparison ----

def _renderers(st: CompareSettings) -> dict:
    H, W = st.height, st.width
    return {
        "raster": make_renderer("raster", H, W, **st.raster),
        "raster_fd": make_renderer("raster", H, W, **{**st.raster, "soft": False, "supersample": st.raster_fd_supersample}),
        "mitsuba": make_renderer("mitsuba", H, W, **st.mitsuba),
        "mitsuba_fd": make_renderer("mitsuba", H, W, **{**st.mitsuba, "spp": st.mitsuba_fd_spp, "vary_seed": False}),
        "mitsuba_fwd": make_renderer("mitsuba", H, W, **{**st.mitsuba, "spp": st.mitsuba_forward_spp, "vary_seed": False}),
    }


def compare_scene(sc: Scene, st: CompareSettings, r: dict) -> dict:
    fmap = target_features(sc, st)
    fwd = forward_metrics(r["raster"], r["mitsuba_fwd"], sc, st)
    raster = own_check(r["raster"], r["raster_fd"], sc, fmap, st)
    mitsuba = own_check(r["mitsuba"], r["mitsuba_fd"], sc, fmap, st, st.mitsuba_estimates)
    g_r, fd_r, g_m, fd_m = raster.analytic, raster.fd, mitsuba.analytic, mitsuba.fd
    single = [vector_agreement(e, fd_m)["rel_err"] for e in mitsuba.analytic_samples]
    return {
        "name": sc.name, **fwd,
        "grad": {
            "mitsuba": {**vector_agreement(g_m, fd_m), "single_estimate_rel_err": statistics.median(single)},
            "raster": vector_agreement(g_r, fd_r),
        },
        "grad_vs_mitsuba_fd": {"mitsuba": vector_agreement(g_m, fd_m), "raster": vector_agreement(g_r, fd_m),
                               "raster_hard_fd": vector_agreement(fd_r, fd_m)},
        "vectors": {"params": list(PARAM_NAMES), "raster": to_list(g_r), "raster_fd": to_list(fd_r),
                    "mitsuba": to_list(g_m), "mitsuba_fd": to_list(fd_m)},
    }


def sigma_sweep(sc: Scene, st: CompareSettings, seed: int) -> dict:
    """Bias and variance of the soft raster gradient against its hard-FD reference, per sigma."""
    fmap = target_features(sc, st)
    gen = torch.Generator().manual_seed(seed + 1)
    centre = torch.tensor([st.width / 2.0, st.height / 2.0])
    shifts = [centre + torch.rand(2, generator=gen) - 0.5 for _ in range(st.shifts)]
    hard = make_renderer("raster", st.height, st.width, **{**st.raster, "soft": False, "supersample": st.raster_fd_supersample})
    refs = [fd_gradient(hard, sc, fmap, st, s) for s in shifts]
    ref_norm = statistics.mean(float(x.norm()) for x in refs)
    rows = []
    for cull in (False, True):
        for sigma in st.sigmas:
            r = make_renderer("raster", st.height, st.width,
                              **{**st.raster, "sigma": float(sigma), "cull_backfaces": cull})
            errs = torch.stack([autograd_gradient(r, sc, fmap, st, s) - ref for s, ref in zip(shifts, refs)])
            mean = errs.mean(0)
            spread = (errs - mean).norm(dim=1).pow(2).mean().sqrt()
            cos = [vector_agreement(e + ref, ref)["cosine"] for e, ref in zip(errs, refs)]
            rows.append({"sigma": float(sigma), "cull_backfaces": cull, "bias": float(mean.norm()) / ref_norm,
                         "std": float(spread) / ref_norm, "cosine_median": statistics.median(cos)})
    return {"scene": sc.name, "shifts": st.shifts, "rows": rows}


def speed(st: CompareSettings, seed: int) -> dict:
    """Median forward and forward+backward of the similarity loss, both backends alternately.

    The 2562-vertex sphere at the comparison's image size, 7 bins, the speed texture size and
    channels; gradients w.r.t. the vertices. Warm-up calls (kernel compilation) are not timed.
    """
    H, W = st.height, st.width
    gen = torch.Generator().manual_seed(seed)
    t, f = icosphere(4)
    verts = t * 0.4
    C, q = st.speed_channels, st.speed_texture_size
    tex = unit(torch.randn(7, q, q, C, generator=gen))
    bg = unit(torch.randn(C, generator=gen))
    fmap = unit(torch.randn(C, H, W, generator=gen).permute(1, 2, 0)).permute(2, 0, 1).contiguous()
    cam = Camera.from_pose(0.5, 0.25, 0.1, st.distance, H, W, focal=st.focal)
    backends = {"raster": make_renderer("raster", H, W, **st.raster),
                "mitsuba": make_renderer("mitsuba", H, W, **st.mitsuba)}
    times = {k: {"fwd": [], "fwdbwd": []} for k in backends}

    def run(r, backward: bool) -> float:
        v = verts.clone().requires_grad_(backward)
        t0 = time.perf_counter()
        loss = r.similarity(v, f, t, tex, cam, fmap, bg).loss
        if backward:
            loss.backward()
        return (time.perf_counter() - t0) * 1e3

    for _ in range(2):  # warm-up: compile kernels (a second round catches lazily built ones)
        for r in backends.values():
            run(r, False), run(r, True)
    for _ in range(st.speed_reps):
        for name, r in backends.items():
            times[name]["fwd"].append(run(r, False))
            times[name]["fwdbwd"].append(run(r, True))
    med = {k: {m: statistics.median(v) for m, v in d.items()} for k, d in times.items()}
    return {
        "mitsuba_fwd_ms": med["mitsuba"]["fwd"], "mitsuba_fwdbwd_ms": med["mitsuba"]["fwdbwd"],
        "raster_fwd_ms": med["raster"]["fwd"], "raster_fwdbwd_ms": med["raster"]["fwdbwd"],
        "ratio_raster_over_mitsuba": med["raster"]["fwdbwd"] / med["mitsuba"]["fwdbwd"],
        "ratio_fwd_raster_over_mitsuba": med["raster"]["fwd"] / med["mitsuba"]["fwd"],
        "setup": {"vertices": int(t.shape[0]), "faces": int(f.shape[0]), "height": H, "width": W,
                  "channels": C, "bins": 7, "texture_size": q, "reps": st.speed_reps,
                  "threads": torch.get_num_threads()},
    }


def compare_backends(out: str | os.PathLike, seed: int = 0, settings: CompareSettings | None = None,
                     progress: bool = True, overwrite: bool = False) -> dict:
    """Run the whole comparison into ``out``; returns the JSON dict. A folder of the same settings
    and code resumes (finished scenes, the sweep and the speed are kept), anything else raises
    ntdm.fingerprint.StaleOutputError; ``overwrite`` deletes the comparison's files first."""
    st = settings or CompareSettings()
    out = Path(out)
    stage = compare_stage(out, st, seed)
    stage.begin(overwrite)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    key = stage.fingerprint  # each cached file names the stage it belongs to
    torch.manual_seed(seed)
    r = _renderers(st)
    scenes = build_scenes(seed, st)
    results = []
    for sc in tqdm(scenes, desc="scenes", disable=not progress):
        path = out / "scenes" / (sc.name.replace("/", "_") + ".json")
        if path.exists():
            cached = json.loads(path.read_text())
            if cached.get("key") == key:
                results.append(cached["result"])
                continue
        res = compare_scene(sc, st, r)
        write_text(path, json.dumps({"key": key, "result": res}, indent=1))
        results.append(res)
    sweep_scene = next(s for s in scenes if s.name.startswith("deformed/textured"))
    sweep = _cached(out / "sigma_sweep.json", key, lambda: sigma_sweep(sweep_scene, st, seed))
    spd = _cached(out / "speed.json", key, lambda: speed(st, seed))
    report = {"format_version": FORMAT_VERSION, "seed": seed, "settings": asdict(st),
              "raster_settings": asdict(r["raster"].settings), "mitsuba_settings": asdict(r["mitsuba"].settings),
              "scenes": results, "sigma_sweep": sweep, "speed": spd}
    write_text(out / "comparison.json", json.dumps(report, indent=1))
    write_text(out / "comparison.md", markdown_report(report))
    plot_report(report, out)
    stage.complete()
    return report


def _cached(path: Path, key: dict, fn: Callable[[], dict]) -> dict:
    if path.exists():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["result"]
    res = fn()
    write_text(path, json.dumps({"key": key, "result": res}, indent=1))
    return res
