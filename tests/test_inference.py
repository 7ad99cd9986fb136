"""Render-and-compare inference on synthetic feature maps of a known mesh, texture and pose.

The target is the renderer's own feature rendering at the true pose (plus bank-like background
and, for the occluded case, a band of random unit features over 30 % of the object's box), so a
correct optimiser must find the true pose: the paper's tolerance pi/18, amodal IoU >= 0.9.
"""
import math

import pytest
import torch
from _inference_fixtures import EllipsoidShapes, FixedFeatures, make_scene, pose_error, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import fit_categories
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.objective import Target, augment_texture, clutter_scores
from ntdm.inference.search import initial_search
from ntdm.renderer import make_renderer

H, W, FOCAL = 32, 40, 180.0
TRUE = dict(azimuth=1.0, elevation=0.35, theta=0.15, distance=5.3)


@pytest.fixture(scope="module")
def shapes():
    return EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]))


def _camera(**pose):
    return Camera.from_pose(**pose, height=H, width=W, focal=FOCAL)


def _iou(renderer, shapes, fit, true_hit):
    h = fit.result
    gb = renderer.gbuffer(fit.verts, shapes.faces, shapes.template, h.camera(H, W, FOCAL))
    return float((gb.hit & true_hit).sum() / (gb.hit | true_hit).sum())


def test_pose_grid_is_the_papers_144():
    a, e, t = pose_grid(InferenceConfig())
    assert a.shape == (144,)
    assert sorted(set(round(math.degrees(x)) for x in e.tolist())) == [-30, 0, 30, 60]
    assert sorted(set(round(math.degrees(x)) for x in t.tolist())) == [-30, 0, 30]
    assert sorted(set(round(math.degrees(x)) for x in a.tolist())) == list(range(0, 360, 30))


def test_initial_latents(shapes):
    assert torch.equal(initial_latents(shapes, "onehot"), torch.eye(2))
    assert torch.allclose(initial_latents(shapes, "average"), torch.full((1, 2), 0.5))
    g = torch.Generator().manual_seed(3)
    r = initial_latents(shapes, "random", g)
    assert r.shape == (2, 2) and torch.allclose(r.sum(1), torch.ones(2)) and bool((r >= 0).all())


def test_clutter_score_is_best_bank_match():
    f = torch.nn.functional.normalize(torch.randn(5, 3, 4), dim=0)
    bank = torch.nn.functional.normalize(torch.randn(6, 5), dim=1)
    c = clutter_scores(f, bank, "max")
    assert torch.allclose(c[1, 2], (bank @ f[:, 1, 2]).max())
    m = clutter_scores(f, bank, "mean")
    beta = torch.nn.functional.normalize(bank.mean(0), dim=0)
    assert torch.allclose(m[0, 0], beta @ f[:, 0, 0])


def test_augmented_channel_gives_per_pixel_background(shapes):
    """The loss through the extra channel equals the paper's formula computed by hand."""
    r = make_renderer("raster", H, W)
    tex = smooth_texture(8)
    scene = make_scene(r, shapes, tex, _camera(**TRUE), shapes.one_hot(1))
    target = Target(scene.feature_map, scene.bank)
    out = r.similarity(shapes(shapes.one_hot(1)), shapes.faces, shapes.template, augment_texture(tex),
                       _camera(**TRUE), target.augmented, target.background)
    rend = r.render(shapes(shapes.one_hot(1)), shapes.faces, shapes.template, tex, _camera(**TRUE))
    off = out.mask < 1e-4  # pixels the object does not touch score the bank's best match
    assert torch.allclose(out.score[off], target.clutter[off], atol=1e-5)
    full = out.mask > 1 - 1e-4
    dot = (scene.feature_map * rend.features).sum(0)
    assert torch.allclose(out.score[full], torch.maximum(dot, target.clutter)[full], atol=1e-4)


def test_initial_search_ranks_the_true_pose_first(shapes):
    r = make_renderer("raster", H, W)
    tex = smooth_texture(16)
    pose = dict(azimuth=math.pi / 2, elevation=0.0, theta=0.0, distance=5.0)  # a grid point
    scene = make_scene(r, shapes, tex, _camera(**pose), shapes.one_hot(2))
    cfg = InferenceConfig(init_batch=64)
    losses, poses, latents = initial_search(r, shapes, augment_texture(tex), Target(scene.feature_map, scene.bank),
                                            _camera(**pose), cfg)
    assert losses.shape == (144, 2)
    p, k = divmod(int(losses.argmin()), 2)
    assert torch.allclose(poses[p], torch.tensor([math.pi / 2, 0.0, 0.0]), atol=1e-6) and k == 1


