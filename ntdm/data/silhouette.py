"""Silhouettes of a mesh under an ntdm.camera.Camera, rasterised in numpy.

Used for the ground-truth check (the projected CAD mesh must match the rendered amodal mask),
for occlusion ratios and for the planar contact shadow. The projection is Camera.project; pixel
(i, j) is inside when its centre (i + 0.5, j + 0.5) lies in a projected triangle, the same
convention as the renderers' G-buffers.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from ntdm.camera import Camera
from ntdm.io import to_numpy


def project_vertices(vertices: np.ndarray, camera: Camera) -> np.ndarray:
    """Object points [N, 3] -> continuous image coordinates [N, 2] as (col, row), float64."""
    cam = replace(camera.detach(), **{k: getattr(camera, k).detach().double()
                                      for k in ("azimuth", "elevation", "theta", "distance", "principal")})
    pix, depth = cam.project(torch.as_tensor(np.asarray(vertices), dtype=torch.float64, device=cam.distance.device))
    if bool((depth <= 0).any()):
        raise ValueError("project_vertices: the mesh reaches behind the camera (depth <= 0)")
    return to_numpy(pix)


def _inside(tri: np.ndarray, cc: np.ndarray, rr: np.ndarray) -> np.ndarray:
    """Pixel centres (cc, rr) [..., h, w] inside triangles tri [..., 3, 2] (either winding)."""
    e = []
    for k in range(3):
        a, b = tri[..., k, :], tri[..., (k + 1) % 3, :]
        e.append((b[..., 0, None, None] - a[..., 0, None, None]) * (rr - a[..., 1, None, None])
                 - (b[..., 1, None, None] - a[..., 1, None, None]) * (cc - a[..., 0, None, None]))
    return ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))


def silhouette(vertices: np.ndarray, faces: np.ndarray, camera: Camera, tile: int = 8) -> np.ndarray:
    """Binary silhouette [H, W] bool of the mesh: pixels whose centre lies in a projected triangle.

    Exact point-in-triangle tests with edge functions (OpenCV's polygon fill also marks pixels
    that edges merely touch, ~0.5 px too wide). Triangles whose pixel box fits a ``tile`` x
    ``tile`` square are tested together in one array operation; larger ones one by one.
    """
    cam = camera.detach()
    H, W = cam.height, cam.width
    tris = project_vertices(vertices, cam)[np.asarray(faces)]  # [F, 3, 2] (col, row)
    lo = np.floor(tris.min(1) - 0.5).astype(np.int64)  # first pixel whose centre may be inside
    hi = np.ceil(tris.max(1) - 0.5).astype(np.int64)
    keep = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < W) & (lo[:, 1] < H)
    tris, lo, hi = tris[keep], lo[keep], hi[keep]
    mask = np.zeros((H, W), bool)
    small = ((hi - lo) < tile).all(1)
    # ---- small triangles: one [n, tile, tile] test ----
    steps = np.arange(tile)
    cols = lo[small, 0, None, None] + steps[None, None, :]  # [n, 1, tile]
    rows = lo[small, 1, None, None] + steps[None, :, None]  # [n, tile, 1]
    cols, rows = np.broadcast_arrays(cols, rows)
    hit = _inside(tris[small], cols + 0.5, rows + 0.5) & (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    mask[rows[hit], cols[hit]] = True
    # ---- large triangles: over their own pixel box ----
    for tri, (c0, r0), (c1, r1) in zip(tris[~small], lo[~small].clip(0), hi[~small]):
        c1, r1 = min(int(c1), W - 1), min(int(r1), H - 1)
        if c1 < c0 or r1 < r0:
            continue
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1) + 0.5, np.arange(r0, r1 + 1) + 0.5)
        mask[r0:r1 + 1, c0:c1 + 1] |= _inside(tri, cc, rr)
    return mask


def planar_shadow(vertices: np.ndarray, faces: np.ndarray, camera: Camera, light_dir: np.ndarray,
                  ground_z: float | None = None) -> np.ndarray:
    """Silhouette [H, W] bool of the mesh's shadow on the plane z = ground_z (default: the mesh's
    lowest point) cast by a distant light coming from direction ``light_dir`` (pointing to the light)."""
    v = np.asarray(vertices, np.float64)
    d = np.asarray(light_dir, np.float64)
    if d[2] <= 1e-3:
        raise ValueError(f"light_dir: expected a light above the horizon (z > 0), got {d}")
    z0 = v[:, 2].min() if ground_z is None else ground_z
    t = (v[:, 2] - z0) / d[2]
    return silhouette(v - t[:, None] * d[None], faces, camera)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
