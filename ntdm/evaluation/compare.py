"""Do two inference runs predict the same? For every image of the subsets both result folders
hold: the same class, and the rotation between their poses below ``deg`` degrees
(``ntdm compare-runs``).

An image without a pose in a run (``status: "failed"``, or no result JSON in a subset the other
run has it in) has nothing to agree with, as ``ntdm evaluate`` scores it as wrong
(docs/evaluation-counting.md): failed or missing in one run, it is a disagreement; in both, it is
neither an agreement nor a disagreement of predictions and is reported apart (``both_failed``),
still counted in ``n``. ``failed_a`` / ``failed_b`` count the images without a pose in each run,
``missing_a`` / ``missing_b`` those of them with no result JSON. E.g. the search from
pre-rendered maps against the direct search on the same images::

    ntdm infer ... --out runs/cached            # default: --search cached
    ntdm infer ... --out runs/direct --search direct
    ntdm compare-runs runs/cached runs/direct --json runs/agreement.json
"""
from __future__ import annotations

import math
import os
import statistics

import numpy as np
import torch

from ntdm.camera import rotation_error
from ntdm.evaluation.run import load_results
from ntdm.export.results import STATUS_FAILED


def compare_runs(run_a: str | os.PathLike, run_b: str | os.PathLike, deg: float = 2.0) -> dict:
    """The agreement of two inference result folders on the images both hold.

    Args:
        run_a, run_b: ``ntdm infer`` output folders.
        deg: the largest rotation between two poses (degrees) that counts as the same pose.

    Returns:
        A dict with ``run_a``, ``run_b``, ``deg``; ``subsets``, per subset and ``"all"``: ``n``,
        ``agree`` and ``same_class`` (fractions), ``both_failed``, ``median_gap_deg`` (None
        without two poses), ``failed_a``, ``failed_b``, ``missing_a``, ``missing_b``,
        ``median_time_a_s``, ``median_time_b_s``; and ``images``, one row per image with
        ``subset``, ``name``, ``same_class``, ``pose_gap_deg`` (None without two poses),
        ``agree``, ``both_failed``, ``failed_a``, ``failed_b``, ``missing_a``, ``missing_b``,
        ``time_a_s``, ``time_b_s``.

    Raises:
        ValueError: the two folders share no subset.
    """
    a = {(r["subset"], r["name"]): r for r in load_results(run_a)}
    b = {(r["subset"], r["name"]): r for r in load_results(run_b)}
    subsets = {s for s, _ in a} & {s for s, _ in b}
    keys = sorted(k for k in set(a) | set(b) if k[0] in subsets)
    if not keys:
        raise ValueError(f"{run_a} and {run_b} share no subset")
    missing = {"status": STATUS_FAILED}  # no result JSON: no pose, as a failed result
    rows = []
    for key in keys:
        ra, rb = a.get(key, missing), b.get(key, missing)
        failed_a, failed_b = ra.get("status") == STATUS_FAILED, rb.get("status") == STATUS_FAILED
        if failed_a or failed_b:  # no pose to compare: a disagreement, or both failed (apart)
            same_class, gap = False, None
        else:
            gap = math.degrees(float(rotation_error(torch.tensor(ra["R"], dtype=torch.float64),
                                                    torch.tensor(rb["R"], dtype=torch.float64))))
            same_class = ra["category"] == rb["category"]
        rows.append({"subset": key[0], "name": key[1], "same_class": same_class, "pose_gap_deg": gap,
                     "agree": same_class and gap is not None and gap < deg, "both_failed": failed_a and failed_b,
                     "failed_a": failed_a, "failed_b": failed_b,
                     "missing_a": key not in a, "missing_b": key not in b,
                     "time_a_s": ra.get("time_s"), "time_b_s": rb.get("time_s")})
    by_subset = {}
    for sub in sorted({r["subset"] for r in rows}) + ["all"]:
        rs = [r for r in rows if sub in ("all", r["subset"])]
        gaps = [r["pose_gap_deg"] for r in rs if r["pose_gap_deg"] is not None]
        by_subset[sub] = {"n": len(rs), "agree": float(np.mean([r["agree"] for r in rs])),
                          "same_class": float(np.mean([r["same_class"] for r in rs])),
                          "both_failed": sum(r["both_failed"] for r in rs),
                          "median_gap_deg": statistics.median(gaps) if gaps else None,
                          **{k: sum(r[k] for r in rs) for k in ("failed_a", "failed_b", "missing_a", "missing_b")},
                          "median_time_a_s": statistics.median(r["time_a_s"] or 0.0 for r in rs),
                          "median_time_b_s": statistics.median(r["time_b_s"] or 0.0 for r in rs)}
    return {"run_a": str(run_a), "run_b": str(run_b), "deg": deg, "subsets": by_subset, "images": rows}


def agreement_table(result: dict) -> str:
    """The Markdown table of a :func:`compare_runs` result, one row per subset and "all"."""
    lines = [f"| subset | images | same class and pose within {result['deg']:g} deg | same class | both failed "
             "| failed A / B (missing) | median pose gap deg | median s / image A | B |",
             "|---|---|---|---|---|---|---|---|---|"]
    for sub, m in result["subsets"].items():
        gap = "-" if m["median_gap_deg"] is None else f"{m['median_gap_deg']:.2f}"
        lines.append(f"| {sub} | {m['n']} | {100 * m['agree']:.1f} % | {100 * m['same_class']:.1f} % | "
                     f"{m['both_failed']} | {m['failed_a']} ({m['missing_a']}) / {m['failed_b']} ({m['missing_b']}) | "
                     f"{gap} | {m['median_time_a_s']:.2f} | {m['median_time_b_s']:.2f} |")
    return "\n".join(lines)