@pytest.mark.parametrize("backend", ["raster", "mitsuba"])
@pytest.mark.parametrize("occluded", [False, True])
def test_fit_recovers_pose_and_mask(shapes, backend, occluded):
    torch.manual_seed(0)
    r = make_renderer(backend, H, W)
    tex = smooth_texture(16)
    scene = make_scene(r, shapes, tex, _camera(**TRUE), shapes.one_hot(2), occluder_frac=0.3 if occluded else 0.0)
    cfg = InferenceConfig(steps=80, init_batch=72)
    target = Target(scene.feature_map, scene.bank)
    search = initial_search(r, shapes, augment_texture(tex), target, _camera(**TRUE), cfg)
    fit = fit_categories(r, {"car": shapes}, {"car": tex}, target, _camera(**TRUE), cfg, {"car": search})["car"]
    assert pose_error(fit, scene.camera) < math.pi / 18
    assert _iou(r, shapes, fit, scene.amodal) >= 0.9
    assert fit.loss <= fit.init_loss + 1e-6
    if occluded:  # the occluder band is explained as background, not as object
        fg_in_occ = (fit.foreground & scene.occluder).sum() / scene.occluder.sum()
        assert fg_in_occ < 0.2


def test_class_is_right_when_two_categories_compete(shapes):
    """Image of the 'car' model; the 'bus' model has another texture and shape: infer_image must
    pick car, with masks at image resolution that are consistent."""
    from ntdm.inference.models import Renderers
    from ntdm.inference.pipeline import infer_image
    from ntdm.training.artifacts import TrainedModel

    bus = EllipsoidShapes("bus", (0.3, 0.5, 0.4), torch.tensor([[0.1, 0.1, 0.0], [0.0, -0.1, 0.1]]))
    tex = {"car": smooth_texture(16, seed=0), "bus": smooth_texture(16, seed=1)}
    r = make_renderer("raster", H, W)
    pose = dict(azimuth=math.pi / 3, elevation=0.0, theta=0.0, distance=5.0)  # a point of the coarse grid
    scene = make_scene(r, shapes, tex["car"], _camera(**pose), shapes.one_hot(1))
    trained = TrainedModel(FixedFeatures(scene.feature_map), tex, scene.bank, ["car", "bus"], 5.0, 8)
    cfg = InferenceConfig(n_azimuth=6, n_elevation=1, elevation_range=(0.0, 0.0), n_theta=1, steps=10)
    cam_img = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 8 * H, 8 * W, focal=8 * FOCAL)
    res = infer_image(torch.rand(3, 8 * H, 8 * W), cam_img, trained, {"car": shapes, "bus": bus},
                      Renderers("raster"), cfg)
    assert res.category == "car"
    assert res.fits["car"].loss < res.fits["bus"].loss
    assert res.amodal_mask.shape == (8 * H, 8 * W)
    assert not bool((res.visible_mask & ~res.amodal_mask).any())
    assert bool((res.occlusion_mask == (res.amodal_mask & ~res.visible_mask)).all())
    pruned = infer_image(torch.rand(3, 8 * H, 8 * W), cam_img, trained, {"car": shapes, "bus": bus},
                         Renderers("raster"), InferenceConfig(**{**cfg.to_dict(), "prune_top": 1}))
    assert pruned.category == "car" and pruned.pruned == ["bus"] and set(pruned.fits) == {"car"}


def test_one_drjit_thread_makes_mitsuba_fits_reproducible_and_search_path_independent(shapes):
    """With one Dr.Jit thread (InferenceConfig.render_threads = 1, ntdm.set_threads(drjit=1))
    the Mitsuba backend's inference is deterministic: the same call twice gives the same pose,
    shape and loss bit for bit. And the fits restart their samples after the search
    (Renderers.restart_samples): a direct search, which renders every hypothesis, and a cached
    one, which renders none, pick the same grid pose here and then fit to the same result."""
    from ntdm.inference.models import Renderers
    from ntdm.inference.pipeline import infer_image
    from ntdm.threads import set_threads
    from ntdm.training.artifacts import TrainedModel

    tex = smooth_texture(16, seed=0)
    pose = dict(azimuth=math.pi / 3, elevation=0.0, theta=0.0, distance=5.0)  # a point of the grid
    scene = make_scene(make_renderer("raster", H, W), shapes, tex, _camera(**pose), shapes.one_hot(1))
    trained = TrainedModel(FixedFeatures(scene.feature_map), {"car": tex}, scene.bank, ["car"], 5.0, 8)
    cam_img = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 8 * H, 8 * W, focal=8 * FOCAL)
    base = dict(n_azimuth=6, n_elevation=1, elevation_range=(0.0, 0.0), n_theta=1, steps=8, converge_window=0,
                search_dtype="float32", search_margin=0)

    def run(search: str):
        renderers = Renderers("mitsuba")
        renderers.reseed(11)
        res = infer_image(torch.rand(3, 8 * H, 8 * W, generator=torch.Generator().manual_seed(0)), cam_img, trained,
                          {"car": shapes}, renderers, InferenceConfig(**base, search=search))
        h = res.fit.result
        return res.R, torch.cat([h.z, h.scale]), h.distance, res.fits["car"].loss, res.searches["car"].how

    with set_threads(drjit=1):
        first, again, direct = run("cached"), run("cached"), run("direct")
    assert first[4] == "cached" and direct[4] == "direct"
    for a, b in ((first, again), (first, direct)):
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and float(a[2]) == float(b[2]) and a[3] == b[3]
