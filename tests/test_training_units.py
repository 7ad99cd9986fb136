"""Pieces of training: texture momentum update, background FIFO, loss, correspondence metric, artifacts."""
import math

import pytest
import torch
import torch.nn.functional as F

from ntdm.shading import polar_uv
from ntdm.training import FORMAT_VERSION, load_trained, save_trained
from ntdm.training.background import BackgroundBank
from ntdm.training.correspondence import correspondence_hits
from ntdm.training.loss import contrastive_loss
from ntdm.training.sampling import texel_uv, uv_to_sphere
from ntdm.training.textures import NeuralTextures


def _unit(*shape, seed=0):
    return F.normalize(torch.randn(*shape, generator=torch.Generator().manual_seed(seed)), dim=-1)


def test_textures_start_unit_and_equal_across_bins():
    tex = NeuralTextures(["a", "b"], n_bins=3, size=4, dim=5, generator=torch.Generator().manual_seed(0))
    assert tex.theta.shape == (2, 3, 4, 4, 5)
    assert torch.allclose(tex.theta.norm(dim=-1), torch.ones(2, 3, 4, 4))
    assert torch.equal(tex.theta[:, 0], tex.theta[:, 2])
    with pytest.raises(KeyError, match="'c'"):
        tex.texture("c")


def test_momentum_update_of_one_image_is_the_view_weighted_convex_step():
    tex = NeuralTextures(["a"], n_bins=2, size=3, dim=4, generator=torch.Generator().manual_seed(0))
    theta0 = tex.theta.clone()
    f = _unit(3, 3, 4, seed=1)
    alpha = torch.zeros(3, 3, 2)
    alpha[..., 0], alpha[..., 1] = 0.75, 0.25
    mask = torch.zeros(3, 3, dtype=torch.bool)
    mask[1, 2] = True
    up = tex.new_update()
    up.add(0, f, alpha, mask)
    up.apply(tex.theta, momentum=0.9)
    for b, a in ((0, 0.75), (1, 0.25)):
        w = 0.1 * a
        expected = F.normalize((1 - w) * theta0[0, b, 1, 2] + w * f[1, 2], dim=-1)
        assert torch.allclose(tex.theta[0, b, 1, 2], expected, atol=1e-6)
    unseen = ~mask
    assert torch.equal(tex.theta[0][:, unseen], theta0[0][:, unseen])


def test_momentum_update_of_a_batch_uses_the_mean_of_the_images_that_see_the_texel():
    tex = NeuralTextures(["a"], n_bins=1, size=2, dim=3, generator=torch.Generator().manual_seed(0))
    theta0 = tex.theta.clone()
    f1, f2 = _unit(2, 2, 3, seed=1), _unit(2, 2, 3, seed=2)
    alpha = torch.ones(2, 2, 1)
    m1 = torch.tensor([[True, True], [False, False]])
    m2 = torch.tensor([[True, False], [False, False]])
    up = tex.new_update()
    up.add(0, f1, alpha, m1)
    up.add(0, f2, alpha, m2)
    up.apply(tex.theta, momentum=0.9)
    both = F.normalize(0.9 * theta0[0, 0, 0, 0] + 0.1 * 0.5 * (f1[0, 0] + f2[0, 0]), dim=-1)
    one = F.normalize(0.9 * theta0[0, 0, 0, 1] + 0.1 * f1[0, 1], dim=-1)
    assert torch.allclose(tex.theta[0, 0, 0, 0], both, atol=1e-6)
    assert torch.allclose(tex.theta[0, 0, 0, 1], one, atol=1e-6)


