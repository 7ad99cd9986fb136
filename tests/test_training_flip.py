"""Flip negatives (TrainConfig.flip_negatives): the flipped pose's view, the texel it names for each
positive, and the extra softmax term."""
import math

import pytest
import torch
import torch.nn.functional as F
from _inference_fixtures import EllipsoidShapes

from ntdm.camera import Camera
from ntdm.training import FAST, TrainConfig, Trainer
from ntdm.training.loss import contrastive_loss
from ntdm.training.sampling import texel_uv, uv_to_sphere
from ntdm.training.views import flipped_camera, prepare_views


def _sphere_views(cfg: TrainConfig):
    """A centred sphere seen from one pose: under the azimuth flip every pixel sees the point
    turned by pi about z, i.e. the same v and u + 1/2 (mod 1), and the silhouette is the same."""
    shapes = {"ball": EllipsoidShapes("ball", (0.6, 0.6, 0.6), torch.zeros(1, 3), level=3)}
    cam = Camera.from_pose(0.7, 0.3, 0.1, 5.0, 96, 120, focal=400.0)
    items = [{"category": "ball", "cad_index": 1, "camera": cam}]
    return prepare_views(items, shapes, "raster", cfg)[0]


def test_the_flipped_camera_turns_only_the_azimuth():
    cam = Camera.from_pose(0.7, 0.3, 0.1, 5.0, 96, 120, focal=400.0)
    flip = flipped_camera(cam)
    assert float(flip.azimuth) == pytest.approx(0.7 + math.pi)
    assert (flip.elevation, flip.theta, flip.distance) == (cam.elevation, cam.theta, cam.distance)
    assert torch.equal(flip.principal, cam.principal)


def test_views_carry_the_flip_only_when_asked():
    cfg = TrainConfig(**FAST)
    assert _sphere_views(cfg).flip is None
    view = _sphere_views(cfg.replace(flip_negatives=1.0))
    b = cfg.n_bins
    assert view.flip.shape == (*view.hit.shape, 4 + b)
    flip_hit = view.flip[..., 3] > 0.5
    assert int((flip_hit != view.hit).sum()) <= 2  # a sphere's silhouette does not change
    both = flip_hit & view.hit
    xyz = view.flip[..., :3][both]
    assert torch.allclose(xyz.norm(dim=-1), torch.ones(len(xyz)), atol=1e-5)
    # the flip's view coefficients sum to one where it hits and vanish where it misses
    assert torch.allclose(view.flip[..., 4:][both].sum(-1), torch.ones(int(both.sum())), atol=1e-5)
    assert float(view.flip[~flip_hit].abs().max()) == 0.0


