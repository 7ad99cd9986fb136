"""``ntdm render-check``: render a deformed sphere's neural features and check one gradient.

Renders a real feature image (a smooth random unit-feature texture on a randomly deformed
2562-vertex sphere, 7 view bins) with the Mitsuba backend, compares the autograd derivative of
``L = sum(w * features) + sum(mask)`` with respect to the object's scale against a central finite
difference, and writes PNGs: ``features.png`` (the C channels projected on their 3 principal
components), ``mask.png`` (coverage), ``gradient.png`` (per pixel, the normal component of dL/dv
of the visible face's vertices: red = the loss grows when the surface moves out, blue = in) and
``summary.json``.
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

from ntdm.camera import Camera
from ntdm.io import write_json, write_png
from ntdm.renderer import make_renderer
from ntdm.template import icosphere


def pca_colours(features: torch.Tensor, mask: torch.Tensor) -> np.ndarray:
    """[C, H, W] features -> [H, W, 3] uint8: the 3 principal components over covered pixels."""
    C, H, W = features.shape
    x = features.permute(1, 2, 0).reshape(-1, C).double()
    sel = mask.reshape(-1) > 0.5
    fit = x[sel] if int(sel.sum()) > 3 else x
    mean = fit.mean(0)
    _, _, V = torch.linalg.svd(fit - mean, full_matrices=False)
    k = min(3, V.shape[0])
    y = (x - mean) @ V[:k].T
    if k < 3:
        y = torch.cat([y, torch.zeros(len(y), 3 - k, dtype=y.dtype)], 1)
    lo, hi = y[sel].min(0).values if int(sel.sum()) else y.min(0).values, y.max(0).values
    img = ((y - lo) / (hi - lo).clamp_min(1e-9)).clamp(0, 1) * mask.reshape(-1, 1).double()
    return (img.reshape(H, W, 3).numpy() * 255).astype(np.uint8)


def signed_colours(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[H, W] signed values -> red (positive) / blue (negative) on black, scaled by the 99th percentile."""
    scale = np.percentile(np.abs(values[valid]), 99) if valid.any() else 1.0
    v = np.clip(values / max(scale, 1e-12), -1, 1) * valid
    rgb = np.zeros(values.shape + (3,))
    rgb[..., 0] = np.clip(v, 0, 1)
    rgb[..., 2] = np.clip(-v, 0, 1)
    return (rgb * 255).astype(np.uint8)


def deformed_sphere(seed: int, level: int = 4):
    """(template [V, 3], faces, verts): a sphere with smooth random bumps and proportions."""
    g = torch.Generator().manual_seed(seed)
    template, faces = icosphere(level)
    dirs = F.normalize(torch.randn(6, 3, generator=g), dim=-1)
    amp = 0.08 * torch.rand(6, generator=g) + 0.04
    radial = 1.0 + (amp * torch.cos(3.0 * template @ dirs.T)).sum(-1)
    axes = torch.tensor([0.55, 0.40, 0.32]) * (1.0 + 0.2 * (torch.rand(3, generator=g) - 0.5))
    return template, faces, template * radial[:, None] * axes


