"""The coverage cost (ntdm.inference.coverage): its estimate against a loop, what it corrects
(on pure clutter a larger silhouette gains more, and the corrected gain does not grow with it),
and its place in the category comparison of infer_image."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from _inference_fixtures import EllipsoidShapes, FixedFeatures, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference import coverage
from ntdm.inference.config import InferenceConfig, cpu_config
from ntdm.inference.coverage import chance_gain
from ntdm.renderer import make_renderer

H, W, FOCAL = 32, 40, 180.0


def test_chance_gain_is_the_mean_over_pairs_of_uncovered_and_covered_pixels():
    g = torch.Generator().manual_seed(0)
    C, h, w = 5, 4, 6
    f = F.normalize(torch.randn(C, h, w, generator=g), dim=0)
    rendered = F.normalize(torch.randn(C, h, w, generator=g), dim=0)
    clutter = 0.2 * torch.randn(h, w, generator=g)
    alpha = torch.zeros(h, w)
    alpha[1:3, 2:5] = 1.0
    alpha[0, 0] = 0.3  # partly covered: neither set
    total, n = 0.0, 0
    fn, rn, cn, an = f.numpy(), rendered.numpy(), clutter.numpy(), alpha.numpy()
    for p in np.ndindex(h, w):
        if an[p] >= 1e-3:
            continue
        for q in np.ndindex(h, w):
            if an[q] <= 0.5:
                continue
            total += max(float(fn[:, p[0], p[1]] @ rn[:, q[0], q[1]]) - float(cn[p]), 0.0)
            n += 1
    assert n == (h * w - 7) * 6
    assert float(chance_gain(f, clutter, rendered, alpha)) == pytest.approx(total / n, rel=1e-5)
    assert float(chance_gain(f, clutter, rendered, torch.zeros(h, w))) == 0.0  # nothing covered
    assert float(chance_gain(f, clutter, rendered, torch.ones(h, w))) == 0.0  # nothing uncovered


def test_on_pure_clutter_the_corrected_gain_does_not_grow_with_the_covered_area():
    """An image of clutter only (random unit features, clutter score of the bank mean): the Eq. 6
    gain sum(max(f.F' - c, 0)) over the covered pixels grows with the silhouette's area; minus
    gamma per covered pixel it stays near zero for a small and a large silhouette alike (within
    4 standard errors of its per-pixel terms)."""
    g = torch.Generator().manual_seed(1)
    C, h, w = 16, 40, 50
    f = F.normalize(torch.randn(C, h, w, generator=g), dim=0)
    clutter = torch.einsum("c,chw->hw", F.normalize(torch.randn(C, generator=g), dim=0), f)
    rendered = F.normalize(torch.randn(C, h, w, generator=g), dim=0)
    raw, corrected = [], []
    for size in (8, 24):
        alpha = torch.zeros(h, w)
        alpha[5:5 + size, 5:5 + size] = 1.0
        on = alpha > 0.5
        gains = ((f * rendered).sum(0) - clutter).clamp_min(0)[on]
        gamma = chance_gain(f, clutter, rendered, alpha)
        raw.append(float(gains.sum()))
        terms = gains - gamma
        corrected.append(float(terms.sum()))
        assert abs(float(terms.mean())) < 4 * float(terms.std()) / math.sqrt(terms.numel())
    assert raw[1] > 5 * raw[0]  # 9x the pixels: the uncorrected gain grows with the area


def test_coverage_cost_enters_the_category_comparison(monkeypatch):
    """infer_image ranks the categories by initial loss + coverage cost when asked: a cost far
    above the loss gap makes the image's own category lose the pruning, and the result records
    the costs; without the setting, or under a loss mode other than "max", none is charged or
    recorded and the true category wins."""
    from ntdm.inference.models import Renderers
    from ntdm.inference.pipeline import infer_image
    from ntdm.training.artifacts import TrainedModel

    car = EllipsoidShapes("car", (0.6, 0.3, 0.25), torch.tensor([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0]]))
    bus = EllipsoidShapes("bus", (0.3, 0.5, 0.4), torch.tensor([[0.1, 0.1, 0.0], [0.0, -0.1, 0.1]]))
    tex = {"car": smooth_texture(16, seed=0), "bus": smooth_texture(16, seed=1)}
    r = make_renderer("raster", H, W)
    cam = Camera.from_pose(math.pi / 3, 0.0, 0.0, 5.0, H, W, focal=FOCAL)
    scene = make_scene(r, car, tex["car"], cam, car.one_hot(1))
    trained = TrainedModel(FixedFeatures(scene.feature_map), tex, scene.bank, ["car", "bus"], 5.0, 8)
    cfg = InferenceConfig(n_azimuth=6, n_elevation=1, elevation_range=(0.0, 0.0), n_theta=1, steps=2, prune_top=1)
    cam_img = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 8 * H, 8 * W, focal=8 * FOCAL)
    image = torch.rand(3, 8 * H, 8 * W)
    shapes = {"car": car, "bus": bus}

    def costs(res) -> dict:
        return {c: s.coverage_cost for c, s in res.searches.items()}

    plain = infer_image(image, cam_img, trained, shapes, Renderers("raster"), cfg)
    assert plain.category == "car" and costs(plain) == {"car": None, "bus": None}

    real = infer_image(image, cam_img, trained, shapes, Renderers("raster"),
                       InferenceConfig(**{**cfg.to_dict(), "coverage_cost": True}))
    assert set(costs(real)) == {"car", "bus"} and all(v >= 0 for v in costs(real).values())
    assert real.category == "car"  # the true category's gains are real, not chance
    plain_mode = infer_image(image, cam_img, trained, shapes, Renderers("raster"),
                             InferenceConfig(**{**cfg.to_dict(), "coverage_cost": True, "loss_mode": "plain"}))
    assert costs(plain_mode) == {"car": None, "bus": None}  # the cost prices the max rule only: nothing charged

    calls = []

    def rigged(renderer, model, *args):
        calls.append(model.category)
        return (10.0 if model.category == "car" else 0.0), 0.0, 0.0

    monkeypatch.setattr("ntdm.inference.pipeline.best_hypothesis_cost", rigged)
    res = infer_image(image, cam_img, trained, shapes, Renderers("raster"),
                      InferenceConfig(**{**cfg.to_dict(), "coverage_cost": True}))
    assert sorted(calls) == ["bus", "car"]
    assert res.category == "bus" and res.pruned == ["car"] and costs(res) == {"car": 10.0, "bus": 0.0}


def test_the_cpu_default_charges_coverage_and_the_paper_does_not():
    from ntdm.cli import build_parser
    from ntdm.commands.infer import config_from_args

    assert cpu_config().coverage_cost and not InferenceConfig().coverage_cost
    parse = build_parser().parse_args
    base = ["infer", "--data", "D", "--model", "M", "--shapes", "S", "--out", "O"]
    assert config_from_args(parse(base)).coverage_cost
    assert not config_from_args(parse(base + ["--no-coverage-cost"])).coverage_cost
    assert not config_from_args(parse(base + ["--paper"])).coverage_cost
    assert config_from_args(parse(base + ["--paper", "--coverage-cost"])).coverage_cost
    assert coverage.UNCOVERED < coverage.COVERED
