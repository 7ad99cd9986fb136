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


def test_config_round_trip():
    cfg = InferenceConfig(steps=7, betas=(0.3, 0.5))
    assert InferenceConfig.from_dict(cfg.to_dict()) == cfg


def test_model_of_another_version_or_missing_fields(tmp_path):
    from ntdm.inference.batch import load_models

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
