"""Metrics of the paper's evaluation (Sec. 5): pose error and accuracies, IoU, top-1 accuracy.

Pose error is the geodesic distance ``||logm(R_pred^T R_gt)||_F / sqrt(2)`` (ntdm.camera);
a missing, NaN or non-finite prediction counts as error pi (DESIGN.md). Accuracies are the
fractions of images with error below pi/6 and pi/18; the median error is in degrees. Amodal IoU
is the mean over images of ``|P & G| / |P | G|``. Averages over categories are weighted by image
count, i.e. pooled over images, as in the paper.

A misclassified image keeps the pose of the fit it was given (for NTDM: the best fit, whose class
was the wrong one): that is the method's output for the image, so Acc and the median error
include it. ``acc_pi6_correct_cls`` is Acc pi/6 over the correctly classified images only
(``n_correct_cls`` of them), which separates pose from classification errors;
``cls_acc_shared_pose`` is the accuracy of NTDM's second classification rule (every class under
the best fit's camera, ntdm.inference.pipeline) where the results carry it.
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from ntdm.camera import rotation_error_np

SPLITS_OCCLUSION = ("L0", "L1", "L2", "L3")
SPLITS_NUISANCE = ("shape", "pose", "texture", "context", "weather")
METRIC_KEYS = ("acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "visible_iou", "cls_acc", "n", "s_per_image",
               "acc_pi6_correct_cls", "n_correct_cls", "cls_acc_shared_pose")


@dataclass(frozen=True)
class ImageScore:
    """The per-image numbers every summary is computed from.

    ``pose_error`` in radians (pi for a failed prediction); ``amodal_iou`` / ``visible_iou`` None
    where the method predicts no such mask or the ground truth has none; ``correct`` None where
    the method does not classify; ``time_s`` the method's wall time for the image (None: not timed);
    ``correct_shared_pose`` the shared-pose rule's verdict (None where the result has none).
    """

    name: str
    split: str
    category: str
    pose_error: float | None
    amodal_iou: float | None = None
    visible_iou: float | None = None
    correct: bool | None = None
    time_s: float | None = None
    correct_shared_pose: bool | None = None


def pose_errors(R_pred: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """Geodesic errors [N] in radians of rotations [N, 3, 3]; NaN/inf predictions -> pi."""
    R_pred = np.asarray(R_pred, dtype=np.float64)
    R_gt = np.asarray(R_gt, dtype=np.float64)
    if R_pred.shape != R_gt.shape or R_pred.shape[-2:] != (3, 3):
        raise ValueError(f"R_pred and R_gt: expected equal shapes [..., 3, 3], got {R_pred.shape} and {R_gt.shape}")
    bad = ~np.isfinite(R_pred).all(axis=(-1, -2))
    err = rotation_error_np(np.where(bad[..., None, None], np.eye(3), R_pred), R_gt)
    return np.where(bad, math.pi, err)


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two boolean masks [H, W]; 1.0 when both are empty."""
    pred = np.asarray(pred, dtype=bool)
    gt = np.asarray(gt, dtype=bool)
    if pred.shape != gt.shape:
        raise ValueError(f"mask_iou: predicted mask {pred.shape} and ground truth {gt.shape} differ in shape")
    union = np.logical_or(pred, gt).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(pred, gt).sum() / union)


def _mean(values: Iterable[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _median(values: Iterable[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def summarize(scores: Sequence[ImageScore]) -> dict:
    """Pooled metrics of a set of images: ``acc_pi6, acc_pi18`` (fractions in [0, 1]),
    ``median_deg``, ``amodal_iou``, ``visible_iou``, ``cls_acc`` (None where not applicable), ``n``,
    ``s_per_image`` (median wall time per image in seconds, None where not timed);
    ``acc_pi6_correct_cls`` / ``n_correct_cls`` (Acc pi/6 over the correctly classified images and
    their count; None where the method does not classify or does not estimate pose, the accuracy
    also None when no image is correct), ``cls_acc_shared_pose`` (None where absent).

    Images with ``pose_error=None`` (a method without pose output) are left out of the pose
    numbers; a NaN error counts as pi.
    """
    pose_scored = [s for s in scores if s.pose_error is not None]
    errs = np.array([s.pose_error if math.isfinite(s.pose_error) else math.pi for s in pose_scored])
    out: dict = {
        "acc_pi6": float(np.mean(errs < math.pi / 6)) if errs.size else None,
        "acc_pi18": float(np.mean(errs < math.pi / 18)) if errs.size else None,
        "median_deg": float(np.degrees(np.median(errs))) if errs.size else None,
        "amodal_iou": _mean(s.amodal_iou for s in scores),
        "visible_iou": _mean(s.visible_iou for s in scores),
        "cls_acc": _mean(None if s.correct is None else float(s.correct) for s in scores),
        "n": len(scores),
        "s_per_image": _median(s.time_s for s in scores),
        **_correct_class_pose(pose_scored),
        "cls_acc_shared_pose": _mean(None if s.correct_shared_pose is None else float(s.correct_shared_pose)
                                     for s in scores),
    }
    return out


def _correct_class_pose(pose_scored: Sequence[ImageScore]) -> dict:
    """Acc pi/6 over the correctly classified images among those with a pose, and their count."""
    classified = [s for s in pose_scored if s.correct is not None]
    if not classified:
        return {"acc_pi6_correct_cls": None, "n_correct_cls": None}
    errs = np.array([s.pose_error if math.isfinite(s.pose_error) else math.pi for s in classified if s.correct])
    return {"acc_pi6_correct_cls": float(np.mean(errs < math.pi / 6)) if errs.size else None,
            "n_correct_cls": int(errs.size)}


def summarize_by_split(scores: Sequence[ImageScore]) -> dict[str, dict]:
    """``{split: summarize(images of that split)}``, splits in first-seen order."""
    groups: dict[str, list[ImageScore]] = defaultdict(list)
    for s in scores:
        groups[s.split].append(s)
    return {split: summarize(group) for split, group in groups.items()}


def summarize_by_category(scores: Sequence[ImageScore]) -> dict[str, dict[str, dict]]:
    """``{split: {category: metrics, ..., "mean": pooled metrics}}``."""
    out: dict[str, dict[str, dict]] = {}
    by_split: dict[str, list[ImageScore]] = defaultdict(list)
    for s in scores:
        by_split[s.split].append(s)
    for split, group in by_split.items():
        cats: dict[str, list[ImageScore]] = defaultdict(list)
        for s in group:
            cats[s.category].append(s)
        out[split] = {c: summarize(g) for c, g in sorted(cats.items())}
        out[split]["mean"] = summarize(group)
    return out
