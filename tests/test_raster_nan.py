"""Raster backend: finite pose gradients where the polar uv is singular (regression test).

With template positions as the uv attribute, ``F'`` samples the texture at ``polar_uv(t)`` of the
interpolated template point t; ``acos(z / r)`` has an infinite derivative on the polar axis. In
float32, ``z / r`` rounds to exactly 1 up to ~2.4e-4 rad from the axis (``rho^2 / z^2`` below half
an ulp of 1), so a guard that only catches points within ~1e-5 rad of the axis (the one before
commit 5e28fd1) let samples a few 1e-4 rad away through and their NaN reached every pose
gradient: the "NaN pose gradients during an occluded fit (icosphere level 3)" inference reported
and skipped. Cameras looking down (or up) the polar axis put the pole, and so samples near it,
in view; every gradient must be finite there.
"""
import math

import pytest
import torch
import torch.nn.functional as F
from _inference_fixtures import EllipsoidShapes, smooth_texture
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)

from ntdm.camera import Camera
from ntdm.renderer import make_renderer

H, W, FOCAL = 32, 40, 180.0


@pytest.fixture(scope="module")
def scene():
    shapes = EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]), level=3)
    g = torch.Generator().manual_seed(0)
    fmap = F.normalize(torch.randn(16, H, W, generator=g), dim=0)
    bg = F.normalize(torch.randn(16, generator=g), dim=0)
    return shapes, smooth_texture(16), fmap, bg


# Near-polar views (elevation within 3e-3 rad of +-pi/2) with the principal point on a pixel
# corner, a pixel centre and in between; each of these gave NaN gradients with the old guard.
POSES = [
    (2.0, math.pi / 2 - 1e-3, 0.0, (0.5, 0.5)),
    (2.0, math.pi / 2 - 1e-3, 0.2, (0.25, 0.37)),
    (0.3, math.pi / 2 - 1e-3, 0.2, (0.5, 0.5)),
    (math.pi, math.pi / 2 - 1e-3, 0.0, (0.5, 0.0)),
    (0.3, math.pi / 2 - 3e-3, 0.0, (0.0, 0.0)),
    (2.0, math.pi / 2 - 3e-3, 0.0, (0.5, 0.0)),
]


@pytest.mark.parametrize("azimuth, elevation, theta, offset", POSES)
def test_similarity_gradients_are_finite_near_the_pole(scene, azimuth, elevation, theta, offset):
    shapes, tex, fmap, bg = scene
    a = torch.tensor([azimuth, elevation, theta], requires_grad=True)
    d = torch.tensor(5.0, requires_grad=True)
    z = torch.tensor([0.3, 0.6], requires_grad=True)
    cam = Camera(a[0], a[1], a[2], d, torch.tensor([W / 2 + offset[0], H / 2 + offset[1]]), H, W, FOCAL)
    out = make_renderer("raster", H, W).similarity(shapes(z), shapes.faces, shapes.template, tex, cam, fmap, bg)
    assert torch.isfinite(out.loss)
    out.loss.backward()
    for name, t in (("angles", a), ("distance", d), ("latent", z)):
        assert bool(torch.isfinite(t.grad).all()), f"{name} gradient {t.grad.tolist()}"
    assert float(a.grad.abs().sum()) > 0  # the pose does reach the loss
