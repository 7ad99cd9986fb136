"""Render a deformed sphere's neural features and check one gradient (``ntdm render-check``).

Renders a real feature image (a smooth random unit-feature texture on a randomly deformed
2562-vertex sphere, 7 view bins) with the Mitsuba backend, compares the autograd derivative of
``L = sum(w * features) + sum(mask)`` with respect to the object's scale against a central finite
difference, and writes PNGs: ``features.png`` (the C channels projected on their 3 principal
components), ``mask.png`` (coverage), ``gradient.png`` (per pixel, the normal component of dL/dv
of the visible face's vertices: red = the loss grows when the surface moves out, blue = in) and
``summary.json``. The mesh and texture come from ntdm.experiments.scenes, the check from
ntdm.experiments.finite_diff.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

from ntdm.camera import Camera
from ntdm.experiments.finite_diff import check_gradient
from ntdm.experiments.scenes import deformed_sphere, smooth_texture
from ntdm.io import to_numpy, write_json, write_png
from ntdm.renderer import make_renderer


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
        y = torch.cat([y, y.new_zeros(len(y), 3 - k)], 1)
    lo, hi = y[sel].min(0).values if int(sel.sum()) else y.min(0).values, y.max(0).values
    img = ((y - lo) / (hi - lo).clamp_min(1e-9)).clamp(0, 1) * mask.reshape(-1, 1).double()
    return (to_numpy(img.reshape(H, W, 3)) * 255).astype(np.uint8)


def signed_colours(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[H, W] signed values -> red (positive) / blue (negative) on black, scaled by the 99th percentile."""
    scale = np.percentile(np.abs(values[valid]), 99) if valid.any() else 1.0
    v = np.clip(values / max(scale, 1e-12), -1, 1) * valid
    rgb = np.zeros(values.shape + (3,))
    rgb[..., 0] = np.clip(v, 0, 1)
    rgb[..., 2] = np.clip(-v, 0, 1)
    return (rgb * 255).astype(np.uint8)


def render_check(out: str, seed: int = 0, height: int = 80, width: int = 100, channels: int = 16,
                 spp: int = 16, sppp: float = 8, fd_spp: int = 256, step: float = 2e-2) -> dict:
    """Render, check d L / d scale against finite differences, write PNGs + summary.json to ``out``."""
    torch.manual_seed(seed)
    os.makedirs(out, exist_ok=True)
    g = torch.Generator().manual_seed(seed + 1)
    template, faces, verts = deformed_sphere(seed, 4, style="waves")
    texture = smooth_texture(g, 7, 64, channels, mode="bilinear")  # [b, q, q, C], unit features
    az = float(torch.rand((), generator=g)) * 2 * math.pi - math.pi
    el = float(torch.rand((), generator=g)) * 0.6 - 0.1
    th = float(torch.rand((), generator=g)) * 0.4 - 0.2
    focal = 0.8 * min(height, width) / 2 / (0.6 / 5.0)
    cam = Camera.from_pose(az, el, th, 5.0, height, width, focal=focal)
    w = torch.rand(channels, height, width, generator=g) + 0.5

    def loss_of(renderer, v):
        o = renderer.render(v, faces, template, texture, cam)
        return (o.features * w).sum() + o.mask.sum(), o

    t0 = time.time()
    r = make_renderer("mitsuba", height, width, spp=spp, sppp=sppp, seed=seed)
    rf = make_renderer("mitsuba", height, width, spp=fd_spp, sppp=0, seed=seed + 7, vary_seed=False)
    seen = {}  # the render at scale 1 and its vertex gradient, for the pictures

    def gradient(_p, _sample) -> torch.Tensor:
        v = verts.detach().requires_grad_(True)
        loss, o = loss_of(r, v)
        (grad_v,) = torch.autograd.grad(loss, [v])
        seen.update(loss=loss, o=o, grad_v=grad_v, seconds=time.time() - t0)
        return (grad_v * verts).sum().reshape(1)  # dL/dscale = sum_i dL/dv_i . v_i at scale 1

    def scaled_loss(p, _sample) -> float:
        with torch.no_grad():
            return float(loss_of(rf, verts * (1 + float(p[0])))[0])

    # float64 displacements: the scale 1 +- step is the python float it always was
    check = check_gradient(scaled_loss, gradient, 1, step, names=("scale",), dtype=torch.float64)
    grad, fd, rel = float(check.analytic[0]), float(check.fd[0]), float(check.rel_err[0])
    loss, o, grad_v, render_s = seen["loss"], seen["o"], seen["grad_v"], seen["seconds"]

    # Per pixel: the normal component of dL/dv, averaged over the visible face's vertices.
    normals = F.normalize(template, dim=-1)  # the template's directions: outward on a star-shaped mesh
    g_n = (grad_v * normals).sum(-1)
    face = o.face
    hit = face >= 0
    gimg = g_n.new_zeros(height, width)
    gimg[hit] = g_n[faces[face[hit]]].mean(-1)
    write_png(os.path.join(out, "features.png"), pca_colours(o.features.detach(), o.mask.detach()))
    write_png(os.path.join(out, "mask.png"), (to_numpy(o.mask) * 255).round().astype(np.uint8))
    write_png(os.path.join(out, "gradient.png"), signed_colours(to_numpy(gimg), to_numpy(hit)))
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
