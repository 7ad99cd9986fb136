"""Bad input to inference gets clear errors naming the argument or file."""
import pytest
import torch

from ntdm.inference.config import InferenceConfig
from ntdm.inference.pipeline import check_image


def test_image_too_small_for_the_stride():
    with pytest.raises(ValueError, match="too small for the feature stride 8"):
        check_image(torch.rand(3, 24, 64), 8)
    check_image(torch.rand(3, 32, 32), 8)


def test_image_shape_and_dtype():
    with pytest.raises(ValueError, match=r"expected a float tensor \[3, H, W\]"):
        check_image(torch.rand(1, 64, 64), 8)
    with pytest.raises(ValueError, match="floating-point"):
        check_image(torch.zeros(3, 64, 64, dtype=torch.uint8), 8)


def test_config_rejects_unknown_modes():
    with pytest.raises(ValueError, match="loss_mode"):
        InferenceConfig(loss_mode="nope")
    with pytest.raises(ValueError, match="latent_init"):
        InferenceConfig(latent_init="zeros")
    with pytest.raises(ValueError, match="prune_top"):
        InferenceConfig(prune_top=0)
    with pytest.raises(ValueError, match="classify"):
        InferenceConfig(classify="joint")


def test_config_round_trip():
    cfg = InferenceConfig(steps=7, betas=(0.3, 0.5), loss_mode="fg-only", classify="shared-pose")
    assert InferenceConfig.from_dict(cfg.to_dict()) == cfg


def test_model_of_another_version_or_missing_fields(tmp_path):
    from ntdm.inference.models import load_models

    torch.save({"format_version": 99}, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="format_version 99"):
        load_models(tmp_path, tmp_path)
    from ntdm.training.artifacts import FORMAT_VERSION

    torch.save({"format_version": FORMAT_VERSION, "textures": {}}, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="missing field"):
        load_models(tmp_path, tmp_path)
    with pytest.raises(FileNotFoundError, match="no trained model"):
        load_models(tmp_path / "nowhere", tmp_path)


def test_shard_parsing():
    from ntdm.inference.batch import parse_shard

    assert parse_shard("1/4") == (1, 4) and parse_shard(None) == (0, 1)
    for bad in ("4/4", "a/b", "1"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)


def test_upsampled_features_are_unit_and_the_stride_must_divide_the_backbones():
    from types import SimpleNamespace

    from ntdm.inference.pipeline import extract_features, inference_stride

    class Net(torch.nn.Module):  # stride-8 "backbone": unit features of an 8x8 average pooling
        def forward(self, x):
            f = torch.nn.functional.avg_pool2d(x, 8, ceil_mode=True)
            return torch.nn.functional.normalize(torch.cat([f, 1 - f], 1), dim=1)

    img = torch.rand(3, 40, 56)
    f8 = extract_features(Net(), img, 8)
    f4 = extract_features(Net(), img, 8, upsample=2)
    assert f8.shape == (6, 5, 7) and f4.shape == (6, 10, 14)
    assert torch.allclose(f4.norm(dim=0), torch.ones(10, 14), atol=1e-5)
    trained = SimpleNamespace(stride=8, config={})
    assert inference_stride(trained, InferenceConfig()) == 8
    assert inference_stride(trained, InferenceConfig(feature_stride=4)) == 4
    with pytest.raises(ValueError, match="feature_stride: expected a divisor of the backbone stride 8, got 3"):
        inference_stride(trained, InferenceConfig(feature_stride=3))


def test_starting_points_skip_poses_close_to_a_better_one():
    import math

    from ntdm.inference.init_grid import pose_grid
    from ntdm.inference.search import starting_points

    az, el, th = pose_grid(InferenceConfig())
    poses = torch.stack([az, el, th], -1)  # [144, 3]
    losses = torch.linspace(0, 1, 144 * 2).reshape(144, 2)  # best: pose 0 (latent 0, then 1), pose 1, ...
    assert starting_points(losses, poses, 1) == [(0, 0)]
    picks = starting_points(losses, poses, 3)
    assert len(picks) == 3 and picks[0] == (0, 0)
    assert all(li == 0 for _, li in picks)  # pose 0 at latent 1 is the same rotation: skipped
    from ntdm.camera import pose_rotation, rotation_error

    R = [pose_rotation(*poses[p]) for p, _ in picks]
    assert min(float(rotation_error(R[i], R[j])) for i in range(3) for j in range(i)) >= math.pi / 4
    with pytest.raises(ValueError, match="starts"):
        InferenceConfig(starts=0)


def test_flip_points_add_the_mirror_grid_pose_with_its_best_latent():
    import math

    from ntdm.camera import pose_rotation, rotation_error
    from ntdm.inference.init_grid import pose_grid
    from ntdm.inference.search import flip_points, starting_points

    az, el, th = pose_grid(InferenceConfig())  # 12 azimuths: a + pi is a grid azimuth
    poses = torch.stack([az, el, th], -1)
    losses = torch.linspace(0, 1, 144 * 2).reshape(144, 2)
    (start,) = starting_points(losses, poses, 1)
    a, e, t = poses[start[0]]
    mirror = pose_rotation(a + math.pi, e, t)
    j = next(i for i in range(144) if float(rotation_error(pose_rotation(*poses[i]), mirror)) < 1e-6)
    losses[j, 1] = -1.0  # the mirror pose's best latent is its second
    assert flip_points(losses, poses, [start]) == [(j, 1)]
    # a start that already is the mirror gets no second copy of it, nor of the pose it mirrors
    assert flip_points(losses, poses, [start, (j, 1)]) == []


def test_infer_flip_start_flag():
    from ntdm.cli import build_parser
    from ntdm.commands.infer import config_from_args

    parse = build_parser().parse_args
    base = ["infer", "--data", "D", "--model", "M", "--shapes", "S", "--out", "O"]
    cpu = config_from_args(parse(base))  # the CPU default: the flip start with its margin
    assert cpu.flip_start and cpu.flip_margin == 0.003
    paper = config_from_args(parse(base + ["--paper"]))
    assert not paper.flip_start and paper.flip_margin == 0.0
    assert config_from_args(parse(base + ["--paper", "--flip-start"])).flip_start
    assert not config_from_args(parse(base + ["--no-flip-start"])).flip_start
    assert not config_from_args(parse(base + ["--flip-start", "--no-flip-start"])).flip_start
    assert config_from_args(parse(base + ["--flip-margin", "0.01"])).flip_margin == 0.01
