"""Shared pieces of the Mitsuba backend's tests: a small ellipsoid scene."""
from __future__ import annotations

import math

import numpy as np
import torch
import trimesh

from ntdm.camera import Camera
from ntdm.experiments import scenes

H, W = 32, 40
FOCAL = 0.9 * W / (2 * 0.6 / 5.0)  # the object spans ~90 % of the width at distance 5


def ellipsoid(level: int = 3, axes=(0.55, 0.45, 0.35)):
    """(template [V, 3], faces [F, 3], verts [V, 3]) of an axis-aligned ellipsoid."""
    return scenes.ellipsoid(level, axes)


def camera(azimuth=0.4, elevation=0.25, theta=0.1, distance=5.0, principal=None) -> Camera:
    return Camera.from_pose(azimuth, elevation, theta, distance, H, W, focal=FOCAL, principal=principal)


def trimesh_cast(verts: torch.Tensor, faces: torch.Tensor, cam: Camera, sub: int = 1):
    """Independent reference: ray cast of ``sub x sub`` points per pixel with trimesh.

    Returns (hit [H, W] bool at the pixel centres when sub = 1 else the coverage fraction,
    locations [N, 3] object frame, face index [N], ray index [N]) of the first hits.
    """
    mesh = trimesh.Trimesh(verts.detach().double().numpy(), faces.numpy(), process=False)
    rows = (np.arange(H * sub) + 0.5) / sub
    cols = (np.arange(W * sub) + 0.5) / sub
    r, c = np.meshgrid(rows, cols, indexing="ij")
    px, py = cam.principal.double().numpy()
    d_cam = np.stack([(c - px) / cam.focal, -(r - py) / cam.focal, -np.ones_like(r)], -1).reshape(-1, 3)
    d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
    R = cam.rotation().double().numpy()
    dirs = d_cam @ R  # object = R^T camera
    origins = np.broadcast_to(cam.center().double().numpy(), dirs.shape)
    loc, ray_idx, tri_idx = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    hit = np.zeros(H * W * sub * sub, bool)
    hit[ray_idx] = True
    cover = hit.reshape(H, sub, W, sub).mean(axis=(1, 3)) if sub > 1 else hit.reshape(H, W)
    return cover, loc, tri_idx, ray_idx


def smooth_texture(bins: int, size: int, channels: int, seed: int = 0) -> torch.Tensor:
    """[bins, size, size, channels]: smooth texture values around 1 (gradcheck's)."""
    g = torch.Generator().manual_seed(seed)
    return 1.0 + 0.5 * scenes.smooth_texture(g, bins, size, channels, coarse=4, mode="bilinear", normalize=False)


def angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    cos = (torch.nn.functional.normalize(a, dim=-1) * torch.nn.functional.normalize(b, dim=-1)).sum(-1)
    return torch.rad2deg(torch.acos(cos.clamp(-1, 1)))


__all__ = ["H", "W", "FOCAL", "ellipsoid", "camera", "trimesh_cast", "smooth_texture",
           "angle_deg", "math"]
