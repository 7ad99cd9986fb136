"""Shape regularisers of the CAD fit: normal consistency and Laplacian smoothing.

Both act on the deformed template, whose connectivity is fixed, so the adjacency is built once
(:class:`ntdm.geometry.topology.MeshTopology`) and reused every step.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ntdm.geometry.quality import face_normals
from ntdm.geometry.topology import MeshTopology


def normal_consistency(verts: Tensor, faces: Tensor, topology: MeshTopology) -> Tensor:
    """Mean ``1 - cos`` of the angle between the normals of adjacent faces: verts [V, 3] -> []."""
    n = torch.nn.functional.normalize(face_normals(verts, faces), dim=-1, eps=1e-12)
    a, b = n[topology.edge_faces[:, 0]], n[topology.edge_faces[:, 1]]
    return (1 - (a * b).sum(-1)).mean()


def laplacian_smoothing(verts: Tensor, topology: MeshTopology) -> Tensor:
    """Mean length of the uniform Laplacian ``v_i - mean(neighbours of v_i)``: verts [V, 3] -> []."""
    return torch.sparse.mm(topology.laplacian, verts).norm(dim=-1).mean()
