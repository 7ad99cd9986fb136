"""Why fits go wrong: how much the predicted amodal mask swells over the true one, which class
wins when the wrong one does and by how much, and whether the search or the fit decided it.

Per image (a result JSON of ``ntdm infer`` against its annotation):

- ``area_ratio``: predicted amodal area / true amodal area;
- ``correct``: the reported class is the true one; ``decided_by``: ``"search"`` when the true class
  was pruned after the initial search (only the search's losses compared it), else ``"fit"``;
- ``margin``: how much lower the winning class's loss was than the true class's at the stage that
  decided (initial-search loss, or final loss; coverage costs included where they were charged):
  ``loss(true) - loss(winner)``, positive when the wrong class won, negative margins say by how
  much the right one won;
- ``shared_pose_correct``: the paper's all-classes-under-the-predicted-parameters rule.

:func:`diagnose` summarises them per subset and category; ``ntdm evaluate --diagnose`` prints the
table and writes ``diagnosis.json``. A failed image has no fit to diagnose: it is counted as
``failed`` and left out of every other column.
"""
from __future__ import annotations

import os
import statistics
from dataclasses import asdict, dataclass

from ntdm.export.results import STATUS_FAILED
from ntdm.io import read_mask_png, to_numpy

SWELL_THRESHOLDS = (1.5, 2.0)  # area ratios counted in the summary


@dataclass(frozen=True)
class ImageDiagnosis:
    name: str
    subset: str
    category: str  # the true class
    predicted: str
    correct: bool
    shared_pose_correct: bool | None
    decided_by: str  # "search" or "fit"
    margin: float | None  # loss(true) - loss(winner) at the deciding stage; None when the true class has no loss
    area_ratio: float | None  # predicted / true amodal area; None without a true mask


def _charged(result: dict, losses: dict[str, float]) -> dict[str, float]:
    costs = result.get("coverage_costs") or {}
    return {c: v + costs.get(c, 0.0) for c, v in losses.items()}


def diagnose_result(result: dict, item: dict) -> ImageDiagnosis:
    """The diagnosis of one finished result JSON against its data set item."""
    true = item["category"]
    pruned = set(result.get("pruned", []))
    decided_by = "search" if true in pruned else "fit"
    losses = _charged(result, result["init_losses"] if decided_by == "search" else result["losses"])
    winner = min(losses, key=losses.get)
    margin = losses[true] - losses[winner] if true in losses else None
    ratio = None
    if item.get("amodal_mask") is not None:
        gt = to_numpy(item["amodal_mask"]).astype(bool)
        pred = read_mask_png(result["amodal_mask"]).astype(bool)
        ratio = float(pred.sum() / max(gt.sum(), 1))
    shared = result.get("category_shared_pose")
    return ImageDiagnosis(result["name"], result["subset"], true, result["category"], result["category"] == true,
                          None if shared is None else shared == true, decided_by, margin, ratio)


def diagnose_results(results: list[dict], data_root: str | os.PathLike, split: str = "val"
                     ) -> tuple[list[ImageDiagnosis], dict[tuple[str, str], int]]:
    """(diagnoses of the finished results, {(subset, category): failed images})."""
    from ntdm.evaluation.run import match_results

    out, failed = [], {}
    for r, ds, k in match_results(results, data_root, split):
        if r["status"] == STATUS_FAILED:
            key = (ds.subset, ds.items[k][0])
            failed[key] = failed.get(key, 0) + 1
            continue
        out.append(diagnose_result(r, ds[k]))
    return out, failed


def summarize(diagnoses: list[ImageDiagnosis], failed: dict[tuple[str, str], int] | None = None) -> list[dict]:
    """One row per (subset, category) and per subset over all categories ("all")."""
    failed = failed or {}
    groups: dict[tuple[str, str], list[ImageDiagnosis]] = {}
    for d in diagnoses:
        groups.setdefault((d.subset, d.category), []).append(d)
        groups.setdefault((d.subset, "all"), []).append(d)
    for (subset, cat), n in failed.items():
        groups.setdefault((subset, cat), [])
        groups.setdefault((subset, "all"), [])
    rows = []
    for (subset, cat), ds in sorted(groups.items()):
        ratios = [d.area_ratio for d in ds if d.area_ratio is not None]
        wrong = [d for d in ds if not d.correct]
        margins = [d.margin for d in wrong if d.margin is not None]
        n_failed = sum(n for (s, c), n in failed.items() if s == subset and (cat == "all" or c == cat))
        shared = [d.shared_pose_correct for d in ds if d.shared_pose_correct is not None]
        rows.append({
            "subset": subset, "category": cat, "n": len(ds), "failed": n_failed,
            "median_area_ratio": statistics.median(ratios) if ratios else None,
            **{f"area_over_{t:g}x": sum(r > t for r in ratios) for t in SWELL_THRESHOLDS},
            "wrong_class": len(wrong),
            "wrong_by_search": sum(d.decided_by == "search" for d in wrong),
            "wrong_by_fit": sum(d.decided_by == "fit" for d in wrong),
            "median_wrong_margin": statistics.median(margins) if margins else None,
            "wrong_to": {c: sum(d.predicted == c for d in wrong) for c in sorted({d.predicted for d in wrong})},
            "separate_correct": sum(d.correct for d in ds),
            "shared_pose_correct": sum(shared) if shared else None,
            "rules_disagree": sum(d.shared_pose_correct is not None and d.shared_pose_correct != d.correct
                                  for d in ds),
        })
    return rows


def table(rows: list[dict]) -> str:
    """The summary as a Markdown table."""
    head = ("| subset | category | n | failed | median area ratio | > 1.5x | > 2x | wrong class (search / fit) "
            "| median wrong margin | separate / shared-pose right | rules disagree |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        med = "-" if r["median_area_ratio"] is None else f"{r['median_area_ratio']:.2f}"
        mar = "-" if r["median_wrong_margin"] is None else f"{r['median_wrong_margin']:.4f}"
        shared = "-" if r["shared_pose_correct"] is None else str(r["shared_pose_correct"])
        lines.append(f"| {r['subset']} | {r['category']} | {r['n']} | {r['failed']} | {med} | {r['area_over_1.5x']} "
                     f"| {r['area_over_2x']} | {r['wrong_class']} ({r['wrong_by_search']} / {r['wrong_by_fit']}) "
                     f"| {mar} | {r['separate_correct']} / {shared} | {r['rules_disagree']} |")
    return "\n".join(lines)


def diagnose(infer_dir: str | os.PathLike, data_root: str | os.PathLike, split: str = "val") -> dict:
    """``{"rows": summary rows, "images": per-image diagnoses}`` of one result folder."""
    from ntdm.evaluation.run import load_results

    diagnoses, failed = diagnose_results(load_results(infer_dir), data_root, split)
    return {"rows": summarize(diagnoses, failed), "images": [asdict(d) for d in diagnoses]}

