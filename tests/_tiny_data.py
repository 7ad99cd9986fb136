"""Hand-built data sets in NeMo's layout (no rendering): a few small images with known poses and
masks, for the evaluation and baseline tests."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ntdm.data.annotations import write_annotation
from ntdm.io import write_png, write_text


@dataclass
class TinyImage:
    category: str
    stem: str
    azimuth: float = 0.5
    elevation: float = 0.2
    theta: float = 0.0
    rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)  # mean colour in [0, 1]
    amodal: np.ndarray | None = None  # [H, W] bool; None: the left half
    occluder: np.ndarray | None = None
    noise_seed: int = 0

    @property
    def name(self) -> str:  # what Pascal3DDataset calls it (subset L0: folder = category)
        return f"{self.category}/{self.stem}"


def write_tiny_dataset(root: Path, split: str, images: list[TinyImage], size: tuple[int, int] = (8, 8)) -> Path:
    """Write ``images`` as subset L0 of ``split`` under ``root`` (PNG, .npz, lists/CAT/mesh01.txt)."""
    H, W = size
    for im in images:
        rng = np.random.default_rng(im.noise_seed)
        rgb = np.clip(np.array(im.rgb)[None, None] + 0.1 * rng.standard_normal((H, W, 3)), 0, 1)
        write_png(root / split / "images" / im.category / f"{im.stem}.png", (rgb * 255).astype(np.uint8))
        amodal = im.amodal if im.amodal is not None else np.arange(W)[None].repeat(H, 0) < W // 2
        write_annotation(root / split / "annotations" / im.category / f"{im.stem}.npz", name=im.stem,
                         category=im.category, cad_index=1, azimuth=im.azimuth, elevation=im.elevation,
                         theta=im.theta, focal_px=50.0, principal=(W / 2, H / 2), image_size=(H, W),
                         amodal_mask=amodal, occluder_mask=im.occluder)
    for cat in sorted({im.category for im in images}):
        names = [im.stem for im in images if im.category == cat]
        write_text(root / split / "lists" / cat / "mesh01.txt", "\n".join(names) + "\n")
    return root
