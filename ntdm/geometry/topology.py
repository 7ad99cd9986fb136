"""Adjacency of the (closed, fixed-connectivity) template mesh, built once per model."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class MeshTopology:
    """Adjacency of a closed, consistently wound triangle mesh."""

    edge_faces: Tensor  # [E, 2] the two faces of each interior edge
    laplacian: Tensor  # [V, V] sparse uniform Laplacian L = I - D^-1 A

    @classmethod
    def from_faces(cls, faces: Tensor, n_verts: int) -> "MeshTopology":
        """faces [F, 3] int64 of a closed 2-manifold (every edge in exactly two faces)."""
        n_faces = faces.shape[0]
        directed = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # [3F, 2]
        owner = torch.arange(n_faces, device=faces.device).repeat(3)
        key = directed.min(1).values * n_verts + directed.max(1).values
        order = torch.argsort(key, stable=True)
        key_sorted = key[order]
        if key_sorted.shape[0] % 2 or not bool((key_sorted[0::2] == key_sorted[1::2]).all()):
            raise ValueError("faces: the mesh is not closed (an edge does not have exactly two faces)")
        edge_faces = owner[order].reshape(-1, 2)
        undirected = torch.stack([key_sorted[0::2] // n_verts, key_sorted[0::2] % n_verts], 1)
        i = torch.cat([undirected[:, 0], undirected[:, 1]])
        j = torch.cat([undirected[:, 1], undirected[:, 0]])
        degree = torch.bincount(i, minlength=n_verts).to(torch.float32)
        w = -1.0 / degree[i]
        diag = torch.arange(n_verts, device=faces.device)
        lap = torch.sparse_coo_tensor(torch.stack([torch.cat([i, diag]), torch.cat([j, diag])]),
                                      torch.cat([w, torch.ones(n_verts, device=faces.device)]), (n_verts, n_verts),
                                      check_invariants=True).coalesce()
        return cls(edge_faces=edge_faces, laplacian=lap)