def test_each_positive_names_the_texel_its_pixel_sees_under_the_flip():
    """Through image_to_surface's blend and the renormalisation: on the sphere the flip texel of
    texel (row, col) is (row, col + q/2 mod q), to within a texel (the blend of a 2x2 block and
    the mesh's facets), and it is always farther than tau."""
    cfg = TrainConfig(**FAST).replace(feature_dim=4, flip_negatives=2.0)
    view = _sphere_views(cfg)
    q = cfg.texture_size
    trainer = Trainer.__new__(Trainer)
    trainer.config, trainer.device = cfg, torch.device("cpu")
    trainer.texel_xyz = uv_to_sphere(texel_uv(q))
    f = torch.randn(cfg.feature_dim, *view.hit.shape, generator=torch.Generator().manual_seed(0))
    surf_f, surf_a, surf_flip, mask = trainer._surface(f, view)
    assert surf_flip is not None and surf_flip.shape == (q, q, 4 + cfg.n_bins)
    pos = mask.reshape(-1).nonzero()[:, 0]
    assert pos.numel() > 100
    tex = F.normalize(torch.randn(cfg.n_bins, q * q, cfg.feature_dim), dim=-1)
    alpha, texels, valid, weight = trainer._flip_negatives(pos, surf_flip.reshape(q * q, -1), tex)
    assert weight == 2.0 and texels.shape == (pos.numel(), cfg.n_bins, cfg.feature_dim)
    assert float(valid.float().mean()) > 0.9  # the flip sees every texel the true pose sees
    # recover each negative's texel index from its texels, then compare with the known answer
    flat = tex.reshape(cfg.n_bins, q * q, -1)[0]
    other = (texels[:, 0] @ flat.T).argmax(-1)
    row, col = pos // q, pos % q
    d_col = (other % q - (col + q // 2) % q).abs()
    d_col = torch.minimum(d_col, q - d_col)
    ok = valid & (other // q - row).abs().le(1) & d_col.le(1)
    assert float(ok.float().mean()) > 0.95
    assert torch.allclose(alpha[valid].sum(-1), torch.ones(int(valid.sum())), atol=1e-4)


def test_the_flip_negative_is_one_more_term_of_the_softmax_with_its_weight():
    g = torch.Generator().manual_seed(3)
    P, b, d, N, K = 5, 3, 8, 6, 4
    f = F.normalize(torch.randn(P, d, generator=g), dim=-1)
    alpha = torch.softmax(torch.randn(P, b, generator=g), -1)
    positive = F.normalize(torch.randn(P, b, d, generator=g), dim=-1)
    neg = F.normalize(torch.randn(b, N, d, generator=g), dim=-1)
    far = torch.ones(P, N, dtype=torch.bool)
    bank = F.normalize(torch.randn(K, d, generator=g), dim=-1)
    h_alpha = torch.softmax(torch.randn(P, b, generator=g), -1)
    h_tex = F.normalize(torch.randn(P, b, d, generator=g), dim=-1)
    valid = torch.tensor([True, True, False, True, True])
    T, w = 0.07, 3.0
    got = contrastive_loss(f, alpha, positive, neg, far, None, bank, T, (h_alpha, h_tex, valid, w))
    pos = torch.einsum("pb,pd,pbd->p", alpha, f, positive) / T
    others = torch.cat([torch.einsum("pb,pd,bnd->pn", alpha, f, neg), f @ bank.T], 1) / T
    hard = torch.einsum("pb,pd,pbd->p", h_alpha, f, h_tex) / T
    denom = torch.exp(pos) + torch.exp(others).sum(1) + w * torch.exp(hard) * valid
    want = -(pos - torch.log(denom)).mean()
    assert float(got) == pytest.approx(float(want), rel=1e-5)
    plain = contrastive_loss(f, alpha, positive, neg, far, None, bank, T)
    none_valid = contrastive_loss(f, alpha, positive, neg, far, None, bank, T,
                                  (h_alpha, h_tex, torch.zeros(P, dtype=torch.bool), w))
    assert float(none_valid) == pytest.approx(float(plain), rel=1e-6)
    assert float(got) > float(plain)  # a negative more can only raise the loss


@pytest.mark.parametrize("weight", [-1.0, float("inf"), float("nan")])
def test_a_bad_flip_weight_is_refused(weight):
    with pytest.raises(ValueError, match="TrainConfig.flip_negatives: expected a finite number >= 0"):
        TrainConfig(flip_negatives=weight)


def test_occlusion_keeps_the_flip_channels():
    from ntdm.training.occlusion import occlude_training_image

    cfg = TrainConfig(**FAST).replace(flip_negatives=1.0)
    view = _sphere_views(cfg)
    image = torch.rand(3, 96, 120, generator=torch.Generator().manual_seed(0))
    for step in range(20):
        _, out, ratio = occlude_training_image(image, view, 4, 1.0, (0.2, 0.5), 0, step, 0)
        if ratio > 0:
            break
    assert ratio > 0 and int(out.hit.sum()) < int(view.hit.sum())
    assert out.flip is view.flip


def test_a_training_step_with_flip_negatives_adds_a_term_and_changes_nothing_else():
    """On the training loop's scene: the same step with flip negatives draws the same samples (the
    flip adds no random draw), so its loss is the loss without them plus the flip terms, strictly
    larger; the texture update and the background samples are the same."""
    from test_training_loop import CATS, config, scene

    from ntdm.training.trainer import initial_textures

    tr, _, shapes = scene()
    item_cat = [CATS.index(it["category"]) for it in tr]
    idx = [0, 3, 4, 7]
    results = []
    for w in (0.0, 1.0):
        cfg = config(flip_negatives=w)
        views = prepare_views(tr, shapes, "raster", cfg)
        assert all((v.flip is not None) == (w > 0) for v in views)
        trainer = Trainer(cfg, list(CATS))
        initial_textures(trainer, tr, views, item_cat, list(range(len(tr))))
        with torch.no_grad():
            results.append(trainer.forward([tr[i]["image"] for i in idx], [views[i] for i in idx],
                                           [item_cat[i] for i in idx], idx, step=0))
    (plain, up0, bg0), (flip, up1, bg1) = results
    assert float(flip) > float(plain) + 1e-3
    assert torch.equal(up0.S, up1.S) and torch.equal(up0.A, up1.A) and torch.equal(bg0, bg1)


def test_the_train_and_demo_command_lines_set_the_flip_weight():
    import argparse

    from ntdm.cli import build_parser
    from ntdm.commands import train as train_cmd
    from ntdm.commands.demo import settings_from_args
    from ntdm.demo import DemoSettings

    parser = argparse.ArgumentParser()
    train_cmd.register(parser.add_subparsers())
    base = ["train", "--data", "d", "--shapes", "s", "--out", "o", "--fast"]
    assert train_cmd.config_from_args(parser.parse_args(base)).flip_negatives == 0.0
    assert train_cmd.config_from_args(parser.parse_args(base + ["--flip-negatives", "8"])).flip_negatives == 8.0
    assert DemoSettings().train_config(seed=0).flip_negatives == 0.0
    args = build_parser().parse_args(["demo", "--train-flip-negatives", "2.5"])
    assert settings_from_args(args).train_config(seed=0).flip_negatives == 2.5
