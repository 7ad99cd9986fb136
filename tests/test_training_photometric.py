"""Photometric randomisation of training images (ntdm.training.photometric)."""
import numpy as np
import pytest
import torch

from ntdm.training.config import TrainConfig
from ntdm.training.photometric import randomise_training_image


def _image():
    g = torch.Generator().manual_seed(0)
    return (torch.rand(3, 32, 40, generator=g) * 255).round() / 255


def test_probability_zero_leaves_the_image_itself():
    im = _image()
    assert randomise_training_image(im, 0.0, 0, 3, 5) is im


def test_a_draw_is_reproducible_and_depends_on_step_and_item():
    im = _image()
    a = randomise_training_image(im, 1.0, 0, 3, 5)
    b = randomise_training_image(im, 1.0, 0, 3, 5)
    c = randomise_training_image(im, 1.0, 0, 4, 5)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == im.shape and a.dtype == im.dtype and float(a.min()) >= 0 and float(a.max()) <= 1
    assert float((a - im).abs().mean()) > 0.01  # a real change of the pixels


def test_the_probability_is_the_fraction_of_images_changed():
    im = _image()
    changed = sum(randomise_training_image(im, 0.3, 1, step, 0) is not im for step in range(400))
    assert abs(changed / 400 - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 400)  # within 4 binomial s.d.


def test_a_bad_probability_is_refused():
    with pytest.raises(ValueError, match="photometric: expected a probability in"):
        TrainConfig(photometric=1.5)
