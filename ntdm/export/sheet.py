"""Contact sheets: images in a grid, each captioned beneath (e.g. the per-image overlays of an
inference split, ``ntdm overlay-sheet``, whose captions ntdm.evaluation.run.overlay_sheet scores)."""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

from ntdm.io import atomic_write

CAPTION_HEIGHT = 14  # pixels of the caption strip under each tile


def contact_sheet(tiles: Sequence[tuple[str | os.PathLike, str]], out: str | os.PathLike, columns: int = 4) -> Path:
    """Write a PNG of ``tiles`` ((image path, caption) pairs, in order) in rows of ``columns``,
    each caption under its image; every tile takes the size of the first. Written atomically (an
    interrupted run leaves the previous sheet). Returns ``out``."""
    from PIL import Image, ImageDraw

    if not tiles:
        raise ValueError("contact_sheet: expected at least one tile, got none")
    if columns < 1:
        raise ValueError(f"contact_sheet: columns: expected >= 1, got {columns}")
    made = []
    for path, caption in tiles:
        im = Image.open(path).convert("RGB")
        tile = Image.new("RGB", (im.width, im.height + CAPTION_HEIGHT), "white")
        tile.paste(im, (0, 0))
        ImageDraw.Draw(tile).text((2, im.height + 1), caption, fill="black")
        made.append(tile)
    cols = min(columns, len(made))
    w, h = made[0].size
    sheet = Image.new("RGB", (cols * w, math.ceil(len(made) / cols) * h), "white")
    for i, t in enumerate(made):
        sheet.paste(t, ((i % cols) * w, (i // cols) * h))
    return atomic_write(out, lambda tmp: sheet.save(tmp, format="PNG"), suffix=".png")