def test_assign_sets_seen_texels_to_their_mean_feature():
    tex = NeuralTextures(["a"], n_bins=1, size=2, dim=3, generator=torch.Generator().manual_seed(0))
    theta0 = tex.theta.clone()
    f1, f2 = _unit(2, 2, 3, seed=1), _unit(2, 2, 3, seed=2)
    up = tex.new_update()
    mask = torch.tensor([[True, False], [False, False]])
    up.add(0, f1, torch.ones(2, 2, 1), mask)
    up.add(0, f2, torch.ones(2, 2, 1), mask)
    up.assign(tex.theta)
    assert torch.allclose(tex.theta[0, 0, 0, 0], F.normalize(f1[0, 0] + f2[0, 0], dim=-1), atol=1e-6)
    assert torch.equal(tex.theta[0, 0, 1], theta0[0, 0, 1])


def test_background_bank_is_a_fifo():
    bank = BackgroundBank(4, 2, torch.Generator().manual_seed(0))
    x = F.normalize(torch.arange(1, 13, dtype=torch.float32).view(6, 2), dim=-1)
    bank.push(x[:3])
    assert torch.allclose(bank.bank[:3], x[:3]) and int(bank.pointer) == 3
    bank.push(x[3:6])  # wraps: entries 3, 0, 1 are overwritten, oldest first
    assert torch.allclose(bank.bank, torch.stack([x[4], x[5], x[2], x[3]]))
    assert int(bank.pointer) == 2
    bank.push(torch.cat([x, x]))  # more than it holds: only the newest 4 survive
    assert {tuple(r) for r in bank.bank.round(decimals=5).tolist()} == {tuple(r) for r in x[2:].round(decimals=5).tolist()}


def test_loss_is_the_cross_entropy_of_the_positive_against_the_far_negatives():
    P, N, K, d, T = 3, 4, 2, 8, 0.07
    eye = torch.eye(d)
    f = eye[:P]  # unit features e_0..e_2
    alpha = torch.tensor([[0.5, 0.5]]).expand(P, 2)
    positive = f[:, None, :].expand(P, 2, d)  # both bins equal f: f.F' = 1
    negatives = eye[3:7][None].expand(2, N, d)  # orthogonal to every f: logit 0
    far = torch.tensor([[True, True, False, False]] * P)
    bg = eye[7:8].expand(K, d)
    loss = contrastive_loss(f, alpha, positive, negatives, far, None, bg, T)
    expected = -math.log(math.exp(1 / T) / (math.exp(1 / T) + 2 + K))  # 2 far negatives + K background
    assert abs(float(loss) - expected) < 1e-5
    # A near negative identical to the positive is masked out; a far one costs.
    negatives_same = negatives.clone()
    negatives_same[:, 2] = f[0]
    assert abs(float(contrastive_loss(f[:1], alpha[:1], positive[:1], negatives_same, far[:1], None, bg, T))
               - expected) < 1e-5
    far_same = far.clone()
    far_same[0, 2] = True
    assert float(contrastive_loss(f[:1], alpha[:1], positive[:1], negatives_same, far_same[:1], None, bg, T)) > 0.6


def test_loss_gradient_pulls_the_feature_towards_the_positive():
    d = 6
    f = _unit(1, d, seed=3).requires_grad_(True)
    pos = _unit(1, 1, d, seed=4)
    negs = _unit(1, 5, d, seed=5)
    loss = contrastive_loss(f, torch.ones(1, 1), pos, negs, torch.ones(1, 5, dtype=torch.bool), None,
                            _unit(3, d, seed=6), 0.07)
    loss.backward()
    step = F.normalize(f.detach() - 1e-3 * f.grad, dim=-1)
    assert float(step @ pos[0, 0]) > float(f.detach() @ pos[0, 0])


def test_uv_to_sphere_inverts_polar_uv():
    p = _unit(50, 3, seed=7)
    assert torch.allclose(uv_to_sphere(polar_uv(p)), p, atol=1e-5)


