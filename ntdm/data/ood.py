"""OOD-CV "weather" nuisances applied as image effects: fog, rain, snow and low light.

Each effect maps an HxWx3 uint8 RGB image to one of the same shape; strengths are drawn from
``rng`` so that the same seed gives the same image.
"""
from __future__ import annotations

import cv2
import numpy as np

from ntdm.data.photos import value_noise

WEATHER = ("fog", "rain", "snow", "low_light")


def _f(img: np.ndarray) -> np.ndarray:
    return img.astype(np.float32) / 255.0


def _u8(x: np.ndarray) -> np.ndarray:
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def fog(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Blend towards a bright grey veil with patchy density (no depth: a uniform-distance haze)."""
    H, W = img.shape[:2]
    density = rng.uniform(0.35, 0.65) * (0.6 + 0.4 * value_noise(H, W, rng))
    veil = rng.uniform(0.7, 0.9)
    return _u8(_f(img) * (1 - density[..., None]) + veil * density[..., None])


def rain(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Slanted motion-blurred streaks over a slightly darkened, low-contrast image."""
    H, W = img.shape[:2]
    drops = (rng.random((H, W)) < rng.uniform(0.004, 0.01)).astype(np.float32)
    length = int(rng.integers(7, 15))
    k = np.zeros((length, length), np.float32)
    k[:, length // 2] = 1.0 / length
    rot = cv2.getRotationMatrix2D((length / 2 - 0.5, length / 2 - 0.5), float(rng.uniform(-25, 25)), 1.0)
    k = cv2.warpAffine(k, rot, (length, length))
    streaks = np.clip(cv2.filter2D(drops, -1, k) * length * 0.6, 0, 1)
    base = _f(img) * 0.8 + 0.08
    return _u8(base * (1 - streaks[..., None] * 0.7) + 0.85 * streaks[..., None] * 0.7)


def snow(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Soft white flakes of two sizes plus a brightening haze."""
    H, W = img.shape[:2]
    flakes = np.zeros((H, W), np.float32)
    for p, sigma in ((rng.uniform(0.003, 0.008), 0.7), (rng.uniform(0.001, 0.003), 1.5)):
        dots = (rng.random((H, W)) < p).astype(np.float32)
        flakes += cv2.GaussianBlur(dots, (0, 0), sigma) * sigma * 6
    flakes = np.clip(flakes, 0, 1)
    base = _f(img) * 0.75 + 0.2
    return _u8(base * (1 - flakes[..., None]) + flakes[..., None])


def low_light(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Darken (gamma and gain), a cold tint, and shot noise as a dim camera would record."""
    x = _f(img) ** rng.uniform(1.3, 1.8) * rng.uniform(0.15, 0.35)
    x = x * np.array([0.85, 0.95, 1.1], np.float32)
    noise = rng.normal(0.0, 1.0, x.shape).astype(np.float32) * np.sqrt(x * 0.004 + 1e-5)
    return _u8(x + noise)


EFFECTS = {"fog": fog, "rain": rain, "snow": snow, "low_light": low_light}


def apply_weather(img: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """Apply the weather effect ``kind`` (one of WEATHER) to an HxWx3 uint8 image."""
    if kind not in EFFECTS:
        raise ValueError(f"kind: expected one of {WEATHER}, got {kind!r}")
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"img: expected HxWx3 uint8, got {img.shape} {img.dtype}")
    return EFFECTS[kind](img, rng)
