"""The two classification rules of inference (separate fits, shared pose) and what evaluation
reports about them.

The scene makes the rules disagree by construction: two categories with the same texture; the
image shows car's CAD subtype 1 (a one-hot latent, where car's search starts), while bus's
average shape is exactly that shape and bus's one-hot shapes are far from it. Fitted separately
for a few steps car matches exactly and bus cannot get there: ``separate`` says car. Under the
best fit's camera with every class at its average latent, bus is the exact shape and car is not:
``shared-pose`` says bus.
"""
import json
import math

import numpy as np
import pytest
import torch
from _inference_fixtures import EllipsoidShapes, FixedFeatures, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.evaluation import ImageScore, summarize
from ntdm.inference.choice import shared_pose_losses
from ntdm.inference.config import InferenceConfig
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Target, augment_texture
from ntdm.inference.pipeline import infer_image
from ntdm.renderer import make_renderer

H, W, FOCAL = 32, 40, 180.0
POSE = dict(azimuth=math.pi / 3, elevation=0.0, theta=0.0, distance=5.0)  # a point of the grid below


@pytest.fixture(scope="module")
def world():
    car = EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.8, 0.0, 0.0], [0.0, 0.8, 0.0]]))
    # bus base = car's subtype 1, (0.5 * 1.8, 0.35, 0.3); its average latent (0.5, 0.5) adds 0.
    bus = EllipsoidShapes("bus", (0.9, 0.35, 0.3), torch.tensor([[0.3, -0.3, 0.0], [-0.3, 0.3, 0.0]]))
    assert torch.allclose(bus(bus.average_latent()), car(car.one_hot(1)), atol=1e-6)
    tex = smooth_texture(16, seed=0)
    r = make_renderer("raster", H, W)
    scene = make_scene(r, car, tex, Camera.from_pose(**POSE, height=H, width=W, focal=FOCAL), car.one_hot(1))
    return {"car": car, "bus": bus}, {"car": tex, "bus": tex.clone()}, scene


def _infer(world, classify, **changes):
    from ntdm.training.artifacts import TrainedModel

    shapes, tex, scene = world
    trained = TrainedModel(FixedFeatures(scene.feature_map), tex, scene.bank, ["car", "bus"], 5.0, 8)
    cfg = InferenceConfig(n_azimuth=6, n_elevation=1, elevation_range=(0.0, 0.0), n_theta=1, steps=3,
                          converge_window=0, classify=classify, **changes)
    cam_img = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 8 * H, 8 * W, focal=8 * FOCAL)
    return infer_image(torch.rand(3, 8 * H, 8 * W, generator=torch.Generator().manual_seed(0)), cam_img, trained,
                       shapes, Renderers("raster"), cfg)


def test_shared_pose_scores_every_class_at_its_average_shape(world):
    shapes, tex, scene = world
    r = make_renderer("raster", H, W)
    target = Target(scene.feature_map, scene.bank, "mean")
    losses = shared_pose_losses(r, shapes, tex, target, scene.camera, InferenceConfig())
    for c, model in shapes.items():  # independently: the renderer's similarity of that mesh
        out = r.similarity(model(model.average_latent(), torch.ones(3)), model.faces, model.template,
                           augment_texture(tex[c]), scene.camera, target.augmented, target.background)
        assert losses[c] == pytest.approx(float(out.loss), abs=1e-6)
    assert losses["bus"] < losses["car"] - 1e-3  # bus's average is the image's shape


