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
from torch import Tensor

from ntdm.device import available_device

DEFAULT_LEVEL = 4  # 2562 vertices, 5120 faces (the paper's mesh)

# The regular icosahedron, circumradius 1 (vertices (0, +-1, +-phi) cyclically, normalised), in the
# vertex and face order of trimesh.creation.icosahedron: a trained model's per-vertex outputs
# follow the template's vertex order, so it must stay the one models were trained with.
_A, _B = 0.5257311121191336, 0.85065080835204  # 1 / sqrt(1 + phi^2), phi / sqrt(1 + phi^2)
ICOSAHEDRON_VERTICES = np.array([
    [-_A, _B, 0], [_A, _B, 0], [-_A, -_B, 0], [_A, -_B, 0], [0, -_A, _B], [0, _A, _B],
    [0, -_A, -_B], [0, _A, -_B], [_B, 0, -_A], [_B, 0, _A], [-_B, 0, -_A], [-_B, 0, _A]], dtype=np.float64)
ICOSAHEDRON_FACES = np.array([
    [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
    [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
    [8, 6, 7], [9, 8, 1]], dtype=np.int64)


def _to_sphere(vertices: np.ndarray, radius: float = 1.0) -> np.ndarray:
    """The vertices moved along their directions onto the sphere of ``radius`` (in place too)."""
    scalar = np.sqrt(np.dot(vertices ** 2, [1, 1, 1]))
    vertices += vertices / scalar.reshape((-1, 1)) * (radius - scalar).reshape((-1, 1))
    return vertices


def _subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle split into four at its edge midpoints, one new vertex per edge.

    The new vertices are appended in the order of their edges' (larger, smaller) vertex index and
    each face becomes (a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca), in face order: the
    order trimesh's subdivision gives, so the template keeps the vertex order of earlier releases.
    """
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape((-1, 2)), axis=1)  # ab, bc, ca per face
    key = (edges[:, 1].astype(np.uint64) << np.uint64(32)) | edges[:, 0].astype(np.uint64)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    mid = vertices[edges[first]].mean(axis=1)
    m = inverse.reshape((-1, 3)) + len(vertices)
    a, b, c = faces.T
    new_faces = np.column_stack([a, m[:, 0], m[:, 2], m[:, 0], b, m[:, 1], m[:, 2], m[:, 1], c,
                                 m[:, 0], m[:, 1], m[:, 2]]).reshape((-1, 3))
    return np.vstack((vertices, mid)), new_faces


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
    vertices, faces = ICOSAHEDRON_VERTICES.copy(), ICOSAHEDRON_FACES
    for _ in range(level):
        vertices, faces = _subdivide(vertices, faces)
        _to_sphere(vertices)
    if level == 0:
        _to_sphere(vertices)
    verts = torch.as_tensor(vertices, dtype=dtype, device=dev)
    faces = torch.as_tensor(faces, dtype=torch.int64, device=dev)
    return verts, faces
