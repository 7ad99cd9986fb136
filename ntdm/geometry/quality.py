"""Mesh quality and accuracy: face normals, flipped and collapsed faces, surface sampling, Chamfer.

Flipped face (precise definition). The template is wound counter-clockwise seen from outside, and
the deformation keeps its connectivity, so a deformed face is wound against the template when
(a) it lies on a fold-over: its unit normal and that of an edge-adjacent face point in opposite
half-spaces, ``n_f . n_g < 0`` (a crease sharper than 90 degrees; a deformation that inverts a
patch must fold along the patch's border, a smooth fit of a box only reaches 90 degrees at its
edges), or (b) the whole surface is inside out (negative signed volume): then every face is.

Why not "the normal points towards the centroid": that holds on every concave part of a correct
surface. Such faces are counted separately (``centroid_facing_faces``: ``n_f . (g_f - c) < 0``,
``g_f`` the face centroid, ``c`` the area-weighted surface centroid) as a diagnostic only; for
star-shaped surfaces it coincides with an inversion of the radial map, for others it does not
(a procedural car CAD mesh has 3 % of its own area facing its centroid).

Collapsed face: area below ``rel_area`` (default 1e-3) of the mesh's mean face area.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ntdm.geometry.distance import point_mesh_sqdist
from ntdm.geometry.topology import MeshTopology


def face_normals(verts: Tensor, faces: Tensor) -> Tensor:
    """Winding normals (w1 - w0) x (w2 - w0), length twice the area: verts [..., V, 3] -> [..., F, 3]."""
    tri = verts[..., faces, :]  # [..., F, 3, 3]
    return torch.linalg.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])


def face_areas(verts: Tensor, faces: Tensor) -> Tensor:
    """Triangle areas: verts [..., V, 3] -> [..., F]."""
    return 0.5 * face_normals(verts, faces).norm(dim=-1)


def surface_centroid(verts: Tensor, faces: Tensor) -> Tensor:
    """Area-weighted centroid of the surface: verts [..., V, 3] -> [..., 3]."""
    area = face_areas(verts, faces)
    g = verts[..., faces, :].mean(dim=-2)
    return (area[..., None] * g).sum(-2) / area.sum(-1, keepdim=True).clamp_min(1e-30)


def signed_volume(verts: Tensor, faces: Tensor) -> Tensor:
    """Volume enclosed by a closed mesh, negative when it is inside out: verts [..., V, 3] -> [...]."""
    tri = verts[..., faces, :]
    return torch.linalg.det(tri).sum(-1) / 6.0


def flipped_faces(verts: Tensor, faces: Tensor, topology: MeshTopology) -> Tensor:
    """Faces wound against the template (module doc): verts [V, 3] -> bool [F]."""
    if float(signed_volume(verts, faces)) < 0:
        return torch.ones(faces.shape[0], dtype=torch.bool, device=faces.device)
    n = torch.nn.functional.normalize(face_normals(verts, faces), dim=-1, eps=1e-30)
    e = topology.edge_faces
    folded = (n[e[:, 0]] * n[e[:, 1]]).sum(-1) < 0
    out = torch.zeros(faces.shape[0], dtype=torch.bool, device=faces.device)
    out[e[folded].flatten()] = True
    return out


def centroid_facing_faces(verts: Tensor, faces: Tensor) -> Tensor:
    """Faces whose normal points towards the surface centroid (diagnostic, module doc): -> bool [..., F]."""
    n = face_normals(verts, faces)
    g = verts[..., faces, :].mean(dim=-2)
    c = surface_centroid(verts, faces)[..., None, :]
    return (n * (g - c)).sum(-1) < 0


def collapsed_faces(verts: Tensor, faces: Tensor, rel_area: float = 1e-3) -> Tensor:
    """Faces of (nearly) zero area, below rel_area x the mean face area: -> bool [..., F]."""
    area = face_areas(verts, faces)
    return area < rel_area * area.mean(-1, keepdim=True)


def sample_surface(verts: Tensor, faces: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
    """n points uniformly distributed over the surface area: verts [V, 3] -> [n, 3]."""
    area = face_areas(verts.detach(), faces)
    face = torch.multinomial(area / area.sum(), n, replacement=True, generator=generator)
    r1, r2 = torch.rand(2, n, generator=generator, dtype=verts.dtype).to(verts.device)  # the generator's draws
    s = r1.sqrt()  # uniform barycentrics: (1 - sqrt r1, sqrt r1 (1 - r2), sqrt r1 r2)
    bary = torch.stack([1 - s, s * (1 - r2), s * r2], -1)
    return (verts[faces[face]] * bary[..., None]).sum(-2)


@torch.no_grad()
def chamfer_distance(verts_a: Tensor, faces_a: Tensor, verts_b: Tensor, faces_b: Tensor,
                     n_samples: int = 20000, generator: torch.Generator | None = None) -> dict[str, float]:
    """Two-way surface distance between meshes a and b, by exact point-to-face distances.

    ``n_samples`` area-uniform points on each surface are measured against the other mesh's
    triangles. Returns ``chamfer`` = mean of the two mean distances, ``a_to_b``, ``b_to_a`` and
    ``hausdorff`` (largest sampled distance), all in the meshes' units.
    """
    pa = sample_surface(verts_a, faces_a, n_samples, generator)
    pb = sample_surface(verts_b, faces_b, n_samples, generator)
    da = point_mesh_sqdist(pa, verts_b, faces_b)[0].clamp_min(0).sqrt()
    db = point_mesh_sqdist(pb, verts_a, faces_a)[0].clamp_min(0).sqrt()
    a_to_b, b_to_a = float(da.mean()), float(db.mean())
    return {"chamfer": 0.5 * (a_to_b + b_to_a), "a_to_b": a_to_b, "b_to_a": b_to_a,
            "hausdorff": float(torch.maximum(da.max(), db.max()))}