def render_check(out: str, seed: int = 0, height: int = 80, width: int = 100, channels: int = 16,
                 spp: int = 16, sppp: int = 8, fd_spp: int = 256, step: float = 2e-2) -> dict:
    """Render, check d L / d scale against finite differences, write PNGs + summary.json to ``out``."""
    torch.manual_seed(seed)
    os.makedirs(out, exist_ok=True)
    g = torch.Generator().manual_seed(seed + 1)
    template, faces, verts = deformed_sphere(seed)
    coarse = torch.randn(7, channels, 6, 6, generator=g)
    texture = F.normalize(F.interpolate(coarse, size=(64, 64), mode="bilinear", align_corners=False), dim=1)
    texture = texture.permute(0, 2, 3, 1).contiguous()  # [b, q, q, C], unit features
    az = float(torch.rand((), generator=g)) * 2 * math.pi - math.pi
    el = float(torch.rand((), generator=g)) * 0.6 - 0.1
    th = float(torch.rand((), generator=g)) * 0.4 - 0.2
    focal = 0.8 * min(height, width) / 2 / (0.6 / 5.0)
    cam = Camera.from_pose(az, el, th, 5.0, height, width, focal=focal)
    w = torch.rand(channels, height, width, generator=g) + 0.5

    def loss_of(renderer, scale):
        o = renderer.render(verts * scale, faces, template, texture, cam)
        return (o.features * w).sum() + o.mask.sum(), o

    t0 = time.time()
    r = make_renderer("mitsuba", height, width, spp=spp, sppp=sppp, seed=seed)
    scale = torch.ones((), requires_grad=True)
    v = (verts * scale).detach().requires_grad_(True)
    o = r.render(v, faces, template, texture, cam)
    loss = (o.features * w).sum() + o.mask.sum()
    grad_v, = torch.autograd.grad(loss, [v])
    grad = float((grad_v * verts).sum())  # dL/dscale = sum_i dL/dv_i . v_i at scale 1
    render_s = time.time() - t0
    rf = make_renderer("mitsuba", height, width, spp=fd_spp, sppp=0, seed=seed + 7, vary_seed=False)
    with torch.no_grad():
        fd = float(loss_of(rf, 1 + step)[0] - loss_of(rf, 1 - step)[0]) / (2 * step)
    rel = abs(grad - fd) / max(abs(fd), 1e-12)

    # Per pixel: the normal component of dL/dv, averaged over the visible face's vertices.
    normals = F.normalize(template, dim=-1)  # the template's directions: outward on a star-shaped mesh
    g_n = (grad_v * normals).sum(-1)
    face = o.face
    hit = face >= 0
    gimg = torch.zeros(height, width)
    gimg[hit] = g_n[faces[face[hit]]].mean(-1)
    write_png(os.path.join(out, "features.png"), pca_colours(o.features.detach(), o.mask.detach()))
    write_png(os.path.join(out, "mask.png"), (o.mask.detach().numpy() * 255).round().astype(np.uint8))
    write_png(os.path.join(out, "gradient.png"), signed_colours(gimg.numpy(), hit.numpy()))
    summary = {
        "image": [height, width], "channels": channels, "bins": 7, "vertices": int(verts.shape[0]),
        "pose": {"azimuth": az, "elevation": el, "theta": th, "distance": 5.0, "focal": focal},
        "spp": spp, "sppp": sppp, "fd_spp": fd_spp, "step": step, "seed": seed,
        "coverage_pixels": float(o.mask.detach().sum()), "loss": float(loss.detach()),
        "dL_dscale": {"grad": grad, "fd": fd, "rel_err": rel}, "render_fwd_bwd_s": round(render_s, 3),
        "files": ["features.png", "mask.png", "gradient.png"],
    }
    write_json(os.path.join(out, "summary.json"), summary)
    return summary


def _run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    s = render_check(args.out, seed=args.seed, height=args.height, width=args.width, channels=args.channels,
                     spp=args.spp, sppp=args.sppp)
    d = s["dL_dscale"]
    print(f"rendered a {s['vertices']}-vertex deformed sphere, {s['channels']} feature channels x 7 view bins, "
          f"{s['image'][0]}x{s['image'][1]} px, {s['spp']} interior + {s['sppp']} silhouette spp "
          f"(forward+backward {s['render_fwd_bwd_s']} s, coverage {s['coverage_pixels']:.1f} px)")
    print(f"gradient check dL/dscale: autograd {d['grad']:.6g}, central FD {d['fd']:.6g} "
          f"(h={s['step']}, {s['fd_spp']} spp), relative error {100 * d['rel_err']:.2f} %")
    print(f"wrote {', '.join(s['files'])} and summary.json to {args.out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("render-check", help="render a deformed sphere's features and check one gradient",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height", type=int, default=80)
    p.add_argument("--width", type=int, default=100)
    p.add_argument("--channels", type=int, default=16)
    p.add_argument("--spp", type=int, default=16, help="interior samples per pixel")
    p.add_argument("--sppp", type=int, default=8, help="silhouette samples per pixel")
    p.set_defaults(func=_run)
