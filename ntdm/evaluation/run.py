"""``ntdm evaluate``: score inference result folders against the data set's ground truth.

The denominators come from the data, not from the outputs: a run is scored on every image the
split's lists name for the subsets (and categories) the run covers (:func:`run_coverage`: its
stage record says which), whether or not the image has a result. A result JSON with ``status:
"failed"`` and an image with no result JSON at all (a run stopped early, an unfinished shard, a
``--limit``) are both scored as wrong predictions (pose error pi, misclassified, IoU 0 where the
ground truth has masks): a failure lowers the numbers instead of leaving them. ``allow_partial``
(``ntdm evaluate --allow-partial``) scores only the images with results, on purpose, and the
metrics and tables say "partial". The methods are also compared image by image against a
reference method (the first one) on the images both scored
(:func:`ntdm.evaluation.metrics.paired_by_split`). docs/evaluation-counting.md has the rules.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ntdm.camera import pose_rotation
from ntdm.evaluation.metrics import (
    ImageScore,
    mask_iou,
    paired_by_split,
    pose_errors,
    summarize,
    summarize_by_category,
    summarize_by_split,
)
from ntdm.evaluation.plots import plot_nuisances, plot_occlusion
from ntdm.evaluation.tables import occlusion_table, write_metrics
from ntdm.export.results import STATUS_FAILED, read_result, safe_name
from ntdm.export.sheet import contact_sheet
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


def failure_score(ds, index: int, masks: bool = True, pose: bool = True, classifies: bool = True,
                  missing: bool = False) -> ImageScore:
    """The score of item ``index`` of ``ds`` for a method that failed on it: pose error pi (if the
    method does pose), misclassified (if it classifies), IoU 0 for the masks it predicts
    (``masks``) where the ground truth has them (this image's annotation says; if it cannot be
    read, the first readable one of the subset; if none, yes). ``missing``: the method left no
    result for the image at all."""
    has = False
    if masks:
        has = _gt_has_amodal(ds, index)
        if has is None:
            has = next((h for j in range(len(ds)) if (h := _gt_has_amodal(ds, j)) is not None), True)
    return ImageScore.failure(ds.name(index), ds.subset, ds.items[index][0], pose=pose, classifies=classifies,
                              amodal=has, visible=has, missing=missing)


@dataclass(frozen=True)
class Coverage:
    """Which images an inference result folder answers for: every image the data's lists name in
    ``subsets`` of ``split`` (of ``categories``, None: all). ``source``: where that was read,
    "stage record" (the folder's ``.ntdm-stage.json``, written when ``ntdm infer`` starts) or
    "results" (no record: the subsets that hold results, every category)."""

    split: str
    subsets: tuple[str, ...]
    categories: tuple[str, ...] | None
    source: str


def run_coverage(infer_dir: str | os.PathLike, results: list[dict], split: str = "val") -> Coverage:
    """The :class:`Coverage` of a result folder holding ``results``. Its stage record (ntdm.export
    .results.result_stage) gives the split and categories of the run, and the subsets as the
    subset folders the stage owns (every ``--subsets`` it was run or resumed with); the subsets
    of ``results`` count too. A record of another split than ``split`` raises ValueError."""
    from ntdm.fingerprint import read_record

    present = tuple(dict.fromkeys(r["subset"] for r in results))
    rec = read_record(infer_dir)
    if rec is None or rec.get("stage") != "infer":
        return Coverage(split, present, None, "results")
    settings = rec["settings"]
    if settings.get("split") != split:
        raise ValueError(f"{infer_dir}: results of split {settings.get('split')!r} (its stage record), "
                         f"evaluated against split {split!r}: pass --split {settings.get('split')}")
    owned = [o for o in rec.get("owned", ()) if not any(c in o for c in "*?[")]
    folders = {safe_name(s): s for s in present}
    subsets = tuple(dict.fromkeys(present + tuple(folders.get(o, o) for o in owned)))
    cats = settings.get("categories")
    return Coverage(split, subsets, None if cats is None else tuple(cats), "stage record")


def _datasets(data_root: str | os.PathLike, cover: Coverage) -> dict:
    """{subset: Pascal3DDataset} of the covered subsets."""
    from ntdm.data import Pascal3DDataset

    cats = None if cover.categories is None else list(cover.categories)
    return {s: Pascal3DDataset(data_root, split=cover.split, categories=cats, subset=s) for s in cover.subsets}


def match_results(results: list[dict], data_root: str | os.PathLike, split: str = "val",
                  datasets: dict | None = None) -> Iterator[tuple]:
    """(result, data set of its subset, index of its item) for every result, matched by subset and
    name, a subset at a time (in ``datasets`` {subset: data set} where given); raises ValueError
    naming a result whose image is not in the data."""
    from ntdm.data import Pascal3DDataset

    by_subset: dict[str, list[dict]] = {}
    for r in results:
        by_subset.setdefault(r["subset"], []).append(r)
    for subset, recs in by_subset.items():
        ds = (datasets or {}).get(subset) or Pascal3DDataset(data_root, split=split, subset=subset)
        index = {ds.name(k): k for k in range(len(ds))}
        for r in recs:
            if r["name"] not in index:
                raise ValueError(f"result {r['name']!r} ({subset}): no such image in {data_root}/{split}")
            yield r, ds, index[r["name"]]


def score_run(infer_dir: str | os.PathLike, data_root: str | os.PathLike, split: str = "val",
              allow_partial: bool = False) -> tuple[list[ImageScore], dict]:
    """Score the result folder ``infer_dir`` on every image it covers (:func:`run_coverage`): the
    results as :func:`score_results`, each covered image without a result as a failure
    (:func:`failure_score` with ``missing=True``); with ``allow_partial`` those are left out.
    Returns (scores, coverage record: ``split``, ``subsets``, ``categories``, ``source``,
    ``partial`` and ``missing`` {subset: images without a result})."""
    results, cover, datasets, absent = covered_images(infer_dir, data_root, split)
    scores = score_results(results, data_root, split, datasets)
    if not allow_partial:
        scores += [failure_score(datasets[subset], k, missing=True) for subset, ks in absent.items() for k in ks]
    record = {**asdict(cover), "partial": bool(allow_partial), "missing": {s: len(ks) for s, ks in absent.items()}}
    return scores, record


def covered_images(infer_dir: str | os.PathLike, data_root: str | os.PathLike,
                   split: str = "val") -> tuple[list[dict], Coverage, dict, dict[str, list[int]]]:
    """What a result folder answers for, as :func:`score_run` counts it: (its results, failed
    ones included; its :class:`Coverage`; {subset: data set} of the covered subsets; {subset:
    indices of the covered images without a result}). The scripts that score a run
    (scripts/flip_margins.py, scripts/amodal_area.py) count from it as the evaluation does."""
    results = load_results(infer_dir)
    cover = run_coverage(infer_dir, results, split)
    datasets = _datasets(data_root, cover)
    have = {(r["subset"], r["name"]) for r in results}
    absent = {s: [k for k in range(len(ds)) if (s, ds.name(k)) not in have] for s, ds in datasets.items()}
    return results, cover, datasets, absent


def score_results(results: list[dict], data_root: str | os.PathLike, split: str = "val",
                  datasets: dict | None = None) -> list[ImageScore]:
    """Compare each result with its ground-truth item (matched by subset and name, in
    ``datasets`` where given); a failed result scores as :func:`failure_score` (its image is not
    read). Only the images with results: :func:`score_run` scores every image a run covers."""
    scores = []
    for r, ds, k in match_results(results, data_root, split, datasets):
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


def _mark_partial(per_split: dict, record: dict, seed: int) -> None:
    """In place: every covered subset of a partially scored run says ``partial`` and how many of
    its images went unscored (``n_missing``); a subset with no result at all gets an empty entry."""
    for subset, n in record["missing"].items():
        m = per_split.setdefault(subset, summarize([], seed))
        m.update(partial=True, n_missing=n)


def overlay_sheet(split_dir: str | os.PathLike, data_root: str | os.PathLike, out: str | os.PathLike,
                  split: str = "val", columns: int = 4) -> Path:
    """A contact sheet (ntdm.export.sheet) of the overlays of one inference split folder
    (``INFER/L0``: ``NAME.json`` + ``NAME_overlay.png``), each captioned "true category ->
    predicted category, pose error in degrees" by :func:`score_results` (which names any image
    missing from the data). Returns ``out``."""
    results = [r for r in map(read_result, sorted(Path(split_dir).glob("*.json"))) if r.get("overlay")]
    if not results:
        raise FileNotFoundError(f"{split_dir}: no result JSON with an overlay beside it")
    scores = {sc.name: sc for sc in score_results(results, data_root, split)}
    tiles = [(r["overlay"], f"{scores[r['name']].category}->{r['category']} "
                            f"{math.degrees(scores[r['name']].pose_error):.0f} deg") for r in results]
    return contact_sheet(tiles, out, columns)


def evaluate_runs(runs: dict[str, str | os.PathLike], data_root: str | os.PathLike, out_dir: str | os.PathLike,
                  split: str = "val", settings: dict | None = None, extra: dict[str, list[ImageScore]] | None = None,
                  seed: int = 0, reference: str | None = None, allow_partial: bool = False) -> dict:
    """Score ``{method: infer_dir}`` (each on every image it covers, :func:`score_run`; with
    ``allow_partial`` on the images with results only, marked ``partial``), write metrics.json /
    tables.md / per_image.json / plots to ``out_dir``; ``extra`` adds methods scored elsewhere
    as per-image scores ``{method: [ImageScore]}`` (e.g. the baselines, which score every image),
    so that they are paired image by image too. ``seed`` seeds the bootstrap intervals. Every
    method but ``reference`` (default: the first of ``runs``) gets
    ``metrics[method][split]["paired"]``: its differences to the reference on the same images.
    settings.json records each run's coverage. Returns the metrics ``{method: {split: {...}}}``."""
    scores, coverage = {}, {}
    for method, d in runs.items():
        scores[method], coverage[method] = score_run(d, data_root, split, allow_partial)
    scores.update(extra or {})
    metrics = {method: summarize_by_split(s, seed) for method, s in scores.items()}
    for method, record in coverage.items():
        if record["partial"]:
            _mark_partial(metrics[method], record, seed)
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
                                 "split": split, "bootstrap_seed": seed, "reference": reference,
                                 "allow_partial": bool(allow_partial), "coverage": coverage, **(settings or {})},
                  per_cat)
    write_json(out / "per_image.json", {method: [asdict(x) for x in s] for method, s in scores.items()})
    plot_occlusion(metrics, out / "accuracy_vs_occlusion.png")
    plot_nuisances(metrics, out / "accuracy_per_nuisance.png")
    return metrics


def failed_images(metrics: dict[str, dict[str, dict]]) -> dict[str, int]:
    """``{method: images scored as failed, over all splits}`` of evaluate_runs' metrics: those
    whose inference failed and those without a result (not those a partial run left unscored);
    methods with none left out."""
    counts = {method: sum(m.get("n_failed", 0) + (0 if m.get("partial") else m.get("n_missing") or 0)
                          for m in per_split.values()) for method, per_split in metrics.items()}
    return {method: n for method, n in counts.items() if n}


def unscored_images(metrics: dict[str, dict[str, dict]]) -> dict[str, int]:
    """``{method: images a partial evaluation left out, over all splits}``, methods with none left out."""
    counts = {method: sum(m.get("n_missing") or 0 for m in per_split.values() if m.get("partial"))
              for method, per_split in metrics.items()}
    return {method: n for method, n in counts.items() if n}


__all__ = ["Coverage", "evaluate_runs", "failed_images", "failure_score", "load_results", "occlusion_table",
           "run_coverage", "score_results", "score_run", "unscored_images"]
