"""``ntdm evaluate``: score inference result folders against the data set's ground truth.

A result JSON with ``status: "failed"`` is scored as a wrong prediction (pose error pi,
misclassified, IoU 0 where the ground truth has masks): a failure lowers the numbers instead of
leaving them. The methods are also compared image by image against a reference method (the
first one) on the images both scored (:func:`ntdm.evaluation.metrics.paired_by_split`).
"""
from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Iterator

import numpy as np

from ntdm.camera import pose_rotation
from ntdm.evaluation.metrics import (
    ImageScore,
    mask_iou,
    paired_by_split,
    pose_errors,
    summarize_by_category,
    summarize_by_split,
)
from ntdm.evaluation.plots import plot_nuisances, plot_occlusion
from ntdm.evaluation.tables import occlusion_table, write_metrics
from ntdm.export.results import STATUS_FAILED, read_result
from ntdm.io import read_mask_png, to_numpy, write_json


def load_results(infer_dir: str | os.PathLike) -> list[dict]:
    """Every result JSON under ``infer_dir/SUBSET/`` (summary files are skipped), failed ones included."""
    # Hidden ``.NAME.json.XXXX.json`` files are temporaries a killed atomic write left behind.
    paths = sorted(p for p in Path(infer_dir).glob("*/*.json") if not p.name.startswith("."))
    if not paths:
        raise FileNotFoundError(f"{infer_dir}: no result JSONs (expected SUBSET/NAME.json from `ntdm infer`)")
    return [read_result(p) for p in paths]


def _gt_has_amodal(ds, index: int) -> bool | None:
    """Whether the ground truth of item ``index`` has an amodal mask (read from its annotation
    alone); None when the annotation cannot be read."""
    from ntdm.data.annotations import read_annotation

    try:
        return read_annotation(ds.annotation_path(index)).amodal_mask is not None
    except (OSError, ValueError):
        return None


def failure_score(ds, index: int, masks: bool = True, pose: bool = True, classifies: bool = True) -> ImageScore:
    """The score of item ``index`` of ``ds`` for a method that failed on it: pose error pi (if the
    method does pose), misclassified (if it classifies), IoU 0 for the masks it predicts
    (``masks``) where the ground truth has them (this image's annotation says; if it cannot be
    read, the first readable one of the subset; if none, yes)."""
    has = False
    if masks:
        has = _gt_has_amodal(ds, index)
        if has is None:
            has = next((h for j in range(len(ds)) if (h := _gt_has_amodal(ds, j)) is not None), True)
    return ImageScore.failure(ds.name(index), ds.subset, ds.items[index][0], pose=pose, classifies=classifies,
                              amodal=has, visible=has)


def match_results(results: list[dict], data_root: str | os.PathLike, split: str = "val") -> Iterator[tuple]:
    """(result, data set of its subset, index of its item) for every result, matched by subset and
    name, a subset at a time; raises ValueError naming a result whose image is not in the data."""
    from ntdm.data import Pascal3DDataset

    by_subset: dict[str, list[dict]] = {}
    for r in results:
        by_subset.setdefault(r["subset"], []).append(r)
    for subset, recs in by_subset.items():
        ds = Pascal3DDataset(data_root, split=split, subset=subset)
        index = {ds.name(k): k for k in range(len(ds))}
        for r in recs:
            if r["name"] not in index:
                raise ValueError(f"result {r['name']!r} ({subset}): no such image in {data_root}/{split}")
            yield r, ds, index[r["name"]]


def score_results(results: list[dict], data_root: str | os.PathLike, split: str = "val") -> list[ImageScore]:
    """Compare each result with its ground-truth item (matched by subset and name); a failed
    result scores as :func:`failure_score` (its image is not read)."""
    scores = []
    for r, ds, k in match_results(results, data_root, split):
        subset = ds.subset
        if r["status"] == STATUS_FAILED:
            scores.append(failure_score(ds, k))
            continue
        item = ds[k]
        R_gt = to_numpy(pose_rotation(item["azimuth"], item["elevation"], item["theta"]).double())
        err = float(pose_errors(np.asarray(r["R"], dtype=np.float64)[None], R_gt[None])[0])
        amodal = read_mask_png(r["amodal_mask"])
        a_iou = v_iou = None
        if item.get("amodal_mask") is not None:
            gt_amodal = to_numpy(item["amodal_mask"]).astype(bool)
            a_iou = mask_iou(amodal, gt_amodal)
            if r.get("visible_mask"):
                occ = item.get("occluder_mask")
                gt_vis = gt_amodal & ~to_numpy(occ).astype(bool) if occ is not None else gt_amodal
                v_iou = mask_iou(read_mask_png(r["visible_mask"]), gt_vis)
        skipped = r.get("skipped_steps")
        scores.append(ImageScore(r["name"], subset, item["category"], err, a_iou, v_iou,
                                 r["category"] == item["category"], r.get("time_s"),
                                 r["category_shared_pose"] == item["category"] if "category_shared_pose" in r
                                 else None,
                                 skipped_steps=None if skipped is None else int(sum(skipped.values()))))
    return scores


def evaluate_runs(runs: dict[str, str | os.PathLike], data_root: str | os.PathLike, out_dir: str | os.PathLike,
                  split: str = "val", settings: dict | None = None, extra: dict[str, list[ImageScore]] | None = None,
                  seed: int = 0, reference: str | None = None) -> dict:
    """Score ``{method: infer_dir}``, write metrics.json / tables.md / per_image.json / plots to
    ``out_dir``; ``extra`` adds methods scored elsewhere as per-image scores ``{method:
    [ImageScore]}`` (e.g. the baselines), so that they are paired image by image too. ``seed``
    seeds the bootstrap intervals. Every method but ``reference`` (default: the first of
    ``runs``) gets ``metrics[method][split]["paired"]``: its differences to the reference on
    the same images. Returns the metrics ``{method: {split: {...}}}``."""
    scores = {method: score_results(load_results(d), data_root, split) for method, d in runs.items()}
    scores.update(extra or {})
    metrics = {method: summarize_by_split(s, seed) for method, s in scores.items()}
    per_cat = {method: summarize_by_category(s, seed) for method, s in scores.items()}
    reference = reference or next(iter(scores), None)
    if reference is not None and reference not in scores:
        raise ValueError(f"reference: expected one of the methods {list(scores)}, got {reference!r}")
    for method, s in scores.items():
        if method == reference:
            continue
        for split_name, paired in paired_by_split(scores[reference], s, seed).items():
            if split_name in metrics[method]:
                metrics[method][split_name]["paired"] = {"reference": reference, **paired}
    out = Path(out_dir)
    write_metrics(out, metrics, {"runs": {k: str(v) for k, v in runs.items()}, "data": str(data_root),
                                 "split": split, "bootstrap_seed": seed, "reference": reference, **(settings or {})},
                  per_cat)
    write_json(out / "per_image.json", {method: [asdict(x) for x in s] for method, s in scores.items()})
    plot_occlusion(metrics, out / "accuracy_vs_occlusion.png")
    plot_nuisances(metrics, out / "accuracy_per_nuisance.png")
    return metrics


def failed_images(metrics: dict[str, dict[str, dict]]) -> dict[str, int]:
    """``{method: images it failed on, over all splits}`` of evaluate_runs' metrics, methods with none left out."""
    counts = {method: sum(m.get("n_failed", 0) for m in per_split.values()) for method, per_split in metrics.items()}
    return {method: n for method, n in counts.items() if n}


__all__ = ["evaluate_runs", "failed_images", "failure_score", "load_results", "occlusion_table", "score_results"]
