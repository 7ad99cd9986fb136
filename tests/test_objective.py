"""The inference Objective (ntdm.inference.objective): the fg-only rule against a hand computation
on both backends, and one place for a new loss term.

fg-only scores ``alpha f.F'`` per pixel and nothing off the object, so its loss is
``1 - sum_i f_i . G_i / N`` with ``G = alpha F'`` the feature image rendered with a zero
background: linear in the rendering, so equal to float rounding for the raster backend and, with
the same samples (one seed), for Mitsuba. ``plain`` adds ``(1 - alpha) c`` per pixel, exactly.
"""
import pytest
import torch
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import FitProblem, Hypothesis, fit_categories, optimize_many
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.models import Renderers
from ntdm.inference.objective import LOSS_MODES, PIXEL_RULES, Objective, Target, augment_texture
from ntdm.inference.search import initial_search, search_from_maps
from ntdm.renderer import make_renderer

H, W, FOCAL = 32, 40, 180.0


@pytest.fixture(scope="module")
def shapes():
    return EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]))


def _camera(azimuth=1.0):
    return Camera.from_pose(azimuth, 0.35, 0.15, 5.3, H, W, focal=FOCAL)


def test_the_loss_modes_are_the_pixel_rules():
    assert LOSS_MODES == ("max", "plain", "fg-only") == tuple(PIXEL_RULES)
    with pytest.raises(ValueError, match="loss_mode"):
        Objective(Target(torch.ones(2, 4, 4), torch.ones(1, 2)), "nope")


@pytest.mark.parametrize("backend", ["raster", "mitsuba"])
def test_fg_only_loss_is_the_sum_over_covered_pixels(shapes, backend):
    settings = {"vary_seed": False, "seed": 3} if backend == "mitsuba" else {}
    r = make_renderer(backend, H, W, **settings)  # Mitsuba: the same samples in every call
    tex = smooth_texture(16)
    cam = _camera()
    # The occluder band gives object pixels whose feature opposes the texture (f.F' < 0).
    scene = make_scene(r, shapes, tex, cam, shapes.one_hot(2), occluder_frac=0.4)
    target = Target(scene.feature_map, scene.bank, "mean")
    verts = shapes(shapes.one_hot(1))  # not the image's shape: a partial match
    args = (r, verts, shapes.faces, shapes.template, augment_texture(tex), cam)
    fg = Objective(target, "fg-only")(*args)
    plain = Objective(target, "plain")(*args)

    with torch.no_grad():
        rend = r.render(verts, shapes.faces, shapes.template, tex, cam, background=torch.zeros(16))
    dots = (scene.feature_map * rend.features).sum(0)  # f . alpha F' per pixel
    assert float(fg.reconstruction) == pytest.approx(1.0 - float(dots.sum()) / (H * W), abs=2e-5)
    assert torch.equal(fg.total, fg.reconstruction) and fg.terms == {}
    untouched = rend.mask == 0
    assert 0 < int(untouched.sum()) < H * W
    assert float(fg.score[untouched].abs().max()) == 0.0  # no background term at all
    assert torch.allclose(plain.score - fg.score, (1.0 - fg.coverage) * target.clutter, atol=1e-5)
    # FG: object pixels matching the texture better than fg-only's zero background score.
    hit = r.gbuffer(verts, shapes.faces, shapes.template, cam).hit.bool()
    assert bool((fg.foreground <= hit).all())
    assert bool((hit & ~fg.foreground).any()) and bool(fg.foreground.any())
    if backend == "raster":  # FG decided on the pixel average: f.G / alpha > 0
        assert torch.equal(fg.foreground, hit & (dots > 0))


def test_a_term_added_in_objective_terms_reaches_every_caller(shapes, monkeypatch):
    """The direct search, the search from maps, Adam and the final re-score all see a term that
    is added in one place (Objective.terms): here a pull of the azimuth towards 3 rad."""
    rs = Renderers("raster")
    r = rs.get(H, W)
    tex = smooth_texture(16)
    cam = _camera()
    scene = make_scene(r, shapes, tex, cam, shapes.one_hot(2))
    target = Target(scene.feature_map, scene.bank, "mean")
    cfg = InferenceConfig(n_azimuth=12, n_elevation=2, n_theta=1, steps=9, converge_window=0,
                          search_dtype="float32")
    aug = augment_texture(tex)
    poses, latents = torch.stack(pose_grid(cfg), -1), initial_latents(shapes, "onehot")
    maps = rs.search_store(cfg).get("car", shapes, tex, cam, poses, latents, cfg.distance)
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.35), torch.tensor(0.15), torch.tensor(5.3),
                       cam.principal.clone(), shapes.one_hot(2), torch.ones(3))  # the true pose

    def run():
        direct = initial_search(r, shapes, aug, target, cam, cfg)
        cached = search_from_maps(maps, target, cam, cfg)[0]
        trace = optimize_many([FitProblem(r, shapes, aug, target, FOCAL, start)], cfg)[0]
        fit = fit_categories(r, {"car": shapes}, {"car": tex}, target, cam, cfg, {"car": direct})["car"]
        return direct[0], cached, trace, fit

    direct0, cached0, trace0, fit0 = run()
    assert set(fit0.loss_parts) == {"total", "reconstruction"}

    def pull(self, camera, scale=None, z=None):
        return {"pull": (camera.azimuth - 3.0).square()}

    monkeypatch.setattr(Objective, "terms", pull)
    direct1, cached1, trace1, fit1 = run()
    expected = (poses[:, 0] - 3.0).square()[:, None].expand_as(direct0)
    assert torch.allclose(direct1 - direct0, expected, atol=1e-5)
    assert torch.allclose(cached1 - cached0, expected, atol=1e-5)
    # Adam: the true pose is a minimum of the reconstruction loss; the pull moves it to 3 rad.
    assert abs(float(trace0.result.azimuth) - 1.0) < 0.03
    assert float(trace1.result.azimuth) - float(trace0.result.azimuth) > 0.05
    # The final re-score reports the term, and the fit's loss stays the reconstruction.
    a = float(fit1.result.azimuth)
    assert fit1.loss_parts["pull"] == pytest.approx((a - 3.0) ** 2, rel=1e-5)
    assert fit1.loss_parts["total"] == pytest.approx(fit1.loss_parts["reconstruction"] + (a - 3.0) ** 2, rel=1e-5)
    assert fit1.loss == fit1.loss_parts["reconstruction"]
