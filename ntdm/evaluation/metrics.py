"""Metrics of the paper's evaluation (Sec. 5): pose error and accuracies, IoU, top-1 accuracy.

Pose error is the geodesic distance ``||logm(R_pred^T R_gt)||_F / sqrt(2)`` (ntdm.camera);
a missing, NaN or non-finite prediction counts as error pi. Accuracies are the fractions of
images with error below pi/6 and pi/18; the median error is in degrees. Amodal IoU is the mean
over images of ``|P & G| / |P | G|``. Averages over categories are weighted by image count, i.e.
pooled over images, as in the paper.

An image whose inference failed (its result JSON says ``status: "failed"``) stays in every
number: pose error pi, misclassified, IoU 0 (:meth:`ImageScore.failure`); ``n_failed`` counts
them. So does an image the run should have covered but that has no result at all
(``missing``, ntdm.evaluation.run.score_run); ``n_missing`` counts those, apart from ``n_failed``.
Every number has a 95 % interval beside it (``KEY_ci``, see :mod:`ntdm.evaluation.intervals`):
Wilson for the proportions, a seeded bootstrap over images for the median error and the IoUs.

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
from ntdm.evaluation.intervals import bootstrap, paired_difference, wilson

SPLITS_OCCLUSION = ("L0", "L1", "L2", "L3")
SPLITS_NUISANCE = ("shape", "subtype", "pose", "texture", "context", "weather")  # as ntdm.data.generate.NUISANCES
METRIC_KEYS = ("acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "visible_iou", "cls_acc", "n", "n_failed",
               "n_missing", "skipped_steps", "s_per_image", "acc_pi6_correct_cls", "n_correct_cls", "cls_acc_shared_pose")
# the metrics with a 95 % interval, stored as KEY_ci = [lo, hi] (None where the metric is None)
INTERVAL_KEYS = ("acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "visible_iou", "cls_acc",
                 "acc_pi6_correct_cls", "cls_acc_shared_pose")


@dataclass(frozen=True)
class ImageScore:
    """The per-image numbers every summary is computed from.

    ``pose_error`` in radians (pi for a failed prediction); ``amodal_iou`` / ``visible_iou`` None
    where the method predicts no such mask or the ground truth has none; ``correct`` None where
    the method does not classify; ``time_s`` the method's wall time for the image (None: not timed);
    ``correct_shared_pose`` the shared-pose rule's verdict (None where the result has none).
    ``failed`` whether the method gave no prediction (its numbers are then the worst ones, see
    :meth:`failure`); ``missing`` whether that is because the run wrote no result for the image
    at all (it is then ``failed`` too); ``skipped_steps`` the optimiser steps not applied because
    of a NaN/inf gradient, summed over the image's fits (None: not an optimising method).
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
    failed: bool = False
    skipped_steps: int | None = None
    missing: bool = False

    @classmethod
    def failure(cls, name: str, split: str, category: str, pose: bool = True, classifies: bool = True,
                amodal: bool = True, visible: bool = True, missing: bool = False) -> "ImageScore":
        """An image the method failed on: pose error pi, misclassified, IoU 0, for each output the
        method has (``pose``, ``classifies``) and the ground truth scores (``amodal``, ``visible``);
        ``missing``: it has no result at all."""
        return cls(name, split, category, math.pi if pose else None, 0.0 if amodal else None,
                   0.0 if visible else None, False if classifies else None, None, failed=True, missing=missing)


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


