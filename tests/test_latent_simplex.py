"""The shape latent on the probability simplex (InferenceConfig.latent_simplex): the projection
against its defining property, and fits that keep z inside the span of the training CADs."""
import pytest
import torch
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import FitProblem, Hypothesis, optimize_many, project_to_simplex
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Target, augment_texture

H, W, FOCAL = 32, 40, 180.0


@pytest.mark.parametrize(("z", "expected"), [
    ([0.2, 0.3, 0.5], [0.2, 0.3, 0.5]),  # on the simplex: unchanged
    ([2.0, 0.0], [1.0, 0.0]),  # a vertex's extrapolation: back to the vertex
    ([0.5, 0.5, 0.5], [1 / 3, 1 / 3, 1 / 3]),  # the sum too large: shifted equally
    ([-1.0, 0.3, 0.2], [0.0, 0.55, 0.45]),  # a negative weight: clipped, the rest shifted
])
def test_known_projections(z, expected):
    assert torch.allclose(project_to_simplex(torch.tensor(z)), torch.tensor(expected), atol=1e-6)


def test_the_projection_is_the_nearest_point_of_the_simplex():
    """For y off the simplex, p = proj(y) lies on it and no point of the simplex is nearer to y:
    checked against 2000 random simplex points per row (Dirichlet) and every vertex."""
    g = torch.Generator().manual_seed(0)
    y = torch.randn(16, 6, generator=g, dtype=torch.float64) * 2.0
    p = project_to_simplex(y)
    assert (p >= 0).all() and torch.allclose(p.sum(-1), torch.ones(16, dtype=torch.float64), atol=1e-12)
    e = -torch.log(torch.rand(16, 2000, 6, generator=g, dtype=torch.float64))
    q = torch.cat([e / e.sum(-1, keepdim=True), torch.eye(6, dtype=torch.float64).expand(16, 6, 6)], dim=1)
    d_p = (p - y).norm(dim=-1)
    d_q = (q - y[:, None]).norm(dim=-1)
    assert (d_q >= d_p[:, None] - 1e-12).all()
    assert torch.allclose(project_to_simplex(p), p, atol=1e-12)  # idempotent


def _fit(simplex: bool):
    """Adam from subtype 1 on an image of the mesh at z = (1.6, 0): a shape past subtype 1, outside
    the span of the two subtypes (the second one stretches the other axes)."""
    shapes = EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.4, 0.0, 0.0], [-0.2, 0.3, 0.3]]))
    cam = Camera.from_pose(1.0, 0.35, 0.15, 5.3, H, W, focal=FOCAL)
    r = Renderers("raster").get(H, W)
    tex = smooth_texture(16)
    scene = make_scene(r, shapes, tex, cam, torch.tensor([1.6, 0.0]))
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.35), torch.tensor(0.15), torch.tensor(5.3),
                       cam.principal.clone(), shapes.one_hot(1), torch.ones(3))
    cfg = InferenceConfig(steps=40, converge_window=0, optimize_scale=False, latent_simplex=simplex)
    problem = FitProblem(r, shapes, augment_texture(tex), Target(scene.feature_map, scene.bank, "mean"), FOCAL, start)
    return optimize_many([problem], cfg)[0].result.z


def test_a_simplex_fit_keeps_the_latent_a_convex_combination():
    free, kept = _fit(False), _fit(True)
    assert float(free.sum()) > 1.05  # unconstrained, the fit extrapolates towards the image's shape
    assert (kept >= 0).all() and abs(float(kept.sum()) - 1.0) < 1e-6
    assert float(kept[0]) > 0.9  # the nearest shape of the span: subtype 1


def test_the_cli_flag_reaches_the_config():
    import argparse

    from ntdm.commands.infer import config_from_args, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    base = ["infer", "--data", "d", "--model", "m", "--shapes", "s", "--out", "o"]
    assert config_from_args(parser.parse_args([*base, "--latent-simplex"])).latent_simplex is True
    assert config_from_args(parser.parse_args(base)).latent_simplex is False
