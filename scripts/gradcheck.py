#!/usr/bin/env python
"""Vertex/pose gradients of a renderer against central finite differences, per parameter.

For each parameter theta (a rigid or scale motion of the object, a camera angle or distance, one
vertex moved along its normal) it compares the backend's autograd derivative of a scalar loss with
a central difference ``(L(+h) - L(-h)) / 2h``. Both sides are Monte-Carlo estimates: the gradient
is averaged over ``--grad-seeds`` independent renders (standard error reported), the difference
is taken with common random numbers at high ``--fd-spp`` over ``--fd-seeds`` seeds (``fd_se``).

Losses: ``features`` = sum(w * features) + sum(w_m * mask) with fixed random, spatially smooth
w around 1 (texture values around 1); ``similarity`` =
the NTDM reconstruction loss 1 - mean(max(f.F', f.beta)) against a fixed random feature map.

    python scripts/gradcheck.py --backend mitsuba --json out.json
    JSON: {"backend": ..., "params": {NAME: {"grad", "fd", "fd_se", "rel_err", "grad_se"}},
           "max_rel_err": m, "config": {...}}
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from ntdm.camera import Camera, rot_x, rot_z
from ntdm.device import camera_to, resolve_device
from ntdm.io import write_json
from ntdm.renderer import make_renderer
from ntdm.template import icosphere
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
        template, faces = icosphere(self.level)
        verts = template * torch.tensor([0.55, 0.45, 0.35])  # an ellipsoid: no symmetry hides errors
        if self.textured:
            # Smooth texture: bilinear-upsampled noise, so FD steps see a differentiable field.
            coarse = torch.randn(self.bins, self.channels, 4, 4, generator=g)
            tex = 1.0 + 0.5 * F.interpolate(coarse, size=(self.texture_size, self.texture_size), mode="bilinear",
                                            align_corners=False).permute(0, 2, 3, 1).contiguous()
        else:
            tex = 1.0 + 0.5 * torch.randn(1, 1, 1, self.channels, generator=g).expand(self.bins, self.texture_size,
                                                                          self.texture_size, -1).contiguous()
        focal = 0.9 * self.width / (2 * 0.6 / 5.0)  # the object spans ~90 % of the width at distance 5
        cam = dict(azimuth=0.4, elevation=0.25, theta=0.1, distance=5.0)
        # Positive weights and texture values: the silhouette terms of all pixels add up coherently,
        # so that the derivative stands out of the Monte-Carlo noise of a few hundred samples.
        # Weights and image features vary smoothly across pixels: with independent values per
        # pixel the loss would wiggle at the pixel scale and a finite difference over a step of
        # ~0.6 px would measure a smoothed derivative, not the one at 0 (a bias of 5-100 %).
        def field(channels: int) -> torch.Tensor:
            coarse = torch.randn(channels, 5, 6, generator=g)[None]
            return F.interpolate(coarse, size=(self.height, self.width), mode="bicubic", align_corners=False)[0]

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
    camera = Camera.from_pose(cam["azimuth"] if torch.is_tensor(cam["azimuth"]) else torch.tensor(cam["azimuth"]),
                              cam["elevation"], cam["theta"], cam["distance"], H, W, focal=p["focal"])
    return v, camera_to(camera, v.device)


def loss_value(renderer, p: dict, problem: Problem, verts: torch.Tensor, camera: Camera) -> torch.Tensor:
    if problem.loss == "features":
        out = renderer.render(verts, p["faces"], p["template"], p["texture"], camera)
        return (out.features * p["w"]).sum() + (out.mask * p["w_mask"]).sum()
    if problem.loss == "similarity":
        return renderer.similarity(verts, p["faces"], p["template"], p["texture"], camera, p["fmap"], p["beta"]).loss
    raise ValueError(f"--loss: expected features or similarity, got {problem.loss!r}")


def check_param(backend: str, problem: Problem, p: dict, name: str, *, spp: int, sppp: int, grad_seeds: int,
                fd_spp: int, fd_seeds: int, step: float, settings: dict | None = None, grad_nodes: int = 1) -> dict:
    """Gradient vs finite difference of one parameter: grad, grad_se, fd, fd_se, rel_err.

    ``grad_nodes = 1``: ``grad`` is the derivative at 0. ``grad_nodes = n > 1``: ``grad`` is the mean
    of the derivative over the difference's interval [-step, step] (trapezoid rule on n equally
    spaced nodes, each seed's value the weighted sum over the nodes), which the central difference
    equals exactly, ``(L(h) - L(-h)) / 2h = (1/2h) int L'``, up to the quadrature error. Use it
    where L' itself varies within the step: textured translate_x, whose derivative is a near
    cancellation of leading and trailing rim terms, goes from ~145 at -0.02 to ~55 at +0.02 (both
    by the gradient and by sub-interval differences), so the central difference (~95) is not L'(0)
    (~70).
    """
    H, W = problem.height, problem.width
    settings = dict(settings or {})
    if grad_nodes < 1:
        raise ValueError(f"grad_nodes: expected >= 1, got {grad_nodes}")
    if grad_nodes == 1:
        nodes, weights = [0.0], [1.0]
    else:
        nodes = [-step + 2 * step * i / (grad_nodes - 1) for i in range(grad_nodes)]
        weights = [(0.5 if i in (0, grad_nodes - 1) else 1.0) / (grad_nodes - 1) for i in range(grad_nodes)]
    grads = [0.0] * grad_seeds
    for i, (e0, wt) in enumerate(zip(nodes, weights)):
        # Independent samples per node (seeds base + i * grad_seeds + k), so the average over the
        # nodes also averages their noise; node 0 of a single-node check is the plain derivative.
        seed = 1000 * problem.seed + i * grad_seeds
        r = make_renderer(backend, H, W, **({"spp": spp, "sppp": sppp, "seed": seed} | settings)
                          if backend == "mitsuba" else settings)
        for k in range(grad_seeds):
            eps = torch.tensor(float(e0), requires_grad=True, device=p["verts"].device)
            v, cam = displaced(p, name, eps, H, W)
            (g,) = torch.autograd.grad(loss_value(r, p, problem, v, cam), [eps])
            grads[k] += wt * float(g)
    fds = []
    for k in range(fd_seeds):
        rf = make_renderer(backend, H, W, **({"spp": fd_spp, "sppp": 0, "seed": 77 + k, "vary_seed": False}
                                            if backend == "mitsuba" else {}))
        with torch.no_grad():
            lp = loss_value(rf, p, problem, *displaced(p, name, torch.tensor(step, device=p["verts"].device), H, W))
            lm = loss_value(rf, p, problem, *displaced(p, name, torch.tensor(-step, device=p["verts"].device), H, W))
        fds.append(float(lp - lm) / (2 * step))
    g = torch.tensor(grads, dtype=torch.float64)
    f = torch.tensor(fds, dtype=torch.float64)
    se = lambda x: float(x.std() / math.sqrt(len(x))) if len(x) > 1 else float("nan")  # noqa: E731
    grad, fd = float(g.mean()), float(f.mean())
    return {"grad": grad, "grad_se": se(g), "fd": fd, "fd_se": se(f),
            "rel_err": abs(grad - fd) / max(abs(fd), 1e-12)}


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", default="mitsuba", choices=["mitsuba", "raster"])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--params", default=",".join(PARAMS), help="comma-separated subset of " + ",".join(PARAMS))
    ap.add_argument("--loss", default="features", choices=["features", "similarity"])
    ap.add_argument("--constant", action="store_true", help="a constant texture instead of a textured one")
    ap.add_argument("--height", type=int, default=32)
    ap.add_argument("--width", type=int, default=40)
    ap.add_argument("--level", type=int, default=3, help="icosphere level of the mesh")
    ap.add_argument("--channels", type=int, default=8)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--sppp", type=int, default=8)
    ap.add_argument("--grad-seeds", type=int, default=8)
    ap.add_argument("--fd-spp", type=int, default=256)
    ap.add_argument("--fd-seeds", type=int, default=2)
    ap.add_argument("--step", type=float, default=2e-2)
    ap.add_argument("--grad-nodes", type=int, default=1,
                    help="> 1: compare the mean gradient over [-step, step] (trapezoid, this many nodes)")
    ap.add_argument("--no-silhouette", action="store_true", help="mitsuba: drop the silhouette term (sppp=0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                    help="torch device / Mitsuba variant (default: cuda when torch sees a GPU)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    problem = Problem(height=a.height, width=a.width, level=a.level, channels=a.channels, textured=not a.constant,
                      loss=a.loss, seed=a.seed)
    params = [s for s in a.params.split(",") if s]
    out = run(a.backend, problem, params, spp=a.spp, sppp=0 if a.no_silhouette else a.sppp,
              grad_seeds=a.grad_seeds, fd_spp=a.fd_spp, fd_seeds=a.fd_seeds, step=a.step, grad_nodes=a.grad_nodes,
              device=a.device)
    print(f"max rel_err {100 * out['max_rel_err']:.2f} %")
    if a.json:
        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
