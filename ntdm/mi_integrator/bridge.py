"""The torch <-> Dr.Jit bridge: differentiable renders of camera-frame vertices.

Two entry points, both differentiable in ``verts_cam`` [V, 3] and ``rotations`` [b, 3, 3] (the
camera-frame bin rotations, which carry the pose's effect on the view-bin coefficients):

- :func:`similarity_image`: the fused scalar integrand and the coverage [H, W, 2];
- :func:`feature_image`: the feature image and the coverage [H, W, C + 1].

Both forward passes are detached (no AD graph). Each backward pass is one attached Dr.Jit pass
through ``dr.wrap`` (:func:`weighted_image`) whose per-pixel gains/weights are the incoming
gradient, traversed at once: that is the exact vertex gradient of the rendered estimate (interior
and silhouette terms, every channel) from one scalar channel, by linearity of the pixel average.
Running the attached pass inside the backward also keeps each AD graph next to the scene state it
was built from: the scene is shared between calls, and a Dr.Jit graph traversed after the mesh
was given other vertices (e.g. the next hypothesis of a batch) returned zero gradients.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from ntdm.mi_integrator.integrator import NTDMFeatureIntegrator, PixelWeights, Shading
from ntdm.mi_integrator.scene import MeshScene, dr, mi, to_float


@dataclass
class RenderJob:
    """Everything of one render except the differentiable tensors."""

    integrator: NTDMFeatureIntegrator
    scene: MeshScene
    shading: Shading  # rotations/normals are filled in per pass
    background: Tensor  # [C]
    seed: int
    spp: int
    sppp: int
    focal: float
    principal: tuple[float, float]
    gbuffer: dict | None = None  # filled by the forward passes: the pixel-centre G-buffer, same vertices

    def activate(self, verts_flat) -> None:
        """Give the (shared) scene this job's intrinsics and vertices."""
        self.scene.set_intrinsics(self.focal, self.principal)
        self.scene.set_vertices(verts_flat)


def _torch(x, shape) -> Tensor:
    """A Dr.Jit array or tensor -> torch tensor of ``shape`` (a copy)."""
    return torch.as_tensor(np.array(x)).reshape(shape)


def pixel_weights(weights: Tensor, offset: Tensor, gain: Tensor, use_max: bool) -> PixelWeights:
    """Torch [H, W, C], [H, W], [H, W] -> the integrator's flat per-pixel inputs."""
    return PixelWeights(to_float(weights), to_float(offset), to_float(gain), bool(use_max))


def weighted_image(job: RenderJob, verts_cam: Tensor, rotations: Tensor, pw: PixelWeights,
                   sppp: int | None = None, dots: list | None = None) -> Tensor:
    """Fused integrand (channel 0) and coverage (channel 1), [H, W, 2], attached through ``dr.wrap``.

    Call ``backward`` on it before the scene renders anything else (see the module docstring).
    ``sppp`` overrides the job's silhouette samples (0 drops the silhouette term); ``dots`` are
    the texel dot products of a detached pass over the same samples and weights.
    """

    @dr.wrap(source="torch", target="drjit")
    def attached(v, r):
        job.activate(v.array)
        job.integrator.shading = replace(job.shading, rotations=r.array, normals=job.scene.vertex_normals)
        return job.integrator.render_weighted(job.scene.scene, job.scene.sensor, pw, job.seed, job.spp,
                                              job.sppp if sppp is None else sppp, dots)[0]

    return attached(verts_cam.float().reshape(-1), rotations.float().reshape(-1))


def _vjp(job: RenderJob, verts_cam: Tensor, rotations: Tensor, pw: PixelWeights, g_cover: Tensor,
         dots: list | None = None):
    """Gradients of ``sum(channel 0) + sum(g_cover * coverage)`` of :func:`weighted_image`."""
    with torch.enable_grad():
        v = verts_cam.detach().requires_grad_(True)
        r = rotations.detach().requires_grad_(True)
        out = weighted_image(job, v, r, pw, dots=dots)
        total = out[..., 0].sum() + (out[..., 1] * g_cover).sum()
        gv, gr = torch.autograd.grad(total, [v, r], allow_unused=True)
    gv = torch.zeros_like(verts_cam) if gv is None else gv.to(verts_cam.dtype)
    gr = torch.zeros_like(rotations) if gr is None else gr.to(rotations.dtype)
    return gv, gr


def _detached_setup(job: RenderJob, verts_cam: Tensor, rotations: Tensor) -> None:
    job.activate(to_float(verts_cam))
    job.integrator.shading = replace(job.shading, rotations=to_float(rotations), normals=job.scene.vertex_normals)


