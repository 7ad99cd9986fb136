"""``RasterRenderer``: the pure-PyTorch rasterization backend behind ``make_renderer("raster", H, W)``.

=================  =========  ==================================================================
Setting            Default    Meaning
=================  =========  ==================================================================
soft               True       soft silhouette (visibility gradients); False: hard z-buffer only
sigma              0.2        soft edge width, squared pixels of the output image
                              (``P_f = sigmoid(+-d^2 / sigma)``, blur radius ``3.03 sqrt(sigma)``)
gamma              1e-4       depth-softmax temperature of the colour blend (PyTorch3D's default)
z_near, z_far      1, 100     depth normalisation of that blend (PyTorch3D's BlendParams defaults)
faces_per_pixel    None       top-K faces per pixel (nearest in depth) in the soft silhouette;
                              None keeps every face within the blur radius (continuous forward)
cull_backfaces     False      soft silhouette from front faces only (ntdm.raster.soft)
supersample        1          s x s samples per pixel, box-filtered (s = 8 is the hard-forward
                              reference of the finite-difference comparisons)
temperature        5.0        view-bin softmax temperature T (ntdm.shading; a float or a one-element
                              tensor, which gets gradients)
chunk              2**21      face-pixel pairs processed at once (bounds the working memory)
closed             True       refuse open meshes (an edge of one face); False renders open
                              surfaces such as a single triangle (tests of the coverage)
=================  =========  ==================================================================

``sigma`` and ``faces_per_pixel`` were chosen by the gradient error against finite differences:
``docs/decisions/016-raster-soft-defaults.md``.

What comes out and how the soft mask enters it (per pixel; ``beta`` the background vector):

- ``mask`` = ``alpha``: the soft coverage (ntdm.raster.soft), or with ``soft=False`` the hard
  coverage of the pixel's s x s sample points (a step function of the vertices: a backward
  through it raises an error that says so);
- ``features`` = ``alpha * F_obj + (1 - alpha) * beta``: the object colour composited with the
  coverage over the background, i.e. the box average of ``F'`` on the object and ``beta`` off it
  when ``alpha`` is the exact coverage. ``F_obj`` is the depth-softmax blend of the faces near the
  pixel (soft) or the first hit's ``F'`` (hard);
- ``score`` (similarity) = ``alpha * max(f.F_obj, f.beta) + (1 - alpha) * f.beta`` (``mode="max"``;
  ``"plain"`` uses ``f.F_obj``), the same composite of the per-sample integrand, and ``loss = 1 -
  mean(score)`` over all H*W pixels; ``foreground = hit & (f.F_obj > f.beta)``;
- ``uv``, ``normal``, ``depth``, ``face`` (and ``hit``) come from a hard pass at the pixel centres.

Gradients: through ``alpha`` (soft only) for the visibility term and through the perspective-
correct barycentrics of ``F'`` (positions, smooth normals, view direction, uv) for the interior.
``F'`` is ``ntdm.shading.shade`` of the interpolated uv (or the polar uv of the interpolated
template position, ``ntdm.shading.surface_uv``), the interpolated smooth vertex normal
(``ntdm.shading.vertex_normals``) and the direction from the surface point towards the camera centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.raster import soft as soft_ops
from ntdm.raster.rasterize import DEFAULT_CHUNK, barycentrics, interpolate, pixel_centres, rasterize
from ntdm.renderer import (
    BackendRenderer,
    BackendSettings,
    GBuffer,
    RenderOutput,
    SimilarityOutput,
    batch_size,
    check_mode,
    render_background,
    unbatch,
)
from ntdm.settings import BOOL, OPTIONAL_POSITIVE_INT, POSITIVE_INT, POSITIVE_NUMBER, POSITIVE_SCALAR, setting
from ntdm.shading import TEMPERATURE, shade, surface_uv, vertex_normals


class _HardCoverage(torch.autograd.Function):
    """The hard (``soft=False``) mask, passed through; a backward through it raises a named error
    instead of torch's "does not require grad": a step function of the vertices has no gradient."""

    @staticmethod
    def forward(ctx, mask: Tensor, verts: Tensor) -> Tensor:
        return mask.clone()

    @staticmethod
    def backward(ctx, grad: Tensor):
        raise RuntimeError("raster backend with soft=False: the hard coverage mask has no gradient with respect "
                           "to the vertices (it is a step function of them); render with soft=True (the soft "
                           "silhouette) or the Mitsuba backend (the exact silhouette term) for silhouette gradients")


