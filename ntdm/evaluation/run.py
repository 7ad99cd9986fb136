"""``ntdm evaluate``: score inference result folders against the data set's ground truth."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ntdm.camera import pose_rotation
from ntdm.evaluation.metrics import ImageScore, mask_iou, pose_errors, summarize_by_category, summarize_by_split
from ntdm.evaluation.plots import plot_nuisances, plot_occlusion
from ntdm.evaluation.tables import occlusion_table, write_metrics
from ntdm.export.files import read_mask_png
from ntdm.export.results import read_result


def load_results(infer_dir: str | os.PathLike) -> list[dict]:
    """Every result JSON under ``infer_dir/SUBSET/`` (summary files are skipped)."""
    # Hidden ``.NAME.json.XXXX.json`` files are temporaries a killed atomic write left behind.
    paths = sorted(p for p in Path(infer_dir).glob("*/*.json") if not p.name.startswith("."))
    if not paths:
        raise FileNotFoundError(f"{infer_dir}: no result JSONs (expected SUBSET/NAME.json from `ntdm infer`)")
    return [read_result(p) for p in paths]


def score_results(results: list[dict], data_root: str | os.PathLike, split: str = "val") -> list[ImageScore]:
    """Compare each result with its ground-truth item (matched by subset and name)."""
    from ntdm.data import Pascal3DDataset

    by_subset: dict[str, list[dict]] = {}
    for r in results:
        by_subset.setdefault(r["subset"], []).append(r)
    scores = []
    for subset, recs in by_subset.items():
        ds = Pascal3DDataset(data_root, split=split, subset=subset)
        gt = {}
        wanted = {r["name"] for r in recs}
        for k in range(len(ds)):
            item = ds[k]
            if item["name"] in wanted:
                gt[item["name"]] = item
        for r in recs:
            if r["name"] not in gt:
                raise ValueError(f"result {r['name']!r} ({subset}): no such image in {data_root}/{split}")
            item = gt[r["name"]]
            R_gt = pose_rotation(item["azimuth"], item["elevation"], item["theta"]).double().numpy()
            err = float(pose_errors(np.asarray(r["R"], dtype=np.float64)[None], R_gt[None])[0])
            amodal = read_mask_png(r["amodal_mask"])
            a_iou = v_iou = None
            if item.get("amodal_mask") is not None:
                gt_amodal = item["amodal_mask"].numpy().astype(bool)
                a_iou = mask_iou(amodal, gt_amodal)
                if r.get("visible_mask"):
                    occ = item.get("occluder_mask")
                    gt_vis = gt_amodal & ~occ.numpy().astype(bool) if occ is not None else gt_amodal
                    v_iou = mask_iou(read_mask_png(r["visible_mask"]), gt_vis)
            scores.append(ImageScore(r["name"], subset, item["category"], err, a_iou, v_iou,
                                     r["category"] == item["category"], r.get("time_s"),
                                     r["category_shared_pose"] == item["category"] if "category_shared_pose" in r
                                     else None))
    return scores


def evaluate_runs(runs: dict[str, str | os.PathLike], data_root: str | os.PathLike, out_dir: str | os.PathLike,
                  split: str = "val", settings: dict | None = None, extra: dict[str, dict] | None = None) -> dict:
    """Score ``{method: infer_dir}``, write metrics.json / tables.md / plots to ``out_dir``;
    ``extra`` adds precomputed ``{method: {split: metrics}}`` (e.g. the baselines). Returns the metrics."""
    metrics, per_cat = {}, {}
    for method, d in runs.items():
        scores = score_results(load_results(d), data_root, split)
        metrics[method] = summarize_by_split(scores)
        per_cat[method] = summarize_by_category(scores)
    metrics.update(extra or {})
    out = Path(out_dir)
    write_metrics(out, metrics, {"runs": {k: str(v) for k, v in runs.items()}, "data": str(data_root),
                                 "split": split, **(settings or {})}, per_cat)
    plot_occlusion(metrics, out / "accuracy_vs_occlusion.png")
    plot_nuisances(metrics, out / "accuracy_per_nuisance.png")
    return metrics


__all__ = ["evaluate_runs", "load_results", "occlusion_table", "score_results"]
