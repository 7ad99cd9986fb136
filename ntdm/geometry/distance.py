"""Exact point-to-triangle distances, batched and chunked, with a KD-tree shortcut.

The distance from a point to a triangle is the distance to its closest point, found by Ericson's
region classification (Real-Time Collision Detection, 5.1.5): the point projects onto one of the
seven Voronoi regions of the triangle (three vertices, three edges, the face).

Gradients: the closest point is ``a + v (b - a) + w (c - a)`` with barycentrics ``(v, w)`` that
minimise the distance over a fixed domain, so by the envelope theorem the derivative of the
minimum holds ``(v, w)`` fixed. They are therefore computed without gradients and the distance is
re-evaluated at them, which is exact and cheaper than differentiating the case analysis.

Nearest face over a mesh: :class:`TriangleIndex` (and :func:`nearest_faces`) is exact. It queries the ``k`` faces with the
nearest centroids (scipy cKDTree), takes the best exact distance ``d`` among them, and accepts it
when no other face can be closer: every face ``f`` has ``|p - c_f| - r_f <= dist(p, f)`` (``c_f``
its centroid, ``r_f`` its largest centroid-to-vertex distance), so with ``c_k`` the k-th centroid
distance, ``d <= c_k - max_f r_f`` proves ``d`` is the minimum. Points that fail the test are
settled by a KD-tree ball query of radius ``d + max_f r_f``. :func:`brute_force_nearest` is the
exhaustive reference, chunked so that memory stays bounded by ``max_pairs`` point-triangle pairs
at a time (2562 points x 10k faces runs in 13 chunks by default).
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from ntdm.io import to_numpy

DEFAULT_MAX_PAIRS = 1 << 21  # point-triangle pairs per brute-force chunk (~ 200 MB of temporaries)
BALL_GROUP = 256  # points per ball-query group of TriangleIndex.nearest


def _dot(x: Tensor, y: Tensor) -> Tensor:
    return (x * y).sum(-1)


def _safe_div(num: Tensor, den: Tensor) -> Tensor:
    # The value is only used in the region where den != 0; elsewhere avoid inf/nan.
    return num / torch.where(den.abs() > 1e-30, den, torch.ones_like(den))


@torch.no_grad()
def closest_barycentrics(points: Tensor, a: Tensor, b: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """Barycentrics (v, w) of the closest point ``a + v (b-a) + w (c-a)`` of triangle abc.

    points, a, b, c: [..., 3] (broadcast). Returns v, w: [...] in the triangle's domain.
    """
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = points - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = points - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    zero, one = torch.zeros_like(d1), torch.ones_like(d1)

    # Face region (the default), then the regions Ericson tests earlier override it, in reverse
    # order of his tests so that the first matching test wins.
    den = va + vb + vc
    v, w = _safe_div(vb, den), _safe_div(vc, den)
    regions = [
        # edge BC
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
         lambda: (1 - _safe_div(d4 - d3, (d4 - d3) + (d5 - d6)), _safe_div(d4 - d3, (d4 - d3) + (d5 - d6)))),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: (zero, _safe_div(d2, d2 - d6))),  # edge AC
        ((d6 >= 0) & (d5 <= d6), lambda: (zero, one)),  # vertex C
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: (_safe_div(d1, d1 - d3), zero)),  # edge AB
        ((d3 >= 0) & (d4 <= d3), lambda: (one, zero)),  # vertex B
        ((d1 <= 0) & (d2 <= 0), lambda: (zero, zero)),  # vertex A
    ]
    for mask, vw in regions:
        rv, rw = vw()
        v = torch.where(mask, rv, v)
        w = torch.where(mask, rw, w)
    return v, w


def point_triangle_sqdist(points: Tensor, triangles: Tensor) -> Tensor:
    """Exact squared distance of points [..., 3] to triangles [..., 3, 3] (broadcast) -> [...].

    Differentiable in both the points and the triangle vertices.
    """
    a, b, c = triangles.unbind(-2)
    v, w = closest_barycentrics(points, a, b, c)
    closest = a + v[..., None] * (b - a) + w[..., None] * (c - a)
    return ((points - closest) ** 2).sum(-1)


@torch.no_grad()
def brute_force_nearest(points: Tensor, triangles: Tensor,
                        max_pairs: int = DEFAULT_MAX_PAIRS) -> tuple[Tensor, Tensor]:
    """Nearest triangle of each point by exhaustive search, chunked over points.

    points [P, 3], triangles [F, 3, 3] -> (squared distance [P], triangle index [P] int64).
    """
    n_faces = triangles.shape[0]
    chunk = max(1, max_pairs // max(n_faces, 1))
    d2_out = points.new_empty(points.shape[0])
    idx_out = torch.empty(points.shape[0], dtype=torch.int64, device=points.device)
    tri = triangles[None]
    for start in range(0, points.shape[0], chunk):
        p = points[start:start + chunk, None]
        d2, idx = point_triangle_sqdist(p, tri).min(dim=1)
        d2_out[start:start + chunk] = d2
        idx_out[start:start + chunk] = idx
    return d2_out, idx_out


class TriangleIndex:
    """Exact nearest-face queries against one fixed triangle mesh (build once, query often).

    Candidates per point: the ``k`` faces with the nearest centroids among all but the
    ``n_large`` largest faces, plus those largest faces (so that a few big flat panels do not
    loosen the bound for everything else). A point whose best candidate fails the bound of the
    module doc gets every face whose centroid lies within ``d + r`` (a KD-tree ball query), which
    contains the nearest face; ``r`` is the largest radius of the non-large faces.
    """

    def __init__(self, verts: Tensor, faces: Tensor, n_large: int = 32,
                 max_pairs: int = DEFAULT_MAX_PAIRS):
        _check_mesh(verts, faces)
        self._build(verts.detach()[faces], n_large, max_pairs)

    @classmethod
    def from_triangles(cls, triangles: Tensor, n_large: int = 32,
                       max_pairs: int = DEFAULT_MAX_PAIRS) -> "TriangleIndex":
        """An index over triangles [F, 3, 3] (their order is the face numbering)."""
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or triangles.shape[0] == 0:
            raise ValueError(f"triangles: expected shape [F, 3, 3] with F >= 1, got {tuple(triangles.shape)}")
        index = cls.__new__(cls)
        index._build(triangles.detach(), n_large, max_pairs)
        return index

    def _build(self, tri: Tensor, n_large: int, max_pairs: int) -> None:
        self.tri = tri  # [F, 3, 3]
        self.max_pairs = max_pairs
        centroid = self.tri.mean(dim=1)
        radius = (self.tri - centroid[:, None]).norm(dim=-1).amax(dim=1)
        order = torch.argsort(radius, descending=True)
        self.large, self.small = order[:n_large], order[n_large:]
        self.tree = None
        if self.small.numel():
            self.r_small = float(radius[self.small[0]]) * (1 + 1e-5) + 1e-7  # margin: float32 rounding
            self.tree = cKDTree(to_numpy(centroid[self.small].double()))  # scipy: CPU; nearest() moves answers back

    @torch.no_grad()
    def nearest(self, points: Tensor, k: int = 16) -> Tensor:
        """Index of the exactly nearest face: points [P, 3] -> [P] int64 (ties: any nearest)."""
        _check_points(points)
        if self.tree is None or self.small.numel() <= k:
            return brute_force_nearest(points, self.tri, self.max_pairs)[1]
        tri, small, dev = self.tri, self.small, points.device
        pts = to_numpy(points.double())
        c_dist, knn = self.tree.query(pts, k=k)
        cand = torch.cat([small[torch.from_numpy(knn).long().to(dev)], self.large.expand(points.shape[0], -1)], 1)
        best_d2, best_j = point_triangle_sqdist(points[:, None], tri[cand]).min(dim=1)
        idx = cand.gather(1, best_j[:, None])[:, 0]
        best = best_d2.double().sqrt()
        uncertain = torch.nonzero(best > torch.from_numpy(c_dist[:, -1]).to(dev) - self.r_small).flatten()
        if uncertain.numel() == 0:
            return idx
        # ---- Ball query for the points the k candidates could not settle ----
        # In groups of points, so that the ragged candidate lists stay small in memory.
        for group in uncertain.split(BALL_GROUP):
            balls = self.tree.query_ball_point(pts[to_numpy(group)], r=to_numpy(best[group]) + self.r_small)
            counts = torch.tensor([len(b) for b in balls], dtype=torch.int64, device=dev)
            owner = torch.repeat_interleave(torch.arange(group.numel(), device=dev), counts)
            face = small[torch.from_numpy(np.concatenate(balls).astype(np.int64)).to(dev)]
            pair_d2 = torch.empty(face.shape[0], dtype=points.dtype, device=dev)
            for s in range(0, face.shape[0], self.max_pairs):
                sl = slice(s, s + self.max_pairs)
                pair_d2[sl] = point_triangle_sqdist(points[group[owner[sl]]], tri[face[sl]])
            ball_min = torch.full((group.numel(),), float("inf"), dtype=points.dtype, device=dev)
            ball_min.scatter_reduce_(0, owner, pair_d2, reduce="amin")
            is_min = pair_d2 <= ball_min[owner]
            winner = torch.full((group.numel(),), tri.shape[0], dtype=torch.int64, device=dev)
            winner.scatter_reduce_(0, owner[is_min], face[is_min], reduce="amin")
            better = ball_min < best_d2[group]
            idx[group[better]] = winner[better]
        return idx


def nearest_faces(points: Tensor, verts: Tensor, faces: Tensor, k: int = 16, n_large: int = 32,
                  max_pairs: int = DEFAULT_MAX_PAIRS) -> Tensor:
    """Index of the exactly nearest face of a mesh for each point (a one-off :class:`TriangleIndex`).

    points [P, 3], verts [V, 3], faces [F, 3] int64 -> face index [P] int64.
    """
    return TriangleIndex(verts, faces, n_large, max_pairs).nearest(points, k)


def point_mesh_sqdist(points: Tensor, verts: Tensor, faces: Tensor, k: int = 16,
                      n_large: int = 32, max_pairs: int = DEFAULT_MAX_PAIRS) -> tuple[Tensor, Tensor]:
    """Exact squared distance of each point to a triangle mesh, differentiable in points and verts.

    points [P, 3], verts [V, 3], faces [F, 3] -> (squared distance [P], nearest face [P] int64).
    The minimum over faces is found without gradients (:func:`nearest_faces`); its gradient is
    that of the distance to the nearest face, as for any pointwise minimum.
    """
    idx = nearest_faces(points.detach(), verts.detach(), faces, k, n_large, max_pairs)
    return point_triangle_sqdist(points, verts[faces[idx]]), idx


def _check_mesh(verts: Tensor, faces: Tensor) -> None:
    if verts.ndim != 2 or verts.shape[-1] != 3:
        raise ValueError(f"verts: expected shape [V, 3], got {tuple(verts.shape)}")
    if faces.ndim != 2 or faces.shape[-1] != 3 or faces.dtype != torch.int64:
        raise ValueError(f"faces: expected int64 [F, 3], got {faces.dtype} {tuple(faces.shape)}")
    if faces.shape[0] == 0:
        raise ValueError("faces: the mesh has no faces")


def _check_points(points: Tensor) -> None:
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"points: expected shape [P, 3], got {tuple(points.shape)}")
    if not bool(torch.isfinite(points).all()):
        raise ValueError("points: non-finite values")
