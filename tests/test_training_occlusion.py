"""Occlusion augmentation of training images (ntdm.training.occlusion): what it covers, what it
removes from the view, and that its draws are reproducible and off by default."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from ntdm.training import TrainConfig
from ntdm.training.occlusion import occlude_training_image
from ntdm.training.views import View

S = 4  # fragment stride
H, W = 96, 120


def _view() -> View:
    h, w = H // S, W // S
    hit = torch.zeros(h, w, dtype=torch.bool)
    hit[4:20, 5:25] = True
    g = torch.Generator().manual_seed(0)
    alpha = torch.rand(h, w, 7, generator=g) * hit[..., None]
    return View(torch.rand(h, w, 2, generator=g), hit, alpha)


def _image() -> torch.Tensor:
    levels = np.random.default_rng(1).integers(0, 256, (3, H, W)).astype(np.float32)
    return torch.from_numpy(levels) / 255.0  # uint8 levels, as the data loader gives them


def test_probability_zero_returns_the_inputs_untouched():
    img, v = _image(), _view()
    out, v2, ratio = occlude_training_image(img, v, S, 0.0, (0.2, 0.7), 0, 3, 5)
    assert out is img and v2 is v and ratio == 0.0


def test_an_occluded_image_loses_exactly_the_touched_fragments():
    img, v = _image(), _view()
    for step in range(6):
        out, v2, ratio = occlude_training_image(img, v, S, 1.0, (0.3, 0.6), 0, step, 2)
        assert 0.3 <= ratio <= 0.6
        changed = (out != img).any(0)  # occluder pixels that differ from the image (all but ties)
        touched = F.max_pool2d(changed.float()[None, None], S)[0, 0] > 0
        assert not bool((v2.hit & touched).any()), "a fragment with an occluder pixel stayed a positive"
        assert bool((v2.hit <= v.hit).all())
        removed = v.hit & ~v2.hit
        # The silhouette here is the hit mask's S x S blocks (H, W are multiples of S) and every
        # covered pixel lies in a removed fragment, so covered pixels <= removed * S^2: the removed
        # fragments are at least the covered fraction of the hit fragments (more where an occluder
        # covers a fragment only partly).
        assert int(removed.sum()) >= ratio * int(v.hit.sum()) - 1e-9
        assert bool((v2.alpha[~v2.hit] == 0).all()) and torch.equal(v2.alpha[v2.hit], v.alpha[v2.hit])
        assert torch.equal(v2.uv, v.uv)
        # the pasted pixels are uint8 levels, like the loader's
        assert torch.allclose(out * 255, (out * 255).round(), atol=1e-4)


def test_draws_depend_on_seed_step_and_item_only():
    img, v = _image(), _view()
    a = occlude_training_image(img, v, S, 1.0, (0.2, 0.7), 0, 4, 9)
    b = occlude_training_image(img.clone(), v, S, 1.0, (0.2, 0.7), 0, 4, 9)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1].hit, b[1].hit)
    others = [occlude_training_image(img, v, S, 1.0, (0.2, 0.7), *k)[0] for k in ((1, 4, 9), (0, 5, 9), (0, 4, 8))]
    assert all(not torch.equal(a[0], o) for o in others)


def test_the_probability_is_the_share_of_occluded_images():
    img, v = _image(), _view()
    hits = sum(occlude_training_image(img, v, S, 0.3, (0.2, 0.7), 0, step, 1)[2] > 0 for step in range(200))
    # binomial(200, 0.3): mean 60, sd 6.5; +-4 sd
    assert 34 <= hits <= 86


def test_a_tiny_object_trains_unoccluded_and_says_so():
    img, v = _image(), _view()
    tiny = torch.zeros_like(v.hit)
    tiny[10, 10] = True  # 16 pixels: too few to occlude
    v = View(v.uv, tiny, v.alpha * tiny[..., None])
    out, v2, ratio = occlude_training_image(img, v, S, 1.0, (0.2, 0.7), 0, 0, 0)
    assert ratio is None and out is img and v2 is v  # None: the trainer counts an occluder failure


def test_config_checks_and_json_round_trip():
    with pytest.raises(ValueError, match="occlusion: expected a probability"):
        TrainConfig(occlusion=1.5)
    with pytest.raises(ValueError, match="occlusion_band"):
        TrainConfig(occlusion_band=(0.7, 0.2))
    cfg = TrainConfig(occlusion=0.5, occlusion_band=(0.1, 0.4))
    again = TrainConfig(**json.loads(json.dumps(dataclasses.asdict(cfg))))
    assert again == cfg and again.occlusion_band == (0.1, 0.4)


def test_train_cli_parses_the_occlusion_flags():
    import argparse

    from ntdm.commands import train as train_cmd

    parser = argparse.ArgumentParser()
    train_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["train", "--data", "d", "--shapes", "s", "--out", "o", "--fast",
                              "--occlusion", "0.5", "--occlusion-band", "0.1,0.5"])
    cfg = train_cmd.config_from_args(args)
    assert cfg.occlusion == 0.5 and cfg.occlusion_band == (0.1, 0.5)
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--data", "d", "--shapes", "s", "--out", "o", "--occlusion-band", "0.1"])
