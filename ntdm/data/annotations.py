"""NeMo ``.npz`` annotations: reading and validating both flavours, and writing ours.

Two preparations of PASCAL3D+ / Occluded PASCAL3D+ / OOD-CV exist:

- "crop" (wufeim/NeMo ``nemo/utils/data_preparation.py``): ``px, py`` are the principal point
  in the crop and ``distance`` the normalised distance (5); ``principal`` keeps the original
  image's principal point, ``resize_rate`` and ``padding_params`` the crop's geometry.
- "original" (Angtian/NeMo ``CreatePascal3DNeMo.py``): the ORIGINAL PASCAL3D+ record
  (``principal``, ``distance`` in the uncropped image) and the crop ``box`` in BboxTools layout
  ``[y0, y1, x0, x1, H, W]`` in the image resized by ``distance / 5``; the in-crop principal point
  is ``principal * distance / 5 - (x0, y0)`` at distance 5.

In both, the focal length of the crop in pixels is ``focal * viewport`` (PASCAL3D+ 1 * 3000): a
crop resized by distance/5 of an object at distance ``d`` looks like the object at distance 5
with the original focal length. Our generator writes the crop flavour with the crop being the
whole image (``principal == (px, py)``, ``resize_rate = 1``, no padding), ``focal = 1`` and a
``viewport`` scaled to the crop size, plus our own fields ``amodal_mask``, ``occluder_mask``,
``inmodal_mask``, ``category``, ``nuisance``, ``occlusion``.
"""
from __future__ import annotations

import os
import pickle
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ntdm.io import atomic_write, to_list

DISTANCE = 5.0
REQUIRED = ("azimuth", "elevation", "theta", "distance", "focal", "viewport", "cad_index")


class AnnotationError(ValueError):
    """A malformed annotation file; the message names the file and the field."""


@dataclass
class Annotation:
    """A validated annotation in crop coordinates (angles in radians, distance 5, focal in crop px)."""

    azimuth: float
    elevation: float
    theta: float
    distance: float
    focal: float  # focal * viewport, pixels of the crop
    principal: np.ndarray  # [2] (px = column, py = row) in the crop, float64
    cad_index: int  # 1-based
    flavour: str  # "crop" or "original"
    amodal_mask: np.ndarray | None  # [H, W] bool
    occluder_mask: np.ndarray | None  # [H, W] bool
    category: str | None
    nuisance: str | None
    occlusion: float | None  # fraction of the amodal mask covered by occluders


def _scalar(path: Path, npz, key: str, kind: type) -> float | int:
    v = np.asarray(npz[key])
    if v.dtype == object or v.size != 1 or not (np.issubdtype(v.dtype, np.number) or v.dtype == bool):
        raise AnnotationError(f"{path}: field {key!r}: expected a number, got dtype {v.dtype} with shape {v.shape}")
    x = v.reshape(()).item()
    if kind is int:
        if float(x) != int(x):
            raise AnnotationError(f"{path}: field {key!r}: expected an integer, got {x}")
        return int(x)
    if not np.isfinite(x):
        raise AnnotationError(f"{path}: field {key!r}: expected a finite number, got {x}")
    return float(x)


def _vector(path: Path, npz, key: str, n: int) -> np.ndarray:
    v = np.asarray(npz[key])
    if v.dtype == object or not np.issubdtype(v.dtype, np.number) or v.size != n:
        raise AnnotationError(f"{path}: field {key!r}: expected {n} numbers, got dtype {v.dtype} with shape {v.shape}")
    v = v.astype(np.float64).reshape(n)
    if not np.isfinite(v).all():
        raise AnnotationError(f"{path}: field {key!r}: expected {n} finite numbers, got {to_list(v)}")
    return v


def _mask(path: Path, npz, keys: tuple[str, ...], hw: tuple[int, int] | None) -> np.ndarray | None:
    for key in keys:
        if key not in npz:
            continue
        v = np.asarray(npz[key])
        if v.dtype == object:
            if v.size == 1 and v.reshape(-1)[0] is None:
                return None  # NeMo stores a missing mask as None
            raise AnnotationError(f"{path}: field {key!r}: expected an HxW mask or None, got an object array")
        if v.ndim != 2 or (hw is not None and v.shape != tuple(hw)):
            raise AnnotationError(f"{path}: field {key!r}: expected an HxW mask of shape {hw}, got shape {v.shape}")
        return v.astype(bool)
    return None


def _text(path: Path, npz, key: str) -> str | None:
    if key not in npz:
        return None
    v = np.asarray(npz[key])
    if v.size != 1 or not (v.dtype.kind in "US" or v.dtype == object):
        raise AnnotationError(f"{path}: field {key!r}: expected a string, got dtype {v.dtype}")
    return str(v.reshape(()).item())


