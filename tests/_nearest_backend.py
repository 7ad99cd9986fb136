"""A third renderer backend in one file: a torch ray cast of every pixel centre against every face.

It shows what adding a backend takes (ntdm.renderer): subclass ``BackendRenderer``, name it,
implement ``render`` with the shared shading model (ntdm.shading) and the shared checks and
batching; ``similarity`` and ``gbuffer`` come from the contract's defaults. Register it with
``ntdm.renderer.register_backend("nearest", NearestFaceRenderer)`` (one line) and every entry
point builds it by name.

Möller-Trumbore against all F faces for all P pixels ([P, F] work: small meshes only). The
nearest hit's barycentrics are differentiable in the vertices and the camera, so gradients are
the interior (fixed-visibility) ones; the mask is the hard pixel-centre coverage, without a
silhouette gradient: the same function as the raster backend's ``soft=False`` forward.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.renderer import BackendRenderer, RenderOutput, join_batch, render_background, split_batch
from ntdm.shading import shade, surface_uv, vertex_normals


class NearestFaceRenderer(BackendRenderer):
    """Pixel-centre ray cast: ``render`` only (the contract supplies ``similarity`` and ``gbuffer``)."""

    backend = "nearest"

    def render(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        B = self.check_inputs(verts, faces, template, camera)
        self.check_texture(texture)
        background = render_background(background, texture)
        return join_batch([self._render(v, faces.long(), template, texture, cam, background)
                           for v, cam in split_batch(verts, camera, B)], B)

    def _render(self, v: Tensor, faces: Tensor, attr: Tensor, texture: Tensor, camera: Camera,
                background: Tensor) -> RenderOutput:
        H, W, C = self.height, self.width, texture.shape[-1]
        origin = camera.center().to(v)  # [3]
        dirs = camera.ray_directions().to(v).reshape(-1, 3)  # [P, 3] through the pixel centres
        v0, v1, v2 = (v[faces[:, k]] for k in range(3))
        e1, e2 = v1 - v0, v2 - v0  # [F, 3]
        pvec = torch.linalg.cross(dirs[:, None], e2[None].expand(dirs.shape[0], -1, -1))  # [P, F, 3]
        det = (e1[None] * pvec).sum(-1)
        det = torch.where(det.abs() < 1e-12, torch.full_like(det, float("nan")), det)  # parallel: no hit
        s = origin - v0  # [F, 3]
        b1 = (s[None] * pvec).sum(-1) / det
        qvec = torch.linalg.cross(s, e1)  # [F, 3]
        b2 = (dirs[:, None] * qvec[None]).sum(-1) / det
        t = (e2 * qvec).sum(-1)[None] / det
        inside = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
        t_hit = torch.where(inside, t.detach(), torch.full_like(t, float("inf")))
        nearest = t_hit.argmin(1)  # [P]
        hit = torch.isfinite(t_hit.gather(1, nearest[:, None])[:, 0])
        p = torch.nonzero(hit)[:, 0]
        f = nearest[p]
        bu, bv = b1[p, f], b2[p, f]
        bary = torch.stack([1 - bu - bv, bu, bv], -1)  # [N, 3], differentiable

        def at_hits(values: Tensor) -> Tensor:  # per-vertex [V, A] -> [N, A]
            return (bary.unsqueeze(-1) * values[faces[f]]).sum(1)

        X = at_hits(v)
        n = F.normalize(at_hits(vertex_normals(v[None], faces)[0]), dim=-1)
        tex_uv = surface_uv(at_hits(attr.to(v)))
        feats = shade(texture, tex_uv, n, F.normalize(origin - X, dim=-1))  # [N, C]

        P = H * W
        features = background.to(feats).expand(P, C).index_put((p,), feats)
        depth = -camera.to_view(X)[:, 2]
        zeros = torch.zeros(P, device=v.device)
        return RenderOutput(
            features=features.T.reshape(C, H, W),
            mask=hit.to(feats.dtype).reshape(H, W),
            uv=torch.zeros(P, 2, device=v.device).index_put((p,), tex_uv.detach()).reshape(H, W, 2),
            normal=torch.zeros(P, 3, device=v.device).index_put((p,), n.detach()).reshape(H, W, 3),
            depth=zeros.index_put((p,), depth.detach()).reshape(H, W),
            face=torch.full((P,), -1, dtype=torch.int64, device=v.device).index_put((p,), f).reshape(H, W),
        )
