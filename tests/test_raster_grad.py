"""Raster backend gradients against finite differences of its own forward.

Interior terms (no silhouette in view): the hard forward is a smooth function of the vertices and
the pose (F' is continuous across interior edges: smooth normals, seam-free polar uv), so its
autograd gradient must equal central differences up to float32 rounding. Visibility terms: the
soft silhouette's gradient is compared with central differences of the 8x8-supersampled hard
coverage (the box-filtered pixel average it approximates): right sign and cosine >= 0.9.
"""
import math

import pytest
import torch
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)

from ntdm.camera import Camera
from ntdm.experiments.finite_diff import central_difference
from ntdm.renderer import make_renderer
from ntdm.template import icosphere

H, W = 30, 40


def _cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a * b).sum() / (a.norm() * b.norm()))


def _central(fn, x: torch.Tensor, h: float) -> torch.Tensor:
    """Central differences of ``fn`` at ``x`` (the package's one harness), shaped and typed as ``x``."""
    fd = central_difference(lambda e: fn(x + e.reshape(x.shape)), x.numel(), h, dtype=x.dtype)
    return fd.to(x.dtype).reshape(x.shape)


def _pose_camera(p: torch.Tensor, focal: float) -> Camera:
    return Camera.from_pose(p[0], p[1], p[2], p[3], H, W, focal=focal)


def test_interior_gradient_matches_finite_differences():
    torch.manual_seed(0)
    t, f = icosphere(3)
    # Bilinear lookups are only C0 (their derivative jumps at texel centres, for many pixels at
    # once when the pose moves); a smooth, finely sampled texture keeps those jumps below the FD's h.
    tex = torch.nn.functional.interpolate(torch.randn(7, 6, 6, 6), size=(128, 128), mode="bicubic",
                                          align_corners=False).permute(0, 2, 3, 1).contiguous()
    w = torch.randn(6, H, W)
    focal = 200.0  # the unit sphere's silhouette (radius ~41 px) lies outside the 30x40 image
    x = torch.tensor([0.3, 0.2, 0.1, 5.0, 0.0, 0.0, 0.0])
    facing = t @ (_pose_camera(x[:4], focal).center() / 5.0)
    bumps = torch.argsort(facing, descending=True)[torch.tensor([0, 7, 30])]  # near the view axis
    r = make_renderer("raster", H, W, soft=False)

    def loss(params: torch.Tensor) -> torch.Tensor:
        verts = t.clone()
        verts[bumps] = verts[bumps] * (1 + params[4:, None])  # radial vertex bumps
        out = r.render(verts, f, t, tex, _pose_camera(params[:4], focal))
        assert bool(out.mask.all())
        return (out.features * w).sum() / (H * W)

    xg = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(xg), xg)
    # The forward is only piecewise smooth (kinks where a pixel centre crosses a face edge or a
    # texel centre), so the step is small: 2e-4 rad moves the image by ~0.04 px.
    with torch.no_grad():
        fd = _central(loss, x, 2e-4)
    assert grad[4:].abs().min() > 1e-4  # every bump is in view and matters
    torch.testing.assert_close(grad, fd, rtol=0.05, atol=0.02 * float(fd.abs().max()))


def _coverage_setup():
    t, f = icosphere(3)
    focal = 3000.0 / 16
    rows = torch.arange(H).float()[:, None] + 0.5
    cols = torch.arange(W).float()[None] + 0.5
    weight = torch.exp(-((rows - 10) ** 2 + (cols - 26) ** 2) / 150.0)  # positive, off-centre
    return t, f, focal, weight


