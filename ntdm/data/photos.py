"""Real photos and textures that installed packages ship, and backgrounds made from them.

Sources (no download): scikit-image's ``skimage.data`` photos and
grey-level textures, scikit-learn's sample images (china, flower), matplotlib's grace_hopper.jpg.
The photos are split into two disjoint pools so that the OOD "context" subset shows backgrounds
never seen in training; the textures (plus procedural noise) give surface and occluder textures.
All images are HxWx3 uint8 RGB.
"""
from __future__ import annotations

import functools
import os

import cv2
import numpy as np

TRAIN_PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "china", "motorcycle_left", "grace_hopper")
HELDOUT_PHOTOS = ("flower", "hubble", "motorcycle_right", "immunohistochemistry")
TEXTURES = ("brick", "grass", "gravel")


@functools.lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """One shipped image by name (see TRAIN_PHOTOS, HELDOUT_PHOTOS, TEXTURES) as HxWx3 uint8."""
    import skimage.data as skd

    if name in ("china", "flower"):
        from sklearn.datasets import load_sample_image

        img = load_sample_image(f"{name}.jpg")
    elif name == "grace_hopper":
        import matplotlib

        path = os.path.join(matplotlib.get_data_path(), "sample_data", "grace_hopper.jpg")
        img = cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)
    elif name.startswith("motorcycle_"):
        left, right, _ = skd.stereo_motorcycle()
        img = left if name.endswith("left") else right
    elif name == "hubble":
        img = skd.hubble_deep_field()
    elif name in TEXTURES or name in ("astronaut", "chelsea", "coffee", "rocket", "immunohistochemistry"):
        img = getattr(skd, name)()
    else:
        raise ValueError(f"photo: unknown name {name!r}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, -1)
    return np.ascontiguousarray(img[..., :3].astype(np.uint8))


def random_crop(img: np.ndarray, height: int, width: int, rng: np.random.Generator,
                min_scale: float = 0.4) -> np.ndarray:
    """A random crop of at least ``min_scale`` of the shorter side, resized to height x width."""
    H, W = img.shape[:2]
    aspect = width / height
    s = rng.uniform(min_scale, 1.0)
    ch = int(min(H, W / aspect) * s)
    cw = int(ch * aspect)
    y0 = int(rng.integers(0, H - ch + 1))
    x0 = int(rng.integers(0, W - cw + 1))
    return cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (width, height), interpolation=cv2.INTER_AREA)


def colour_jitter(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter of a uint8 RGB image."""
    x = img.astype(np.float32) / 255.0
    x = x * rng.uniform(1 - 0.3 * strength, 1 + 0.3 * strength)
    mean = x.mean()
    x = (x - mean) * rng.uniform(1 - 0.3 * strength, 1 + 0.3 * strength) + mean
    grey = x.mean(-1, keepdims=True)
    x = grey + (x - grey) * rng.uniform(1 - 0.4 * strength, 1 + 0.4 * strength)
    hsv = cv2.cvtColor(np.clip(x, 0, 1), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-15, 15) * strength) % 360.0
    return (np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0, 1) * 255 + 0.5).astype(np.uint8)


def value_noise(height: int, width: int, rng: np.random.Generator, octaves: int = 3) -> np.ndarray:
    """Fractal value noise in [0, 1], HxW float32 (sum of upsampled random grids)."""
    out = np.zeros((height, width), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 1)
        grid = rng.random((cells, int(cells * width / height) + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    return np.clip((out - out.min()) / max(float(np.ptp(out)), 1e-6), 0, 1)


def procedural_texture(height: int, width: int, rng: np.random.Generator, kind: str | None = None) -> np.ndarray:
    """A colourful procedural texture: "noise" (two-colour fractal noise), "stripes" or "checker"."""
    kind = kind or str(rng.choice(["noise", "stripes", "checker"]))
    c0, c1 = rng.random(3), rng.random(3)
    if kind == "noise":
        t = value_noise(height, width, rng)
    elif kind == "stripes":
        ang, freq = rng.uniform(0, np.pi), rng.uniform(4, 20)
        yy, xx = np.mgrid[0:height, 0:width] / max(height, width)
        t = (np.sin(2 * np.pi * freq * (xx * np.cos(ang) + yy * np.sin(ang))) > 0).astype(np.float32)
    elif kind == "checker":
        n = rng.uniform(4, 14)
        yy, xx = np.mgrid[0:height, 0:width] / max(height, width)
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    else:
        raise ValueError(f"kind: expected noise, stripes or checker, got {kind!r}")
    img = c0[None, None] * (1 - t[..., None]) + c1[None, None] * t[..., None]
    return (img * 255 + 0.5).astype(np.uint8)


def background(height: int, width: int, rng: np.random.Generator, heldout: bool = False) -> np.ndarray:
    """A background: a random, flipped, colour-jittered crop of a photo (80 %) or a procedural
    texture (20 %). ``heldout`` draws from the OOD-context pool (held-out photos and the shipped
    brick/grass/gravel textures) instead."""
    if heldout:
        pool = HELDOUT_PHOTOS + TEXTURES
        img = random_crop(photo(str(rng.choice(pool))), height, width, rng, 0.3)
        if img[..., 0].std() < 1e-3 or np.allclose(img[..., 0], img[..., 1]):
            img = (img * rng.uniform(0.4, 1.0, 3)[None, None]).astype(np.uint8)  # tint grey textures
    elif rng.random() < 0.8:
        img = random_crop(photo(str(rng.choice(TRAIN_PHOTOS))), height, width, rng)
    else:
        img = procedural_texture(height, width, rng, "noise")
    if rng.random() < 0.5:
        img = img[:, ::-1]
    return colour_jitter(np.ascontiguousarray(img), rng)
