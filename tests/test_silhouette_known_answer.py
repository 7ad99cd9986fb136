"""Silhouette gradients of both backends against a closed-form answer.

A sphere of radius s at distance d, centred on the optical axis, projects to a disk of radius
rho = f s / sqrt(d^2 - s^2) pixels (its tangent cone), so its coverage is A = pi rho^2 pixels and

    dA/ds = 2 pi rho f d^2 / (d^2 - s^2)^(3/2).

The level-4 icosphere is inscribed in the unit sphere; its rim lies at most 1 - cos(3.5 deg / 2)
~ 0.05 % inside, so A and dA/ds hold for it to about 0.1 %. Three checks: the formula against
central differences of 8x8-supersampled hard coverage (the answer is right for this mesh), the
Mitsuba backend's projective-sampling gradient (unbiased: within 1 %), and the soft raster's
gradient, which is biased (its blurred coverage is not the box-filtered one): the README states
its error at the default sigma, and this test holds it to that statement.
"""
import math

import pytest
import torch
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)

from ntdm.camera import Camera
from ntdm.renderer import make_renderer
from ntdm.template import icosphere

H = W = 48
FOCAL, D = 60.0, 5.0  # rho = 12.2 px: the disk lies well inside the image


def _known() -> tuple[float, float]:
    rho = FOCAL / math.sqrt(D ** 2 - 1.0)
    return math.pi * rho ** 2, 2 * math.pi * rho * FOCAL * D ** 2 / (D ** 2 - 1.0) ** 1.5


def _coverage(renderer, s):
    t, f = icosphere(4)
    cam = Camera.from_pose(0.3, 0.2, 0.1, D, H, W, focal=FOCAL)
    return renderer.render(t * s, f, t, torch.ones(1, 4, 4, 1), cam, torch.zeros(1)).mask.sum()


def _gradient(renderer) -> tuple[float, float]:
    s = torch.tensor(1.0, requires_grad=True)
    area = _coverage(renderer, s)
    (g,) = torch.autograd.grad(area, s)
    return float(area.detach()), float(g)


def test_the_closed_form_matches_supersampled_coverage():
    area, slope = _known()
    hard = make_renderer("raster", H, W, soft=False, supersample=8)
    with torch.no_grad():
        a0 = float(_coverage(hard, torch.tensor(1.0)))
        # a step moving the rim by ~0.5 px: many 1/8-px sample rows change, the difference is smooth
        fd = float(_coverage(hard, torch.tensor(1.02)) - _coverage(hard, torch.tensor(0.98))) / 0.04
    assert a0 == pytest.approx(area, rel=0.005)
    assert fd == pytest.approx(slope, rel=0.01)


def test_mitsuba_silhouette_gradient_has_the_known_value():
    area, slope = _known()
    a, g = _gradient(make_renderer("mitsuba", H, W, spp=16))
    assert a == pytest.approx(area, rel=0.005)
    assert g == pytest.approx(slope, rel=0.01)  # measured: 0.1 % low


def test_soft_raster_silhouette_gradient_error_is_as_documented():
    # Measured at sigma = 0.2 (the default): 20 % low; the soft forward's own derivative is 17 %
    # low, so the bias is in the blurred coverage, not in autograd.
    _, slope = _known()
    _, g = _gradient(make_renderer("raster", H, W, soft=True))
    err = (g - slope) / slope
    assert -0.25 < err < -0.15, err