def test_the_rules_disagree_and_the_configured_one_names_the_class(world, tmp_path):
    from ntdm.export.results import read_result, write_result

    sep, shared = _infer(world, "separate"), _infer(world, "shared-pose")
    for res in (sep, shared):
        assert (res.category_separate, res.category_shared_pose) == ("car", "bus")
        assert res.fits["car"].loss < res.fits["bus"].loss
        assert res.shared_pose_losses["bus"] < res.shared_pose_losses["car"]
        assert res.fit.category == "car"  # pose, shape and masks are the best fit's under either rule
    assert (sep.category, shared.category) == ("car", "bus")
    assert (sep.classify, shared.classify) == ("separate", "shared-pose")
    assert torch.allclose(sep.R, shared.R, atol=1e-6)
    assert abs(float(sep.fit.result.azimuth) - POSE["azimuth"]) < math.radians(5)

    shapes = world[0]
    img = np.zeros((8 * H, 8 * W, 3), np.uint8)
    rec = read_result(write_result(tmp_path, "img0", "L0", img, shared, shapes[shared.fit.category], "raster", 0, 3,
                                   export_mesh=False))
    assert (rec["category"], rec["category_separate"], rec["category_shared_pose"]) == ("bus", "car", "bus")
    assert rec["classify"] == "shared-pose" and set(rec["shared_pose_losses"]) == {"car", "bus"}
    assert json.loads(json.dumps(rec["losses"])) == pytest.approx({c: f.loss for c, f in shared.fits.items()})


def test_the_class_cost_rescores_the_comparison_and_leaves_the_fits(world, monkeypatch):
    """``class_bg_cost``: the categories are compared (pruning, shared pose) under another
    covered-background cost than the fits minimise; the fits, and the search maps they start
    from, are the same as without it."""
    import ntdm.inference.map_store as map_store

    renders = []
    real = map_store.render_search_maps
    monkeypatch.setattr(map_store, "render_search_maps", lambda *a, **k: renders.append(1) or real(*a, **k))
    base = _infer(world, "shared-pose")
    n_base = len(renders)
    charged = _infer(world, "shared-pose", class_bg_cost=0.5)
    assert len(renders) == 2 * n_base  # each run renders its maps once: the comparison reuses them
    for c in ("car", "bus"):  # the same fits, up to float32 reduction order (torch threads): 1e-6 of a 0.4 loss
        assert charged.fits[c].loss == pytest.approx(base.fits[c].loss, abs=1e-5)
        assert float(charged.fits[c].result.azimuth) == pytest.approx(float(base.fits[c].result.azimuth), abs=1e-4)
    assert torch.allclose(charged.R, base.R, atol=1e-4)
    # the shared-pose losses are those of the charged objective under the best fit's camera
    shapes, tex, scene = world
    h = charged.fit.result
    camera = h.camera(H, W, FOCAL)
    target = Target(scene.feature_map, scene.bank, "mean")
    r = make_renderer("raster", H, W)
    expected = shared_pose_losses(r, shapes, tex, target, camera, InferenceConfig(covered_bg_cost=0.5))
    assert charged.shared_pose_losses == pytest.approx(expected, abs=1e-6)
    uncharged = shared_pose_losses(r, shapes, tex, target, camera, InferenceConfig())
    assert base.shared_pose_losses == pytest.approx(uncharged, abs=1e-6)
    assert charged.shared_pose_losses["car"] > base.shared_pose_losses["car"] + 1e-3  # car's average shape misses


def test_pose_accuracy_over_correctly_classified_images():
    deg = math.radians
    scores = [ImageScore("a", "L0", "car", deg(5), correct=True, correct_shared_pose=False),
              ImageScore("b", "L0", "car", deg(50), correct=True, correct_shared_pose=True),
              ImageScore("c", "L0", "car", deg(10), correct=False, correct_shared_pose=True),
              ImageScore("d", "L0", "car", float("nan"), correct=True, correct_shared_pose=True)]
    m = summarize(scores)
    assert m["acc_pi6"] == pytest.approx(2 / 4)  # every image, the misclassified one's pose included
    assert m["n_correct_cls"] == 3
    assert m["acc_pi6_correct_cls"] == pytest.approx(1 / 3)  # a of a, b, d (d failed: pi)
    assert m["cls_acc"] == pytest.approx(3 / 4) and m["cls_acc_shared_pose"] == pytest.approx(3 / 4)
    none = summarize([ImageScore("a", "L0", "car", 0.1)])  # a method that does not classify
    assert none["acc_pi6_correct_cls"] is None and none["n_correct_cls"] is None
    assert none["cls_acc_shared_pose"] is None
    wrong = summarize([ImageScore("a", "L0", "car", 0.1, correct=False)])
    assert wrong["n_correct_cls"] == 0 and wrong["acc_pi6_correct_cls"] is None
