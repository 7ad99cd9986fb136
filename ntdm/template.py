"""The sphere template of the deformable mesh and its polar texture coordinates.

The template is a geodesic icosphere (level 4: 2562 vertices, 5120 faces) of radius 1. Texture
coordinates are polar: ``u = atan2(y, x) / (2 pi) + 1/2`` (azimuth about the z axis, wraps at
u = 0 = 1 on the -x half-plane) and ``v = acos(z) / pi`` (0 at the north pole, 1 at the south).

Seam handling: the renderers take the per-vertex *template positions* ([V, 3]) as the surface
parameterisation and compute (u, v) per shading sample from the interpolated position, so no
vertex is split at the seam (split vertices would form open boundary edges that the silhouette
sampler treats as silhouettes) and lookups wrap in u. A per-vertex uv [V, 2] is accepted too, for
meshes that have their own atlas; then uv is interpolated linearly as usual. The polar map is
``ntdm.shading.polar_uv``; docs/conventions.md has the whole texture addressing.
"""
from __future__ import annotations

import numpy as np
import torch
import trimesh
from torch import Tensor

from ntdm.device import available_device

DEFAULT_LEVEL = 4  # 2562 vertices, 5120 faces (the paper's mesh)


def icosphere(level: int = DEFAULT_LEVEL, dtype: torch.dtype = torch.float32,
              device: str | torch.device | None = None) -> tuple[Tensor, Tensor]:
    """Unit geodesic sphere, outward (CCW) winding.

    Args:
        level: subdivisions, 0..7: ``V = 10 * 4**level + 2`` vertices, ``F = 20 * 4**level``
            faces (level 4: 2562 and 5120, the paper's mesh).
        dtype: of the vertices.
        device: of both tensors (None: the CPU); a CUDA device torch cannot use raises ValueError
            (ntdm.device.available_device).

    Returns:
        (vertices [V, 3] ``dtype``, faces [F, 3] int64).
    """
    if level < 0 or level > 7:
        raise ValueError(f"icosphere level must be in 0..7, got {level}")
    dev = None if device is None else available_device(device)
    mesh = trimesh.creation.icosphere(subdivisions=level, radius=1.0)
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=dtype, device=dev)
    faces = torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int64, device=dev)
    return verts, faces
