"""Shared pieces of the Mitsuba backend's tests: a small ellipsoid scene and the gradcheck module."""
from __future__ import annotations

import importlib.util
import math
import pathlib
import sys

import numpy as np
import torch
import trimesh

from ntdm.camera import Camera
from ntdm.template import icosphere

ROOT = pathlib.Path(__file__).resolve().parents[1]
H, W = 32, 40
FOCAL = 0.9 * W / (2 * 0.6 / 5.0)  # the object spans ~90 % of the width at distance 5


def load_gradcheck():
    """scripts/gradcheck.py as a module (the FD machinery the tests and the benchmark share)."""
    spec = importlib.util.spec_from_file_location("ntdm_gradcheck", ROOT / "scripts" / "gradcheck.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def ellipsoid(level: int = 3, axes=(0.55, 0.45, 0.35)):
    """(template [V, 3], faces [F, 3], verts [V, 3]) of an axis-aligned ellipsoid."""
    template, faces = icosphere(level)
    return template, faces, template * torch.tensor(axes)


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
    g = torch.Generator().manual_seed(seed)
    coarse = torch.randn(bins, channels, 4, 4, generator=g)
    up = torch.nn.functional.interpolate(coarse, size=(size, size), mode="bilinear", align_corners=False)
    return (1.0 + 0.5 * up).permute(0, 2, 3, 1).contiguous()


def angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    cos = (torch.nn.functional.normalize(a, dim=-1) * torch.nn.functional.normalize(b, dim=-1)).sum(-1)
    return torch.rad2deg(torch.acos(cos.clamp(-1, 1)))


__all__ = ["H", "W", "FOCAL", "load_gradcheck", "ellipsoid", "camera", "trimesh_cast", "smooth_texture",
           "angle_deg", "math"]
