"""Photometric randomisation of training images (off by default: the paper trains on the images
as they are).

With ``TrainConfig.photometric = p`` each training image is, with probability p at each step,
passed through a random camera: white balance (per-channel gains), exposure, contrast,
saturation and gamma, then sometimes a Gaussian blur (defocus), Gaussian sensor noise and a JPEG
re-encoding at a low quality. These are transformations of the image's own pixels, not new
assets: training sees no material, light, background or occluder it does not already have, so
an evaluation pipeline that shares none of those stays out of domain. What it buys is features
that depend less on the training renderer's colour and noise statistics.

Every draw comes from a generator seeded by (seed, step, image index) and a stream of its own,
so runs stay reproducible, resumable and independent of the process count, and a run with
``photometric = 0`` draws exactly what it did before the option existed.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from ntdm.io import to_numpy

_STREAM = 0x9A0C  # separates this generator from every other one seeded by (seed, step, item)


def random_camera(pixels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random photometric distortion of an HxWx3 uint8 RGB image -> HxWx3 uint8."""
    x = pixels.astype(np.float32) / 255.0
    x = x * rng.uniform(0.8, 1.2, 3).astype(np.float32)  # white balance
    x = x * np.float32(rng.uniform(0.6, 1.4))  # exposure
    mean = x.mean()
    x = (x - mean) * np.float32(rng.uniform(0.6, 1.4)) + mean  # contrast
    grey = x.mean(-1, keepdims=True)
    x = grey + (x - grey) * np.float32(rng.uniform(0.4, 1.5))  # saturation
    x = np.clip(x, 0.0, 1.0) ** np.float32(rng.uniform(0.7, 1.5))  # gamma
    if rng.random() < 0.5:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=float(rng.uniform(0.4, 1.5)))
    if rng.random() < 0.5:
        x = x + rng.normal(0.0, rng.uniform(0.01, 0.05), x.shape).astype(np.float32)
    out = (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(20, 91))])
        if ok:
            out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return out


def randomise_training_image(image: Tensor, probability: float, seed: int, step: int, item: int) -> Tensor:
    """Maybe distort one training image [3, H, W] in [0, 1] by :func:`random_camera`; unchanged
    (the same tensor) when the draw says no."""
    rng = np.random.default_rng([seed, step, item, _STREAM])
    if probability <= 0 or rng.random() >= probability:
        return image
    pixels = (to_numpy(image.permute(1, 2, 0)) * 255.0).round().clip(0, 255).astype(np.uint8)
    out = random_camera(pixels, rng)
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1))).to(image) / 255.0