def read_annotation(path: str | os.PathLike, image_size: tuple[int, int] | None = None) -> Annotation:
    """Read and validate one ``.npz`` (either flavour); ``image_size`` (H, W) checks mask shapes."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: annotation file not found")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # np.load would unpickle anything else (allow_pickle: NeMo's None masks)
        raise AnnotationError(f"{path}: not a readable .npz file (expected a zip archive, "
                              f"got a file starting with {magic!r})")
    try:
        npz = np.load(path, allow_pickle=True)
        keys = set(npz.files)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, AttributeError) as err:
        raise AnnotationError(f"{path}: not a readable .npz file ({err})") from None
    try:
        return _read_fields(path, npz, keys, image_size)
    except AnnotationError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, pickle.UnpicklingError, KeyError,
            UnicodeDecodeError, TypeError, AttributeError) as err:  # a member that is truncated or corrupt
        raise AnnotationError(f"{path}: not a readable .npz file (a field is corrupt: "
                              f"{type(err).__name__}: {err})") from None
    finally:
        npz.close()


def _read_fields(path: Path, npz, keys: set, image_size: tuple[int, int] | None) -> Annotation:
    missing = [k for k in REQUIRED if k not in keys]
    if missing:
        raise AnnotationError(f"{path}: missing field(s) {missing} (required: {list(REQUIRED)})")
    az, el, th = (_scalar(path, npz, k, float) for k in ("azimuth", "elevation", "theta"))
    distance = _scalar(path, npz, "distance", float)
    focal = _scalar(path, npz, "focal", float) * _scalar(path, npz, "viewport", float)
    cad_index = _scalar(path, npz, "cad_index", int)
    if cad_index < 1:
        raise AnnotationError(f"{path}: field 'cad_index': expected >= 1 (1-based), got {cad_index}")
    if distance <= 0 or not 0 < focal < np.inf:
        raise AnnotationError(f"{path}: fields 'distance', 'focal' * 'viewport': expected > 0, got {distance}, {focal}")
    if "px" in keys and "py" in keys:
        flavour = "crop"
        principal = np.array([_scalar(path, npz, "px", float), _scalar(path, npz, "py", float)])
    elif "principal" in keys and "box" in keys:
        flavour = "original"
        box = _vector(path, npz, "box", 6)  # BboxTools [y0, y1, x0, x1, H, W] in the resized image
        rate = distance / DISTANCE
        principal = _vector(path, npz, "principal", 2) * rate - np.array([box[2], box[0]])
        distance = DISTANCE
        if not np.isfinite(principal).all():
            raise AnnotationError(f"{path}: fields 'principal', 'box': expected a finite principal point, "
                                  f"got {to_list(principal)}")
    else:
        raise AnnotationError(f"{path}: missing field(s): expected 'px' and 'py' (crop flavour) "
                              f"or 'principal' and 'box' (original flavour)")
    amodal = _mask(path, npz, ("amodal_mask",), image_size)
    occluder = _mask(path, npz, ("occluder_mask", "occ_mask"), image_size)
    occlusion = _scalar(path, npz, "occlusion", float) if "occlusion" in keys else None
    return Annotation(az, el, th, distance, focal, principal, cad_index, flavour, amodal, occluder,
                      _text(path, npz, "category"), _text(path, npz, "nuisance"), occlusion)


def bbox_tools(y0: float, y1: float, x0: float, x1: float, height: int, width: int) -> np.ndarray:
    """A box in BboxTools' numpy layout ``[y0, y1, x0, x1, H, W]`` (float64)."""
    return np.array([y0, y1, x0, x1, height, width], np.float64)


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight box (y0, y1, x0, x1) of a mask, end-exclusive; (0, 0, 0, 0) when empty."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return 0, 0, 0, 0
    return int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1


def write_annotation(path: str | os.PathLike, *, name: str, category: str, cad_index: int,
                     azimuth: float, elevation: float, theta: float, focal_px: float,
                     principal: tuple[float, float], image_size: tuple[int, int],
                     amodal_mask: np.ndarray, occluder_mask: np.ndarray | None = None,
                     nuisance: str = "iid", extra: dict | None = None) -> None:
    """Write our crop-flavour ``.npz`` atomically (temp file, then os.replace).

    ``focal_px`` is the crop's focal length in pixels, stored as ``focal = 1``,
    ``viewport = focal_px`` (so that ``focal * viewport`` reads back unchanged).
    """
    H, W = image_size
    px, py = (float(v) for v in principal)
    amodal = np.asarray(amodal_mask, bool)
    occ = None if occluder_mask is None else np.asarray(occluder_mask, bool)
    visible = amodal if occ is None else amodal & ~occ
    y0, y1, x0, x1 = mask_box(amodal)
    fields = dict(
        name=name, category=category, nuisance=nuisance, cad_index=int(cad_index),
        azimuth=float(azimuth), elevation=float(elevation), theta=float(theta), distance=DISTANCE,
        focal=1.0, viewport=float(focal_px), principal=np.array([px, py]), px=px, py=py,
        height=int(H), width=int(W), resize_rate=1.0, padding_params=np.zeros(6, np.int64),
        bbox=np.array([x0, y0, x1, y1], np.float64),  # PASCAL3D+ record order x0, y0, x1, y1
        box=bbox_tools(0, H, 0, W, H, W), box_ori=bbox_tools(y0, y1, x0, x1, H, W),
        box_obj=bbox_tools(y0, y1, x0, x1, H, W),
        amodal_mask=amodal, inmodal_mask=visible,
        occlusion=float(0.0 if occ is None else (amodal & occ).sum() / max(int(amodal.sum()), 1)),
    )
    if occ is not None:
        fields["occluder_mask"] = occ
        fields["occ_mask"] = occ.astype(np.uint8)  # NeMo's name for the same mask
    fields.update(extra or {})
    def _write(tmp: str) -> None:
        with open(tmp, "wb") as fh:  # a file object, so that numpy does not append ".npz" to tmp
            np.savez_compressed(fh, **fields)

    atomic_write(path, _write, suffix=".npz")