def _median(values: Iterable[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def _pose_error(s: ImageScore) -> float:
    """The image's pose error in radians, NaN/inf as pi (a prediction that is no rotation)."""
    return s.pose_error if math.isfinite(s.pose_error) else math.pi


def _proportion(hits: np.ndarray) -> tuple[float | None, list[float] | None]:
    """Fraction of True in ``hits`` [n] and its Wilson interval (None, None for n = 0)."""
    if not hits.size:
        return None, None
    return float(np.mean(hits)), list(wilson(int(hits.sum()), int(hits.size)))


def _with_bootstrap(values: list[float], statistic, seed: int) -> tuple[float | None, list[float] | None]:
    if not values:
        return None, None
    return float(statistic(values)), list(bootstrap(values, statistic, seed=seed))


def summarize(scores: Sequence[ImageScore], seed: int = 0) -> dict:
    """Pooled metrics of a set of images: ``acc_pi6, acc_pi18`` (fractions in [0, 1]),
    ``median_deg``, ``amodal_iou``, ``visible_iou``, ``cls_acc`` (None where not applicable), each
    with ``KEY_ci`` = [lo, hi], its 95 % interval (Wilson for the fractions, a bootstrap over the
    images seeded by ``seed`` for the median and the IoUs); ``n`` (images), ``n_failed`` (of
    those, images the method failed on), ``n_missing`` (of those, images without any result;
    not in ``n_failed``), ``skipped_steps`` (NaN/inf steps summed over the images;
    None where no image reports them), ``s_per_image`` (median wall time per image in seconds,
    None where not timed).
    ``acc_pi6_correct_cls`` / ``n_correct_cls`` (Acc pi/6 over the correctly classified images and
    their count; None where the method does not classify or does not estimate pose, the accuracy
    also None when no image is correct), ``cls_acc_shared_pose`` (None where absent).

    Images with ``pose_error=None`` (a method without pose output) are left out of the pose
    numbers; a NaN error counts as pi.
    """
    errs = np.array([_pose_error(s) for s in scores if s.pose_error is not None])
    out: dict = {}
    out["acc_pi6"], out["acc_pi6_ci"] = _proportion(errs < math.pi / 6)
    out["acc_pi18"], out["acc_pi18_ci"] = _proportion(errs < math.pi / 18)
    out["median_deg"], out["median_deg_ci"] = _with_bootstrap(list(np.degrees(errs)), np.median, seed)
    for key in ("amodal_iou", "visible_iou"):
        out[key], out[f"{key}_ci"] = _with_bootstrap([getattr(s, key) for s in scores if getattr(s, key) is not None],
                                                     np.mean, seed)
    out["cls_acc"], out["cls_acc_ci"] = _proportion(np.array([s.correct for s in scores if s.correct is not None],
                                                             dtype=bool))
    skipped = [s.skipped_steps for s in scores if s.skipped_steps is not None]
    out.update(n=len(scores), n_failed=sum(s.failed and not s.missing for s in scores),
               n_missing=sum(s.missing for s in scores), skipped_steps=sum(skipped) if skipped else None,
               s_per_image=_median(s.time_s for s in scores))
    out.update(_correct_class_pose([s for s in scores if s.pose_error is not None]))
    # A failed image has no shared-pose verdict; where the method reports one, it counts as wrong.
    shared = [s.correct_shared_pose for s in scores if s.correct_shared_pose is not None]
    if shared:
        shared += [False] * sum(s.failed and s.correct_shared_pose is None for s in scores)
    out["cls_acc_shared_pose"], out["cls_acc_shared_pose_ci"] = _proportion(np.array(shared, dtype=bool))
    return out


def _correct_class_pose(pose_scored: Sequence[ImageScore]) -> dict:
    """Acc pi/6 (and its Wilson interval) over the correctly classified images among those with a
    pose, and their count."""
    classified = [s for s in pose_scored if s.correct is not None]
    if not classified:
        return {"acc_pi6_correct_cls": None, "acc_pi6_correct_cls_ci": None, "n_correct_cls": None}
    errs = np.array([_pose_error(s) for s in classified if s.correct])
    acc, ci = _proportion(errs < math.pi / 6)
    return {"acc_pi6_correct_cls": acc, "acc_pi6_correct_cls_ci": ci, "n_correct_cls": int(errs.size)}


def summarize_by_split(scores: Sequence[ImageScore], seed: int = 0) -> dict[str, dict]:
    """``{split: summarize(images of that split)}``, splits in first-seen order."""
    groups: dict[str, list[ImageScore]] = defaultdict(list)
    for s in scores:
        groups[s.split].append(s)
    return {split: summarize(group, seed) for split, group in groups.items()}


def summarize_by_category(scores: Sequence[ImageScore], seed: int = 0) -> dict[str, dict[str, dict]]:
    """``{split: {category: metrics, ..., "mean": pooled metrics}}``."""
    out: dict[str, dict[str, dict]] = {}
    by_split: dict[str, list[ImageScore]] = defaultdict(list)
    for s in scores:
        by_split[s.split].append(s)
    for split, group in by_split.items():
        cats: dict[str, list[ImageScore]] = defaultdict(list)
        for s in group:
            cats[s.category].append(s)
        out[split] = {c: summarize(g, seed) for c, g in sorted(cats.items())}
        out[split]["mean"] = summarize(group, seed)
    return out


# The per-image values behind the metrics that pair image by image: metric -> (score -> value,
# None where the image has no such number)
PAIRED_VALUES = {
    "acc_pi6": lambda s: None if s.pose_error is None else bool(_pose_error(s) < math.pi / 6),
    "acc_pi18": lambda s: None if s.pose_error is None else bool(_pose_error(s) < math.pi / 18),
    "amodal_iou": lambda s: s.amodal_iou,
    "cls_acc": lambda s: None if s.correct is None else bool(s.correct),
}


def paired_by_split(reference: Sequence[ImageScore], other: Sequence[ImageScore], seed: int = 0) -> dict[str, dict]:
    """Image-by-image differences, reference minus other, per split of ``other``: ``{split:
    {metric: paired_difference(...)}}`` for the metrics of :data:`PAIRED_VALUES` both methods
    have, over the images (matched by split and name) both scored; see
    :func:`ntdm.evaluation.intervals.paired_difference` (``n``, ``diff``, ``ci`` from a paired
    bootstrap seeded by ``seed``; ``better``, ``worse``, ``p_mcnemar`` for the accuracies)."""
    ref = {(s.split, s.name): s for s in reference}
    out: dict[str, dict] = {}
    for split in dict.fromkeys(s.split for s in other):
        mine = {(s.split, s.name): s for s in other if s.split == split}
        theirs = {k: ref[k] for k in mine if k in ref}
        entry = {}
        for metric, value in PAIRED_VALUES.items():
            d = paired_difference({k: value(s) for k, s in theirs.items()}, {k: value(s) for k, s in mine.items()},
                                  seed=seed)
            if d is not None:
                entry[metric] = d
        if entry:
            out[split] = entry
    return out
