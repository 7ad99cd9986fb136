"""Hard z-buffer rasterization in pure PyTorch: face-pixel candidate pairs, fragments, barycentrics.

Three verbs, in the manner of nvdiffrast's primitives:

- :func:`face_pixel_pairs` enumerates, per face, the pixels whose centres fall inside the face's
  screen bounding box grown by a radius (the binning: cost ~ covered area, not pixels x faces),
  in chunks of bounded size;
- :func:`rasterize` resolves visibility with a z-buffer: the face of the nearest covering
  fragment at every pixel centre (no gradients; the choice of face is piecewise constant);
- :func:`barycentrics` / :func:`interpolate` give differentiable perspective-correct barycentric
  weights of given (face, sample point) pairs, so interior gradients reach the projected vertices.

Screen coordinates are the continuous (col, row) of :meth:`ntdm.camera.Camera.project`; pixel
(i, j) covers [i, i+1) x [j, j+1) and its centre is (j + 0.5, i + 0.5) in (col, row).
Pixels are addressed flat as ``(b * H + i) * W + j`` for a batch of B images (docs/conventions.md).
"""
from __future__ import annotations

from typing import Iterator, NamedTuple

import torch
from torch import Tensor

from ntdm.io import to_list

Z_NEAR = 1e-4  # faces with a vertex closer than this (view depth, object units) are not drawn
DEFAULT_CHUNK = 1 << 21  # face-pixel pairs per chunk: bounds the working memory (~100 MB)


class Pairs(NamedTuple):
    """A chunk of candidate (face, pixel) pairs; all [N] int64."""

    batch: Tensor  # image index b
    face: Tensor  # face index f in [0, F)
    pixel: Tensor  # flat pixel index (b * H + i) * W + j


class Fragments(NamedTuple):
    face: Tensor  # [B, H, W] int64 face of the nearest fragment at the pixel centre, -1 if none
    hit: Tensor  # [B, H, W] bool


def triangles(pix: Tensor, faces: Tensor) -> Tensor:
    """Screen-space triangles: pix [B, V, 2], faces [F, 3] -> [B, F, 3, 2]."""
    return pix[:, faces]


def drawable(depth: Tensor, faces: Tensor, pix: Tensor) -> Tensor:
    """[B, F] bool: all three vertices in front of the camera, finite and not degenerate."""
    d = depth[:, faces]  # [B, F, 3]
    tri = triangles(pix, faces)
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    area = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    return (d > Z_NEAR).all(-1) & torch.isfinite(tri).all(-1).all(-1) & (area.abs() > 1e-12)


def front_facing(pix: Tensor, faces: Tensor) -> Tensor:
    """[B, F] bool: the face is seen from outside (counter-clockwise faces turn clockwise on screen,
    whose rows grow downwards, so their signed area in (col, row) is negative)."""
    tri = triangles(pix, faces)
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    return e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0] < 0


def face_pixel_pairs(pix: Tensor, depth: Tensor, faces: Tensor, height: int, width: int,
                     radius: float = 0.0, chunk: int = DEFAULT_CHUNK, cull_backfaces: bool = False) -> Iterator[Pairs]:
    """Yield chunks of (face, pixel) pairs whose pixel centre lies in the face's bounding box.

    pix [B, V, 2] screen (col, row), depth [B, V] view depth, faces [F, 3]; ``radius`` (pixels)
    grows every box (the soft silhouette needs pixels near a face, not only inside);
    ``cull_backfaces`` drops the faces seen from inside (:func:`front_facing`). Faces are
    never split across chunks, so a chunk holds at most ``max(chunk, largest face box)`` pairs.
    """
    with torch.no_grad():
        F = faces.shape[0]
        tri = triangles(pix, faces)  # [B, F, 3, 2]
        lo = tri.amin(2) - radius
        hi = tri.amax(2) + radius
        # Centres c + 0.5 inside [lo, hi]  <=>  c in [ceil(lo - 0.5), floor(hi - 0.5)].
        ok = drawable(depth, faces, pix)
        if cull_backfaces:
            ok = ok & front_facing(pix, faces)
        lo = torch.where(ok[..., None], lo, torch.zeros_like(lo))
        hi = torch.where(ok[..., None], hi, torch.full_like(hi, -1.0))
        c0 = torch.ceil(lo[..., 0] - 0.5).clamp(0, width).long()
        c1 = torch.floor(hi[..., 0] - 0.5).clamp(-1, width - 1).long()
        r0 = torch.ceil(lo[..., 1] - 0.5).clamp(0, height).long()
        r1 = torch.floor(hi[..., 1] - 0.5).clamp(-1, height - 1).long()
        ncol = (c1 - c0 + 1).clamp_min(0)
        nrow = (r1 - r0 + 1).clamp_min(0)
        count = (ncol * nrow).reshape(-1)  # [B*F]
        nz = torch.nonzero(count).squeeze(1)  # flat (b, f) with any pixel
        if nz.numel() == 0:
            return
        count = count[nz]
        c0, r0, ncol = c0.reshape(-1)[nz], r0.reshape(-1)[nz], ncol.reshape(-1)[nz]
        ends = torch.cumsum(count, 0)
        # Split the face list where the running pair count crosses a multiple of `chunk`.
        n_total = int(ends[-1])
        marks = torch.arange(chunk, max(n_total, chunk), chunk, device=ends.device)
        cuts = torch.searchsorted(ends, marks, right=False)
        bounds = [0] + sorted(set(int(c) + 1 for c in to_list(cuts))) + [nz.numel()]
        for s, e in zip(bounds[:-1], bounds[1:]):
            if e <= s:
                continue
            cnt = count[s:e]
            owner = torch.repeat_interleave(torch.arange(e - s, device=cnt.device), cnt)
            start = ends[s:e] - cnt
            local = torch.arange(int(cnt.sum()), device=cnt.device) - (start - start[0])[owner]
            w = ncol[s:e][owner]
            row = r0[s:e][owner] + local // w
            col = c0[s:e][owner] + local % w
            flat = nz[s:e][owner]
            b, f = flat // F, flat % F
            yield Pairs(batch=b, face=f, pixel=(b * height + row) * width + col)


