"""Occluders pasted over an object, as Occluded PASCAL3D+ builds its occlusion levels.

Occluded PASCAL3D+ (FGL1-3) covers 20-40 %, 40-60 % and 60-80 % of the object's area with
pasted occluders. Here an occluder is a photo patch or a textured random shape (a random
polygon or ellipse filled with a procedural texture or a photo crop), placed on a random point of
the object; occluders are added until the covered fraction of the amodal mask reaches a target
drawn inside the level's band, and a candidate that would overshoot the band is rejected.
"""
from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from ntdm.data.photos import TEXTURES, TRAIN_PHOTOS, colour_jitter, photo, procedural_texture, random_crop

BANDS = {"L1": (0.2, 0.4), "L2": (0.4, 0.6), "L3": (0.6, 0.8)}


def shape_mask(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A random convex-ish polygon or an ellipse filling an h x w box, uint8 {0, 1}."""
    m = np.zeros((h, w), np.uint8)
    if rng.random() < 0.5:
        cv2.ellipse(m, (w // 2, h // 2), (max(w // 2, 1), max(h // 2, 1)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    else:
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.6, 1.0, n)
        pts = np.stack([w / 2 * (1 + rad * np.cos(ang)), h / 2 * (1 + rad * np.sin(ang))], -1)
        cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    return m


def _patch(h: int, w: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One occluder: (HxWx3 uint8 pixels, HxW bool mask)."""
    kind = rng.random()
    if kind < 0.4:  # photo patch with a rectangular or shaped outline
        pix = random_crop(photo(str(rng.choice(TRAIN_PHOTOS))), h, w, rng, 0.15)
        mask = np.ones((h, w), np.uint8) if rng.random() < 0.5 else shape_mask(h, w, rng)
    elif kind < 0.8:
        pix = procedural_texture(h, w, rng)
        mask = shape_mask(h, w, rng)
    else:
        pix = random_crop(photo(str(rng.choice(TEXTURES))), h, w, rng, 0.2)
        pix = (pix * rng.uniform(0.3, 1.0, 3)[None, None]).astype(np.uint8)
        mask = shape_mask(h, w, rng)
    return colour_jitter(pix, rng, 0.5), mask.astype(bool)


def occlude(image: np.ndarray, amodal: np.ndarray, band: tuple[float, float], rng: np.random.Generator,
            max_tries: int = 400, patch: Callable[[int, int, np.random.Generator], tuple[np.ndarray, np.ndarray]] = _patch,
            ) -> tuple[np.ndarray, np.ndarray, float]:
    """Paste occluders until the covered fraction of ``amodal`` lies in ``band`` = (lo, hi).

    ``patch(h, w, rng)`` draws one occluder (h x w x 3 uint8 pixels, h x w bool mask); the default
    is the benchmark's mix above (training's occlusion augmentation passes its own).

    Returns (occluded image HxWx3 uint8, occluder mask HxW bool, covered fraction). Raises
    RuntimeError when the band cannot be reached (an empty or 1-pixel object).
    """
    lo, hi = band
    if not 0 <= lo < hi <= 1:
        raise ValueError(f"band: expected 0 <= lo < hi <= 1, got {band}")
    area = int(amodal.sum())
    if area < 20:
        raise RuntimeError(f"occlude: the object covers only {area} pixels, too few to occlude")
    margin = 0.15 * (hi - lo)
    target = rng.uniform(lo + margin, hi - margin)
    H, W = amodal.shape
    rows, cols = np.nonzero(amodal)
    bh, bw = int(np.ptp(rows)) + 1, int(np.ptp(cols)) + 1
    out, occ = image.copy(), np.zeros((H, W), bool)
    ratio = 0.0
    for _ in range(max_tries):
        if ratio >= target:
            break
        # smaller occluders as the target comes near, so that the last one rarely overshoots
        scale = rng.uniform(0.25, 0.7) * min(1.0, 0.35 + 2.0 * (target - ratio))
        h = max(4, int(bh * scale * rng.uniform(0.6, 1.4)))
        w = max(4, int(bw * scale * rng.uniform(0.6, 1.4)))
        k = int(rng.integers(rows.size))
        y0, x0 = rows[k] - h // 2, cols[k] - w // 2
        pix, m = patch(h, w, rng)
        ys, xs = slice(max(y0, 0), min(y0 + h, H)), slice(max(x0, 0), min(x0 + w, W))
        m = m[ys.start - y0: ys.stop - y0, xs.start - x0: xs.stop - x0]
        new = occ.copy()
        new[ys, xs] |= m
        r = float((new & amodal).sum() / area)
        if r > hi or r <= ratio:
            continue
        region = out[ys, xs]
        region[m] = pix[ys.start - y0: ys.stop - y0, xs.start - x0: xs.stop - x0][m]
        occ, ratio = new, r
    if not lo <= ratio <= hi:
        raise RuntimeError(f"occlude: reached {ratio:.3f} instead of the band [{lo}, {hi}] after {max_tries} tries")
    return out, occ, ratio