def _translate_scale(t: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return t * (0.3 * (1 + p[3])) + p[:3]


def test_soft_silhouette_gradient_points_like_the_supersampled_coverage():
    t, f, focal, weight = _coverage_setup()
    cam = Camera.from_pose(0.3, 0.2, 0.0, 5.0, H, W, focal=focal)
    tex, bg = torch.ones(1, 4, 4, 1), torch.zeros(1)
    soft = make_renderer("raster", H, W, soft=True)
    hard = make_renderer("raster", H, W, soft=False, supersample=8)

    def loss(r, p):
        return (r.render(_translate_scale(t, p), f, t, tex, cam, bg).mask * weight).sum()

    p = torch.zeros(4, requires_grad=True)
    (grad,) = torch.autograd.grad(loss(soft, p), p)
    # Steps that move the rim by ~0.5 px: many 1/8-px sample rows change, the FD stays smooth.
    h = 0.5 * 5.0 / focal
    with torch.no_grad():
        fd = _central(lambda q: loss(hard, q), torch.zeros(4), h)
    assert torch.equal(torch.sign(grad), torch.sign(fd)), (grad, fd)
    assert _cosine(grad, fd) >= 0.9, (grad, fd)


@pytest.mark.parametrize("seed", [0, 1])
def test_similarity_pose_gradient_points_like_the_supersampled_forward(seed):
    torch.manual_seed(seed)
    t, f, focal, _ = _coverage_setup()
    C = 8
    tex = torch.nn.functional.normalize(torch.randn(7, 8, 8, C), dim=-1)
    bg = torch.nn.functional.normalize(torch.randn(C), dim=0)
    fmap = torch.nn.functional.normalize(torch.randn(C, H, W) + 2 * tex[0, 2, 3][:, None, None], dim=0)
    verts = t * torch.tensor([0.35, 0.25, 0.2])
    soft = make_renderer("raster", H, W, soft=True)
    hard = make_renderer("raster", H, W, soft=False, supersample=8)

    def loss(r, p):
        return r.similarity(verts, f, t, tex, _pose_camera(p, focal), fmap, bg).loss

    x = torch.tensor([0.4 + seed, 0.3 - 0.2 * seed, 0.2 + 0.3 * seed, 5.0])
    xg = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(soft, xg), xg)
    # Steps that move the rim (~13 px from the centre) by ~0.4 px: the FD of the 1/8-px samples is smooth.
    with torch.no_grad():
        fd = torch.cat([_central(lambda q: loss(hard, torch.cat([q, x[3:]])), x[:3], 0.03),
                        _central(lambda q: loss(hard, torch.cat([x[:3], q])), x[3:], 0.1)])
    # Compare per unit of image motion: a radian of angle and a unit of distance move pixels differently.
    unit = torch.tensor([1.0, 1.0, 1.0, 5.0 / (0.3 * math.tau)])
    assert _cosine(grad * unit, fd * unit) >= 0.9, (grad, fd)


def test_soft_forward_is_continuous_and_its_gradient_matches_its_differences():
    # Every cut-off of the soft silhouette goes to 0 continuously (faces_per_pixel=None), so central
    # differences of the soft forward itself converge to its gradient; the residual (~5 %) comes from
    # the C0 kinks of clamped barycentrics and bilinear texels.
    torch.manual_seed(0)
    t, f = icosphere(3)
    h_, w_ = 40, 50
    cam = Camera.from_pose(0.3, 0.2, 0.1, 5.0, h_, w_, focal=187.5)
    tex = torch.nn.functional.interpolate(torch.randn(7, 4, 6, 6), size=(64, 64), mode="bicubic", align_corners=False)
    tex = torch.nn.functional.normalize(tex.permute(0, 2, 3, 1), dim=-1).contiguous()
    fmap = torch.nn.functional.normalize(torch.randn(4, h_, w_), dim=0)
    bg = torch.nn.functional.normalize(torch.randn(4), dim=0)
    r = make_renderer("raster", h_, w_)

    def loss(p):
        return r.similarity(t * 0.4 + p, f, t, tex, cam, fmap, bg, mode="plain").loss

    p = torch.zeros(3, requires_grad=True)
    (grad,) = torch.autograd.grad(loss(p), p)
    with torch.no_grad():
        fd = _central(loss, torch.zeros(3), 1e-3)
    assert float((grad - fd).norm() / fd.norm()) < 0.1, (grad, fd)
