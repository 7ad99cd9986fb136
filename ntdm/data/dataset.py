"""``Pascal3DDataset``: PASCAL3D+, Occluded PASCAL3D+ and OOD-CV in NeMo's layout, real or generated.

Layout (per split ``train`` / ``val``)::

    {split}/images/{folder}/{name}.JPEG        (or .jpg / .png)
    {split}/annotations/{folder}/{name}.npz    (ntdm.data.annotations)
    {split}/lists/{folder}/*.txt               (one name per line, e.g. mesh01.txt per CAD subtype)

``folder`` is ``{category}`` for subset L0 and ``{category}FGL{k}_BGL{k}`` for L1-L3 (Occluded
PASCAL3D+). OOD-CV nuisance subsets ("shape", "pose", "texture", "context", "weather", "iid",
...) live in ``{category}``: their names come from ``lists/{category}_{nuisance}.txt`` (or a
folder ``lists/{category}_{nuisance}/``) when present, else from the ``.npz`` field ``nuisance``
(as wufeim/NeMo's OOD-CV preparation writes it).
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ntdm.camera import Camera
from ntdm.data.annotations import AnnotationError, read_annotation

LEVELS = ("L0", "L1", "L2", "L3")
# test: held out, laid out as val; shift / shiftval: the domain-shift pipeline's (ntdm.data.generate).
# The order fixes each split's seed stream (ntdm.data.generate): append only.
SPLITS = ("train", "val", "test", "shift", "shiftval")
EVALUATION_SPLITS = SPLITS[1:]
SHIFT_SPLITS = ("shift", "shiftval")
IMAGE_EXTENSIONS = (".JPEG", ".jpg", ".jpeg", ".png", ".JPG", ".PNG")


def subset_folder(category: str, subset: str) -> str:
    """The folder of ``subset`` ("L0".."L3" or a nuisance) of ``category``."""
    if subset in ("L1", "L2", "L3"):
        k = subset[1]
        return f"{category}FGL{k}_BGL{k}"
    return category


def _read_list(path: Path) -> list[str]:
    names = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            stem, ext = os.path.splitext(line)
            names.append(stem if ext in IMAGE_EXTENSIONS else line)
    return names


def _lists(folder: Path) -> list[Path]:
    """The list files of a folder, skipping hidden ones: ``.name.txt.XXXX.txt`` is the temporary of
    an atomic write (ntdm.io) that a kill left behind, never a finished list."""
    return sorted(f for f in folder.glob("*.txt") if not f.name.startswith("."))


def read_image(path: str | os.PathLike) -> np.ndarray:
    """HxWx3 uint8 RGB; raises a clear error for a missing, truncated or undecodable file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image file not found")
    try:
        with Image.open(path) as im:
            im.load()  # decodes fully: a truncated file raises here
            return np.asarray(im.convert("RGB"))
    except (OSError, UnidentifiedImageError, SyntaxError) as err:
        raise ValueError(f"{path}: cannot decode the image (truncated or corrupt: {err})") from None