def pixel_centres(pixel: Tensor, height: int, width: int) -> Tensor:
    """Flat pixel indices [N] -> centre coordinates [N, 2] as (col, row)."""
    col = pixel % width
    row = (pixel // width) % height
    return torch.stack([col, row], -1).to(torch.float32) + 0.5


def screen_barycentrics(tri: Tensor, p: Tensor) -> Tensor:
    """2D barycentric coordinates of points p [N, 2] in triangles tri [N, 3, 2] -> [N, 3].

    The edge functions of a shared edge are exact negatives of each other in floating point, so a
    point on an edge is inside at least one of its two faces (no cracks between faces).
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]

    def cross(u: Tensor, v: Tensor) -> Tensor:
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    w0 = cross(b - p, c - p)
    w1 = cross(c - p, a - p)
    w2 = cross(a - p, b - p)
    area = cross(b - a, c - a)
    return torch.stack([w0, w1, w2], -1) / area.unsqueeze(-1)


def clip_barycentrics(l: Tensor) -> Tensor:
    """Clamp screen barycentrics [N, 3] to the triangle (>= 0, renormalised)."""
    l = l.clamp_min(0.0)
    return l / l.sum(-1, keepdim=True).clamp_min(1e-12)


def perspective_correct(l: Tensor, z: Tensor) -> Tensor:
    """Screen barycentrics l [N, 3] and vertex view depths z [N, 3] -> object-space ones [N, 3]."""
    w = l / z
    return w / w.sum(-1, keepdim=True)


def rasterize(pix: Tensor, depth: Tensor, faces: Tensor, height: int, width: int,
              chunk: int = DEFAULT_CHUNK) -> Fragments:
    """Hard z-buffer: nearest face covering each pixel centre (no gradients).

    pix [B, V, 2], depth [B, V] from Camera.project; faces [F, 3]. Returns Fragments [B, H, W].
    The depth of a fragment is perspective-correct (``1/z`` is linear in screen space); depth and
    face index are packed into one int64 key (positive float32 bit patterns sort like integers),
    so one ``scatter_reduce(amin)`` per chunk resolves visibility, ties going to the lower face.
    """
    B = pix.shape[0]
    empty = torch.iinfo(torch.int64).max
    keys = torch.full((B * height * width,), empty, dtype=torch.int64, device=pix.device)
    with torch.no_grad():
        pix32, depth32 = pix.detach().float(), depth.detach().float()
        for pr in face_pixel_pairs(pix32, depth32, faces, height, width, 0.0, chunk):
            tri = pix32[pr.batch.unsqueeze(1), faces[pr.face]]  # [N, 3, 2]
            l = screen_barycentrics(tri, pixel_centres(pr.pixel, height, width))
            inside = (l >= 0).all(-1)
            if not bool(inside.any()):
                continue
            l, pr = l[inside], Pairs(*(t[inside] for t in pr))
            z = 1.0 / (l / depth32[pr.batch.unsqueeze(1), faces[pr.face]]).sum(-1)
            key = (z.view(torch.int32).long() << 32) | pr.face
            keys.scatter_reduce_(0, pr.pixel, key, reduce="amin")
    hit = keys != empty
    face = torch.where(hit, keys & 0xFFFFFFFF, torch.full_like(keys, -1))
    return Fragments(face=face.view(B, height, width), hit=hit.view(B, height, width))


def barycentrics(pix: Tensor, depth: Tensor, faces: Tensor, batch: Tensor, face: Tensor, points: Tensor,
                 clip: bool = False) -> Tensor:
    """Differentiable perspective-correct barycentrics of samples [N] -> [N, 3].

    batch [N], face [N] index the image and the face, points [N, 2] the (col, row) of each sample
    (constants). ``clip``: clamp the screen barycentrics to the triangle first (samples outside
    a face, as the soft silhouette's neighbours are, get the attributes of the nearest point).
    Gradients flow to ``pix`` and ``depth`` and so to vertices and camera.
    """
    tri = pix[batch.unsqueeze(1), faces[face]]  # [N, 3, 2]
    l = screen_barycentrics(tri, points)
    if clip:
        l = clip_barycentrics(l)
    return perspective_correct(l, depth[batch.unsqueeze(1), faces[face]])


def interpolate(attr: Tensor, faces: Tensor, batch: Tensor, face: Tensor, bary: Tensor) -> Tensor:
    """Per-vertex attributes attr [B or 1, V, A] at samples -> [N, A] (``sum_k bary_k attr_k``)."""
    b = batch if attr.shape[0] > 1 else torch.zeros_like(batch)
    corner = attr[b.unsqueeze(1), faces[face]]  # [N, 3, A]
    return (bary.unsqueeze(-1) * corner).sum(1)
