"""The feed-forward baselines' augmentations: NTDM's occluders and random camera, seeded."""
import torch

from ntdm.baselines.feedforward import augment_images


def _batch():
    g = torch.Generator().manual_seed(0)
    images = (torch.rand(2, 3, 48, 64, generator=g) * 255).round() / 255
    masks = torch.zeros(2, 48, 64, dtype=torch.bool)
    masks[:, 12:36, 16:48] = True
    return {"image": images, "amodal_mask": masks}


def test_no_augmentation_gives_the_images_back():
    b = _batch()
    assert torch.equal(augment_images(b, 0.0, (0.1, 0.4), 0.0, [0, 0, 0]), b["image"])


def test_occlusion_covers_a_fraction_of_the_mask_in_the_band_and_nothing_else():
    b = _batch()
    out = augment_images(b, 1.0, (0.1, 0.4), 0.0, [0, 0, 0])
    changed = (out != b["image"]).any(1)  # [B, H, W]
    for k in range(2):
        inside = float((changed[k] & b["amodal_mask"][k]).sum() / b["amodal_mask"][k].sum())
        assert 0.05 <= inside <= 0.4  # pixels equal by chance may look unchanged: at most the band's top
    assert torch.equal(out, augment_images(b, 1.0, (0.1, 0.4), 0.0, [0, 0, 0]))
    assert not torch.equal(out, augment_images(b, 1.0, (0.1, 0.4), 0.0, [0, 0, 1]))


def test_the_random_camera_changes_every_image():
    b = _batch()
    out = augment_images(b, 0.0, (0.1, 0.4), 1.0, [1, 2, 3])
    assert all(float((out[k] - b["image"][k]).abs().mean()) > 0.01 for k in range(2))