def _hard_mask(mask: Tensor, verts: Tensor) -> Tensor:
    """``mask``, made to refuse a backward when ``verts`` asks for gradients."""
    return _HardCoverage.apply(mask, verts) if verts.requires_grad and torch.is_grad_enabled() else mask

@dataclass(frozen=True)
class RasterSettings(BackendSettings):
    """Settings of :class:`RasterRenderer` (see the module docstring for their meaning)."""

    soft: bool = setting(True, BOOL)
    sigma: float = setting(0.2, POSITIVE_NUMBER)
    gamma: float = setting(1e-4, POSITIVE_NUMBER)
    faces_per_pixel: int | None = setting(None, OPTIONAL_POSITIVE_INT)
    cull_backfaces: bool = setting(False, BOOL)
    z_near: float = setting(1.0, POSITIVE_NUMBER)
    z_far: float = setting(100.0, POSITIVE_NUMBER)
    supersample: int = setting(1, POSITIVE_INT)
    temperature: float | Tensor = setting(TEMPERATURE, POSITIVE_SCALAR)
    chunk: int = setting(DEFAULT_CHUNK, POSITIVE_INT)
    closed: bool = setting(True, BOOL)

    def validate(self) -> None:
        if not self.z_near < self.z_far:
            raise ValueError(f"RasterSettings.z_near, z_far: expected 0 < z_near < z_far, "
                             f"got {self.z_near}, {self.z_far}")


@dataclass
class _Scene:
    """One call's geometry on a sample grid (the image, or its s x s supersampled version)."""

    verts: Tensor  # [B, V, 3] object frame
    faces: Tensor  # [F, 3] int64
    attr: Tensor  # [1, V, 2 or 3] uv or template positions
    normals: Tensor  # [B, V, 3]
    centre: Tensor  # [B, 3] camera centres
    pix: Tensor  # [B, V, 2] on the sample grid
    depth: Tensor  # [B, V]
    height: int  # of the sample grid
    width: int
    scale: int  # samples per pixel along each axis

    @property
    def batch(self) -> int:
        return self.verts.shape[0]

    @property
    def n_samples(self) -> int:
        return self.batch * self.height * self.width