def test_correspondence_is_perfect_when_features_equal_their_texels_and_chance_is_the_tau_fraction():
    q, d = 16, 32
    texture = _unit(1, q, q, d, seed=8)
    # Pixels sit exactly at texel centres and carry those texels' features.
    rows, cols = torch.meshgrid(torch.arange(2, 14), torch.arange(3, 9), indexing="ij")
    uv = torch.stack([(cols + 0.5) / q, (rows + 0.5) / q], -1).float()
    feats = texture[0, rows, cols].permute(2, 0, 1)
    hit = torch.ones(rows.shape, dtype=torch.bool)
    alpha = torch.ones(*rows.shape, 1)
    ok, chance = correspondence_hits(feats, uv, hit, alpha, texture, tau=0.3)
    assert bool(ok.all())
    xyz = uv_to_sphere(texel_uv(q))
    p0 = uv_to_sphere(uv[0, 0])
    assert abs(float(chance[0]) - float(((xyz - p0).norm(dim=-1) < 0.3).float().mean())) < 1e-6
    # Features unrelated to the texture score about chance.
    ok_rand, _ = correspondence_hits(_unit(12, 6, d, seed=9).permute(2, 0, 1), uv, hit, alpha, texture, tau=0.3)
    assert float(ok_rand.float().mean()) < 0.3


def test_trained_model_round_trip_and_clear_errors(tmp_path):
    from ntdm.features import make_backbone

    torch.manual_seed(0)
    bb = make_backbone("resnet18", feature_dim=8, pretrained=False).eval()
    textures = {"car": _unit(2, 4, 4, 8, seed=1), "bus": _unit(2, 4, 4, 8, seed=2)}
    bg = _unit(5, 8, seed=3)
    save_trained(tmp_path, bb, textures, bg, temperature=5.0, config={"seed": 0})
    tm = load_trained(tmp_path)
    assert tm.categories == ["car", "bus"] and tm.stride == 8 and tm.temperature == 5.0
    assert torch.equal(tm.textures["bus"], textures["bus"]) and torch.equal(tm.background, bg)
    x = torch.rand(1, 3, 32, 40)
    with torch.no_grad():
        assert torch.allclose(tm.backbone(x), bb(x), atol=1e-6)
    payload = torch.load(tmp_path / "model.pt", weights_only=True)
    torch.save({**payload, "format_version": FORMAT_VERSION + 1}, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="format_version"):
        load_trained(tmp_path)
    torch.save({k: v for k, v in payload.items() if k != "background"}, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="background"):
        load_trained(tmp_path)
    with pytest.raises(FileNotFoundError, match="no trained model"):
        load_trained(tmp_path / "nothing")


def _dist(i, j):
    """Chebyshev distance of pixel (i, j) from the block rows 8..11, columns 10..13."""
    return torch.maximum(torch.maximum(8 - i, i - 11).clamp_min(0), torch.maximum(10 - j, j - 13).clamp_min(0))


def test_background_samples_keep_the_margin_from_the_object():
    """Every background feature comes from a pixel at least ``background_margin`` image pixels
    (Chebyshev distance, in fragment pixels) from the object; without margin, from any off pixel."""
    from ntdm.training import FAST, TrainConfig, Trainer
    from ntdm.training.views import View

    h, w = 20, 24
    hit = torch.zeros(h, w, dtype=torch.bool)
    hit[8:12, 10:14] = True
    # feature of pixel (i, j) encodes its coordinates, so a sample says where it came from
    ii, jj = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    f = torch.stack([ii, jj]).float()
    view = View(torch.zeros(h, w, 2), hit, torch.zeros(h, w, 7))
    for margin, radius in ((16, 4), (0, 0)):
        cfg = TrainConfig(**FAST).replace(feature_dim=2, background_margin=margin, background_per_image=500)
        trainer = Trainer.__new__(Trainer)
        trainer.config, trainer.device = cfg, torch.device("cpu")
        got = trainer._background_sample(f, view, torch.Generator().manual_seed(0))
        i, j = got[:, 0], got[:, 1]
        assert int(_dist(i, j).min()) == radius + 1
        assert got.shape[0] == min(500, int((_dist(ii, jj) > radius).sum()))