class Pascal3DDataset(Dataset):
    """A split of a NeMo-layout data set.

    Args:
        root: the data set root (holding ``train/`` and ``val/``; ``CAD/`` beside them).
        split: one of :data:`SPLITS`: "train", "val", "test" (a held-out split laid out as val), or
            the domain-shift splits "shift" and "shiftval" (ntdm.data.generate).
        categories: list of category names; None = every category found in ``{split}/lists``.
        subset: "L0".."L3" (occlusion level) or an OOD nuisance name.

    Item (dict): ``image`` [3, H, W] float32 in [0, 1]; ``category`` str; ``cad_index`` int
    (1-based); ``azimuth``, ``elevation``, ``theta`` float radians; ``distance`` float (5 in
    crops); ``principal`` tensor [2] (px = col, py = row, crop pixels); ``focal`` float
    (focal * viewport, crop pixels); ``camera`` ntdm.camera.Camera (batch shape []);
    ``amodal_mask``, ``occluder_mask`` [H, W] bool tensors or None; ``name`` str (``folder/name``);
    ``subset`` str.
    """

    def __init__(self, root: str | os.PathLike, split: str = "train", categories=None, subset: str = "L0"):
        self.root = Path(root)
        if split not in SPLITS:
            raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
        self.split, self.subset = split, subset
        base = self.root / split
        lists = base / "lists"
        if not lists.is_dir():
            raise FileNotFoundError(f"{lists}: no lists folder (expected NeMo layout {split}/{{images,annotations,lists}})")
        if categories is None:
            categories = sorted(p.name for p in lists.iterdir() if p.is_dir() and re.fullmatch(r"[a-z]+", p.name))
        elif isinstance(categories, str):
            categories = [c for c in categories.split(",") if c]
        self.categories = list(categories)
        self.items: list[tuple[str, str, str]] = []  # (category, folder, name)
        for cat in self.categories:
            folder = subset_folder(cat, subset)
            self.items += [(cat, folder, n) for n in self._names(lists, cat, folder)]
        if not self.items:
            raise FileNotFoundError(f"{base}: no images listed for categories {self.categories}, subset {subset!r}")

    def _names(self, lists: Path, cat: str, folder: str) -> list[str]:
        if self.subset not in LEVELS:
            flat, sub = lists / f"{cat}_{self.subset}.txt", lists / f"{cat}_{self.subset}"
            if flat.is_file():
                return _read_list(flat)
            if sub.is_dir():
                return sorted({n for f in _lists(sub) for n in _read_list(f)})
        d = lists / folder
        if not d.is_dir():
            raise FileNotFoundError(f"{d}: list folder of category {cat!r}, subset {self.subset!r} not found")
        names = sorted({n for f in _lists(d) for n in _read_list(f)})
        if self.subset not in LEVELS:  # OOD-CV prepared by NeMo: the nuisance is an annotation field
            ann = self.root / self.split / "annotations" / folder
            names = [n for n in names if read_annotation(ann / f"{n}.npz").nuisance == self.subset]
        return names

    def __len__(self) -> int:
        return len(self.items)

    def name(self, index: int) -> str:
        """The item's ``name`` (``folder/name``), without reading its image or annotation: an
        unreadable image can still be named."""
        _, folder, name = self.items[index]
        return f"{folder}/{name}"

    def image_path(self, index: int) -> Path:
        cat, folder, name = self.items[index]
        d = self.root / self.split / "images" / folder
        for ext in IMAGE_EXTENSIONS:
            if (d / f"{name}{ext}").is_file():
                return d / f"{name}{ext}"
        raise FileNotFoundError(f"{d / name}.JPEG: image file not found (tried {', '.join(IMAGE_EXTENSIONS)})")

    def annotation_path(self, index: int) -> Path:
        _, folder, name = self.items[index]
        return self.root / self.split / "annotations" / folder / f"{name}.npz"

    def __getitem__(self, index: int) -> dict:
        cat, folder, name = self.items[index]
        img = read_image(self.image_path(index))
        H, W = img.shape[:2]
        ann = read_annotation(self.annotation_path(index), (H, W))
        if ann.category is not None and ann.category != cat:
            raise AnnotationError(f"{self.annotation_path(index)}: field 'category': expected {cat!r}, got {ann.category!r}")
        camera = Camera.from_pose(ann.azimuth, ann.elevation, ann.theta, ann.distance, H, W,
                                  focal=ann.focal, principal=ann.principal.astype(np.float32))
        def as_mask(m):
            return None if m is None else torch.from_numpy(np.ascontiguousarray(m))

        return {
            "image": torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float() / 255.0,
            "category": cat,
            "cad_index": ann.cad_index,
            "azimuth": ann.azimuth,
            "elevation": ann.elevation,
            "theta": ann.theta,
            "distance": ann.distance,
            "principal": torch.tensor(ann.principal, dtype=torch.float32),
            "focal": ann.focal,
            "camera": camera,
            "amodal_mask": as_mask(ann.amodal_mask),
            "occluder_mask": as_mask(ann.occluder_mask),
            "name": self.name(index),
            "subset": self.subset,
        }


def collate(items: list[dict]) -> dict:
    """Batch items for a DataLoader: images [B, 3, H, W], angles/distance/focal [B], principal
    [B, 2], one Camera of batch shape [B]; masks [B, H, W] when every item has one, None when none
    has, else a list; strings as lists. All images must share one size and one focal length."""
    if not items:
        raise ValueError("collate: expected at least one item")
    sizes = {tuple(it["image"].shape) for it in items}
    if len(sizes) != 1:
        raise ValueError(f"collate: images must share one size to be batched, got {sorted(sizes)}")
    focals = {float(it["focal"]) for it in items}
    if len(focals) != 1:
        raise ValueError(f"collate: items must share one focal length (Camera has one), got {sorted(focals)}")
    out: dict = {"image": torch.stack([it["image"] for it in items])}
    for key in ("azimuth", "elevation", "theta", "distance", "focal"):
        out[key] = torch.tensor([float(it[key]) for it in items], dtype=torch.float32)
    out["cad_index"] = torch.tensor([it["cad_index"] for it in items], dtype=torch.int64)
    out["principal"] = torch.stack([it["principal"] for it in items])
    for key in ("category", "name", "subset"):
        out[key] = [it[key] for it in items]
    for key in ("amodal_mask", "occluder_mask"):
        masks = [it[key] for it in items]
        present = [m is not None for m in masks]
        out[key] = torch.stack(masks) if all(present) else (None if not any(present) else masks)
    _, H, W = items[0]["image"].shape
    out["camera"] = Camera.from_pose(out["azimuth"], out["elevation"], out["theta"], out["distance"], H, W,
                                     focal=focals.pop(), principal=out["principal"])
    return out