class RasterRenderer(BackendRenderer):
    """Pure-PyTorch rasterizer with the interface of ntdm.renderer (see the module docstring)."""

    backend = "raster"
    Settings = RasterSettings

    @property
    def closed_meshes(self) -> bool:
        return self.settings.closed

    # ---- Public verbs ----

    def render(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        """Feature image [(B,) C, H, W], coverage [(B,) H, W] and the G-buffer of the textured mesh."""
        B = self.check_inputs(verts, faces, template, camera)
        self.check_texture(texture)
        C = texture.shape[-1]
        background = render_background(background, texture)
        scene = self._scene(verts, faces, template, camera)
        alpha, pidx, f_obj = self._coverage_and_colour(scene, texture)
        obj = torch.zeros(scene.n_samples, C, dtype=f_obj.dtype, device=f_obj.device).index_put((pidx,), f_obj)
        a = alpha.unsqueeze(-1)
        feat = a * obj + (1.0 - a) * background.to(obj)  # [N, C]
        feat = feat.view(scene.batch, scene.height, scene.width, C).permute(0, 3, 1, 2)
        features = self._box(feat)
        mask = self._box(alpha.view(scene.batch, 1, scene.height, scene.width))[:, 0]
        if not self.settings.soft:
            mask = _hard_mask(mask, verts)
        g = self._gbuffer(verts, faces, template, camera)
        return unbatch(B, RenderOutput(features, mask, g.uv, g.normal, g.depth, g.face))

    def similarity(self, verts: Tensor, faces: Tensor, template: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max",
                   foreground: bool = True, margin: float = 0.0) -> SimilarityOutput:
        """Per-pixel score ``alpha * max(f.F_obj, f.beta - margin) + (1 - alpha) * f.beta`` and the loss: the
        default composition of ntdm.renderer fused, and with the max taken per sample (so with
        ``supersample > 1`` inside the pixel average). The FG decision comes out of the same pass,
        so ``foreground=False`` changes nothing."""
        check_mode(mode, margin)
        B = self.check_inputs(verts, faces, template, camera)
        self.check_feature_map(feature_map, background, self.height, self.width)
        self.check_texture(texture, feature_map.shape[0])
        scene = self._scene(verts, faces, template, camera)
        alpha, pidx, f_obj = self._coverage_and_colour(scene, texture)
        s = scene.scale
        fmap = feature_map.to(f_obj)
        # The image feature of each sample is that of its pixel (nearest upsampling).
        pix = pixel_centres(pidx, scene.height, scene.width)
        rows = (pix[:, 1] - 0.5).long() // s
        cols = (pix[:, 0] - 0.5).long() // s
        f = fmap[:, rows, cols].T  # [P, C]
        dot_obj_sparse = (f * f_obj).sum(-1)
        dot_obj = torch.zeros(scene.n_samples, dtype=f_obj.dtype, device=f_obj.device).index_put((pidx,),
                                                                                              dot_obj_sparse)
        dot_bg = torch.einsum("chw,c->hw", fmap, background.to(fmap))  # [H, W]
        dot_bg_s = dot_bg.repeat_interleave(s, 0).repeat_interleave(s, 1).reshape(-1).repeat(scene.batch)
        obj_term = torch.maximum(dot_obj, dot_bg_s - margin if margin else dot_bg_s) if mode == "max" else dot_obj
        score_s = alpha * obj_term + (1.0 - alpha) * dot_bg_s
        grid = (scene.batch, 1, scene.height, scene.width)
        score = self._box(score_s.view(grid))[:, 0]
        mask = self._box(alpha.view(grid))[:, 0]
        with torch.no_grad():
            covered = self._box((alpha * dot_obj).view(grid))[:, 0]
            f_dot_obj = covered / mask.clamp_min(1e-12)
            hit = self._gbuffer(verts, faces, template, camera).hit
            foreground = hit & (f_dot_obj > dot_bg - margin)
        loss = 1.0 - score.mean(dim=(-2, -1))
        if not self.settings.soft:
            mask = _hard_mask(mask, verts)
        return unbatch(B, SimilarityOutput(score, foreground, mask, loss))

    def gbuffer(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> GBuffer:
        """uv, normal, depth, face and hit at the pixel centres (first hit; no gradients)."""
        B = self.check_inputs(verts, faces, template, camera)
        return unbatch(B, self._gbuffer(verts, faces, template, camera))

    # ---- Internals ----

    def _scene(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera,
               scale: int | None = None) -> _Scene:
        s = self.settings.supersample if scale is None else scale
        B = batch_size(verts, camera) or 1
        v = verts.float()
        v = v.expand(B, *v.shape[-2:]) if v.dim() == 2 else v.expand(B, -1, -1)
        cam = camera if s == 1 else camera.scaled(float(s))
        pix, depth = cam.project(v)
        pix, depth = pix.expand(B, -1, -1), depth.expand(B, -1)
        centre = camera.center().float().expand(B, 3)
        faces = faces.long()
        return _Scene(verts=v, faces=faces, attr=template.float().unsqueeze(0), normals=vertex_normals(v, faces),
                      centre=centre, pix=pix, depth=depth, height=self.height * s, width=self.width * s,
                      scale=s)

    def _surface(self, sc: _Scene, batch: Tensor, face: Tensor, bary: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Surface point [N, 3], unit normal [N, 3] and uv [N, 2] of fragments."""
        X = interpolate(sc.verts, sc.faces, batch, face, bary)
        n = F.normalize(interpolate(sc.normals, sc.faces, batch, face, bary), dim=-1)
        return X, n, surface_uv(interpolate(sc.attr, sc.faces, batch, face, bary))

    def _shade(self, sc: _Scene, texture: Tensor, batch: Tensor, face: Tensor, bary: Tensor) -> Tensor:
        """``F'`` [N, C] of fragments: texture at their uv, bins weighted by normal and view direction."""
        X, n, uv = self._surface(sc, batch, face, bary)
        d = F.normalize(sc.centre[batch] - X, dim=-1)
        return shade(texture, uv, n, d, self.settings.temperature)

    def _coverage_and_colour(self, sc: _Scene, texture: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(alpha [N_samples], pidx [P] samples with an object colour, F_obj [P, C])."""
        st = self.settings
        H, W = sc.height, sc.width
        if not st.soft:
            frag = rasterize(sc.pix, sc.depth, sc.faces, H, W, st.chunk)
            pidx = torch.nonzero(frag.hit.reshape(-1)).squeeze(1)
            b, f = pidx // (H * W), frag.face.reshape(-1)[pidx]
            bary = barycentrics(sc.pix, sc.depth, sc.faces, b, f, pixel_centres(pidx, H, W))
            return frag.hit.reshape(-1).to(texture.dtype), pidx, self._shade(sc, texture, b, f, bary)
        sigma = st.sigma * sc.scale ** 2  # settings are in output pixels, the grid in samples
        sp = soft_ops.soft_pairs(sc.pix, sc.depth, sc.faces, H, W, soft_ops.blur_radius(sigma),
                                 st.faces_per_pixel, st.chunk, st.cull_backfaces)
        x = soft_ops.coverage_logits(sc.pix, sc.faces, sp, H, W, sigma)
        alpha = soft_ops.coverage(x, sp.pixel, sc.n_samples)
        z = soft_ops.pair_depth(sc.pix, sc.depth, sc.faces, sp, H, W)
        idx, w = soft_ops.colour_weights(x, z, sp, sc.n_samples, st.z_near, st.z_far, st.gamma)
        b, f, p = sp.batch[idx], sp.face[idx], sp.pixel[idx]
        bary = barycentrics(sc.pix, sc.depth, sc.faces, b, f, pixel_centres(p, H, W), clip=True)
        colour = self._shade(sc, texture, b, f, bary) * w.unsqueeze(-1).to(texture.dtype)
        pidx, inverse = torch.unique(p, return_inverse=True)
        f_obj = torch.zeros(pidx.numel(), colour.shape[-1], dtype=colour.dtype, device=colour.device)
        return alpha.to(texture.dtype), pidx, f_obj.index_add(0, inverse, colour)

    def _gbuffer(self, verts: Tensor, faces: Tensor, template: Tensor, camera: Camera) -> GBuffer:
        with torch.no_grad():
            sc = self._scene(verts, faces, template, camera, scale=1)
            H, W, B = sc.height, sc.width, sc.batch
            frag = rasterize(sc.pix, sc.depth, sc.faces, H, W, self.settings.chunk)
            pidx = torch.nonzero(frag.hit.reshape(-1)).squeeze(1)
            b, f = pidx // (H * W), frag.face.reshape(-1)[pidx]
            bary = barycentrics(sc.pix, sc.depth, sc.faces, b, f, pixel_centres(pidx, H, W))
            _, n, t = self._surface(sc, b, f, bary)
            z = (bary * sc.depth[b.unsqueeze(1), sc.faces[f]]).sum(-1)  # depth is affine in X
            N = B * H * W
            uv_map = torch.zeros(N, 2, dtype=t.dtype, device=t.device).index_put((pidx,), t).view(B, H, W, 2)
            normal = torch.zeros(N, 3, dtype=n.dtype, device=n.device).index_put((pidx,), n).view(B, H, W, 3)
            depth = torch.zeros(N, dtype=z.dtype, device=z.device).index_put((pidx,), z).view(B, H, W)
            return GBuffer(uv_map, normal, depth, frag.face, frag.hit)

    def _box(self, x: Tensor) -> Tensor:
        """Box filter of the sample grid [B, C, H*s, W*s] down to pixels [B, C, H, W]."""
        s = self.settings.supersample
        return x if s == 1 else F.avg_pool2d(x, s)
