"""Vertex/pose gradients of a renderer against central finite differences, per parameter.

For each parameter theta (a rigid or scale motion of the object, a camera angle or distance, one
vertex moved along its normal) it compares the backend's autograd derivative of a scalar loss with
a central difference ``(L(+h) - L(-h)) / 2h``. Both sides are Monte-Carlo estimates: the gradient
is averaged over ``--grad-seeds`` independent renders (standard error reported), the difference
is taken with common random numbers at high ``--fd-spp`` over ``--fd-seeds`` seeds (``fd_se``).

Losses: ``features`` = sum(w * features) + sum(w_m * mask) with fixed random, spatially smooth
w around 1 (texture values around 1); ``similarity`` =
the NTDM reconstruction loss 1 - mean(max(f.F', f.beta)) against a fixed random feature map.

``run`` checks a list of parameters; ``ntdm gradcheck`` is its command line::

    ntdm gradcheck --backend mitsuba --json out.json
    JSON: {"backend": ..., "params": {NAME: {"grad", "fd", "fd_se", "rel_err", "grad_se"}},
           "max_rel_err": m, "config": {...}}

The difference and the node average are ntdm.experiments.finite_diff's; meshes, textures and the
smooth weight fields come from ntdm.experiments.scenes.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from ntdm.camera import Camera, rot_x, rot_z
from ntdm.device import resolve_device
from ntdm.experiments.finite_diff import check_gradient
from ntdm.experiments.scenes import constant_texture, ellipsoid, smooth_noise, smooth_texture
from ntdm.renderer import make_renderer
from ntdm.variant import select_variant_for_device

PARAMS = ("translate_x", "translate_y", "scale", "rot_x", "rot_y", "rot_z", "distance", "azimuth", "vertex_bump")


def rot_y(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*a.shape, 3, 3)


@dataclass
class Problem:
    """A fixed scene to differentiate: mesh, texture, camera, loss weights."""

    height: int = 32
    width: int = 40
    level: int = 3
    channels: int = 8
    bins: int = 7
    texture_size: int = 16
    textured: bool = True
    loss: str = "features"
    seed: int = 0

    def build(self) -> dict:
        g = torch.Generator().manual_seed(self.seed)
        template, faces, verts = ellipsoid(self.level, (0.55, 0.45, 0.35))
        # Texture values around 1 (1 + 0.5 x); smooth: bilinear-upsampled noise, so FD steps see a
        # differentiable field.
        if self.textured:
            tex = 1.0 + 0.5 * smooth_texture(g, self.bins, self.texture_size, self.channels, coarse=4, mode="bilinear",
                                             normalize=False)
        else:
            tex = 1.0 + 0.5 * constant_texture(g, self.bins, self.texture_size, self.channels, normalize=False)
        focal = 0.9 * self.width / (2 * 0.6 / 5.0)  # the object spans ~90 % of the width at distance 5
        cam = dict(azimuth=0.4, elevation=0.25, theta=0.1, distance=5.0)
        # Positive weights and texture values: the silhouette terms of all pixels add up coherently,
        # so that the derivative stands out of the Monte-Carlo noise of a few hundred samples.
        # Weights and image features vary smoothly across pixels: with independent values per
        # pixel the loss would wiggle at the pixel scale and a finite difference over a step of
        # ~0.6 px would measure a smoothed derivative, not the one at 0 (a bias of 5-100 %).
        def field(channels: int) -> torch.Tensor:
            return smooth_noise(g, (channels,), (5, 6), (self.height, self.width), mode="bicubic")

        w = 1.0 + 0.4 * field(self.channels)
        w_mask = 1.0 + 0.4 * field(1)[0]
        fmap = F.normalize(field(self.channels), dim=0)
        beta = F.normalize(torch.randn(self.channels, generator=g), dim=0)
        # The bumped vertex: the one facing the camera most obliquely at ~60 degrees, so that it
        # moves both interior shading and the silhouette little but measurably.
        C = Camera.from_pose(**cam, height=self.height, width=self.width, focal=focal).center()
        view = F.normalize(C - verts, dim=-1)
        cosang = (F.normalize(template, dim=-1) * view).sum(-1)
        bump = int((cosang - 0.5).abs().argmin())
        return dict(template=template, faces=faces, verts=verts, texture=tex, focal=focal, cam=cam, w=w,
                    w_mask=w_mask, fmap=fmap, beta=beta, bump=bump)


def displaced(p: dict, name: str, eps: torch.Tensor, H: int, W: int) -> tuple[torch.Tensor, Camera]:
    """Vertices and camera with parameter ``name`` moved by ``eps`` (differentiable in eps)."""
    v, cam = p["verts"], dict(p["cam"])
    zero = eps * 0
    if name == "translate_x":
        v = v + torch.stack([eps, zero, zero])
    elif name == "translate_y":
        v = v + torch.stack([zero, eps, zero])
    elif name == "scale":
        v = v * (1 + eps)
    elif name in ("rot_x", "rot_y", "rot_z"):
        R = {"rot_x": rot_x, "rot_y": rot_y, "rot_z": rot_z}[name](eps)
        v = v @ R.transpose(-1, -2)
    elif name == "distance":
        cam["distance"] = cam["distance"] + eps
    elif name == "azimuth":
        cam["azimuth"] = cam["azimuth"] + eps
    elif name == "vertex_bump":
        n = F.normalize(p["template"][p["bump"]], dim=0)
        v = v.clone()
        v[p["bump"]] = v[p["bump"]] + eps * n
    else:
        raise ValueError(f"unknown parameter {name!r}; expected one of {PARAMS}")
    camera = Camera.from_pose(cam["azimuth"], cam["elevation"], cam["theta"], cam["distance"], H, W, focal=p["focal"],
                              device=v.device)
    return v, camera


def loss_value(renderer, p: dict, problem: Problem, verts: torch.Tensor, camera: Camera) -> torch.Tensor:
    if problem.loss == "features":
        out = renderer.render(verts, p["faces"], p["template"], p["texture"], camera)
        return (out.features * p["w"]).sum() + (out.mask * p["w_mask"]).sum()
    if problem.loss == "similarity":
        return renderer.similarity(verts, p["faces"], p["template"], p["texture"], camera, p["fmap"], p["beta"]).loss
    raise ValueError(f"--loss: expected features or similarity, got {problem.loss!r}")


def check_param(backend: str, problem: Problem, p: dict, name: str, *, spp: int, sppp: float, grad_seeds: int,
                fd_spp: int, fd_seeds: int, step: float, settings: dict | None = None, grad_nodes: int = 1) -> dict:
    """Gradient vs finite difference of one parameter: grad, grad_se, fd, fd_se, rel_err.

    ``grad_nodes = 1``: ``grad`` is the derivative at 0. ``grad_nodes = n > 1``: ``grad`` is the mean
    of the derivative over the difference's interval [-step, step] (trapezoid rule on n equally
    spaced nodes, each seed's value the weighted sum over the nodes), which the central difference
    equals exactly, ``(L(h) - L(-h)) / 2h = (1/2h) int L'``, up to the quadrature error. Use it
    where L' itself varies within the step: textured translate_x, whose derivative is a near
    cancellation of leading and trailing rim terms, goes from ~145 at -0.02 to ~55 at +0.02 (both
    by the gradient and by sub-interval differences), so the central difference (~95) is not L'(0)
    (~70). The check itself is ntdm.experiments.finite_diff.check_gradient with one parameter.
    """
    H, W = problem.height, problem.width
    settings = dict(settings or {})
    dev = p["verts"].device
    if backend == "mitsuba":
        # Gradient estimate j (node i, seed k: j = i * grad_seeds + k) is drawn with seed
        # first + j: independent samples per node, so the average over the nodes also averages
        # their noise; node 0 of a single-node check is the plain derivative.
        first = int(settings.get("seed", 1000 * problem.seed))
        r = make_renderer(backend, H, W, **({"spp": spp, "sppp": sppp, "seed": first} | settings))
        fd_renderers = [make_renderer(backend, H, W, spp=fd_spp, sppp=0, seed=77 + k, vary_seed=False)
                        for k in range(fd_seeds)]
    else:
        r = make_renderer(backend, H, W, **settings)
        fd_renderers = [make_renderer(backend, H, W)] * fd_seeds

    def gradient(e: torch.Tensor, sample: int) -> torch.Tensor:
        if backend == "mitsuba":
            r.reseed(first + sample)
        eps = e[0].to(dev).clone().requires_grad_(True)
        (g,) = torch.autograd.grad(loss_value(r, p, problem, *displaced(p, name, eps, H, W)), [eps])
        return g.reshape(1)

    def loss(e: torch.Tensor, sample: int) -> float:
        with torch.no_grad():
            return float(loss_value(fd_renderers[sample], p, problem, *displaced(p, name, e[0].to(dev), H, W)))

    res = check_gradient(loss, gradient, 1, step, grad_nodes=grad_nodes, fd_samples=fd_seeds,
                         grad_samples=grad_seeds, names=(name,)).results()[name]
    return {"grad": res["analytic"], "grad_se": res["analytic_se"], "fd": res["fd"], "fd_se": res["fd_se"],
            "rel_err": res["rel_err"]}


def run(backend: str, problem: Problem, params=PARAMS, *, spp=16, sppp=8, grad_seeds=8, fd_spp=256, fd_seeds=2,
        step=2e-2, settings=None, progress=True, grad_nodes=1, device: str = "auto") -> dict:
    """Check every parameter of ``params``; the problem is built on the CPU and moved to ``device``
    (auto: cuda when torch sees a GPU; the Mitsuba variant follows it)."""
    dev = resolve_device(device)
    if backend == "mitsuba":
        select_variant_for_device(dev)
    p = {k: v.to(dev) if torch.is_tensor(v) else v for k, v in problem.build().items()}
    out = {"backend": backend, "device": str(dev), "params": {}, "config": asdict(problem) | dict(
        spp=spp, sppp=sppp, grad_seeds=grad_seeds, fd_spp=fd_spp, fd_seeds=fd_seeds, step=step,
        grad_nodes=grad_nodes, settings=settings or {})}
    for name in params:
        t0 = time.time()
        res = check_param(backend, problem, p, name, spp=spp, sppp=sppp, grad_seeds=grad_seeds, fd_spp=fd_spp,
                          fd_seeds=fd_seeds, step=step, settings=settings, grad_nodes=grad_nodes)
        res["seconds"] = round(time.time() - t0, 2)
        out["params"][name] = res
        if progress:
            print(f"{name:12s} grad {res['grad']:+.5g} (se {res['grad_se']:.2g})  fd {res['fd']:+.5g} "
                  f"(se {res['fd_se']:.2g})  rel_err {100 * res['rel_err']:.2f} %  [{res['seconds']} s]", flush=True)
    out["max_rel_err"] = max(r["rel_err"] for r in out["params"].values())
    return out