class _FeatureImage(torch.autograd.Function):
    @staticmethod
    def forward(ctx, verts_cam: Tensor, rotations: Tensor, job: RenderJob) -> Tensor:
        _detached_setup(job, verts_cam, rotations)
        img = job.integrator.render_features(job.scene.scene, job.scene.sensor, job.seed, job.spp)
        job.gbuffer = _gbuffer(job)
        ctx.save_for_backward(verts_cam, rotations)
        ctx.job = job
        return _torch(img, tuple(img.shape))

    @staticmethod
    def backward(ctx, grad: Tensor):
        verts_cam, rotations = ctx.saved_tensors
        job: RenderJob = ctx.job
        C = grad.shape[-1] - 1
        g_feat, g_mask = grad[..., :C].float(), grad[..., C].float()
        # Off the object the feature is the background vector: its weighted value is g . beta.
        pw = pixel_weights(g_feat, g_feat @ job.background.float(), torch.ones_like(g_mask), use_max=False)
        return (*_vjp(job, verts_cam, rotations, pw, g_mask), None)


class _SimilarityImage(torch.autograd.Function):
    @staticmethod
    def forward(ctx, verts_cam: Tensor, rotations: Tensor, job: RenderJob, pw: PixelWeights, gain: Tensor) -> Tensor:
        _detached_setup(job, verts_cam, rotations)
        img, dots = job.integrator.render_weighted(job.scene.scene, job.scene.sensor, pw, job.seed, job.spp, 0)
        job.gbuffer = _gbuffer(job, pw)
        ctx.save_for_backward(verts_cam, rotations, gain)
        ctx.job, ctx.pw, ctx.dots = job, pw, dots
        return _torch(img, tuple(img.shape))

    @staticmethod
    def backward(ctx, grad: Tensor):
        verts_cam, rotations, gain = ctx.saved_tensors
        # Same samples, vertices and weights as the forward pass: its texel dot products still hold.
        pw = replace(ctx.pw, gain=to_float(gain * grad[..., 0].float()))
        return (*_vjp(ctx.job, verts_cam, rotations, pw, grad[..., 1].float(), ctx.dots), None, None, None)


def similarity_image(job: RenderJob, verts_cam: Tensor, rotations: Tensor, weights: Tensor, offset: Tensor,
                     gain: Tensor, use_max: bool) -> Tensor:
    """``g max(w.F', c)`` (or ``g w.F'``) on the object, ``g c`` off it, and the coverage: [H, W, 2]
    pixel averages, differentiable in ``verts_cam`` and ``rotations``.

    weights [H, W, C], offset [H, W], gain [H, W] (torch, constants). Also sets ``job.gbuffer``
    with the foreground decision ``hit & (w.F' > c)`` at the pixel centres.
    """
    pw = pixel_weights(weights, offset, gain, use_max)
    return _SimilarityImage.apply(verts_cam, rotations, job, pw, gain.detach().float())


def feature_image(job: RenderJob, verts_cam: Tensor, rotations: Tensor) -> Tensor:
    """Pixel-averaged features and coverage [H, W, C + 1], differentiable in both tensors; also
    sets ``job.gbuffer``."""
    return _FeatureImage.apply(verts_cam, rotations, job)


def gbuffer_arrays(job: RenderJob, verts_cam: Tensor, rotations: Tensor, pw: PixelWeights | None = None) -> dict:
    """Pixel-centre G-buffer as torch tensors (camera-frame normals), no gradients."""
    _detached_setup(job, verts_cam.detach(), rotations.detach())
    return _gbuffer(job, pw)


def _gbuffer(job: RenderJob, pw: PixelWeights | None = None) -> dict:
    """G-buffer of the scene as it is (see :func:`gbuffer_arrays`)."""
    out = job.integrator.render_gbuffer(job.scene.scene, job.scene.sensor, pw)
    H, W = job.scene.height, job.scene.width
    # Vector arrays convert as [components, H*W] (structure of arrays).
    res = {
        "hit": _torch(out["hit"], (H, W)).bool(),
        "uv": _torch(out["uv"], (2, H, W)).permute(1, 2, 0).float(),
        "normal": _torch(out["normal"], (3, H, W)).permute(1, 2, 0).float(),
        "depth": _torch(out["depth"], (H, W)).float(),
        "face": _torch(out["face"], (H, W)).long(),
    }
    if "foreground" in out:
        res["foreground"] = _torch(out["foreground"], (H, W)).bool()
    return res

