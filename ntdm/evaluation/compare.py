#!/usr/bin/env python
"""Do two inference runs predict the same? For every image of the subsets both result folders
hold: the same class, and the rotation between their poses below ``--deg`` degrees. An image
without a pose in a run (``status: "failed"``, or no result JSON in a subset the other run has it
in) has nothing to agree with, as ``ntdm evaluate`` scores it as wrong (docs/evaluation-counting.md):
failed or missing in one run, it is a disagreement; in both, it is neither an agreement nor a
disagreement of predictions and is reported apart (``both_failed``), still counted in ``n``.
``failed_a`` / ``failed_b`` count the images without a pose in each run, ``missing_a`` /
``missing_b`` those of them with no result JSON. Prints a Markdown table per subset and writes
JSON (``--json``); e.g. the search from pre-rendered maps against the direct search on the same
images:

    ntdm infer ... --out runs/cached            # default: --search cached
    ntdm infer ... --out runs/direct --search direct
    .venv/bin/python scripts/compare_runs.py runs/cached runs/direct --json runs/agreement.json
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys

import numpy as np


def compare(run_a: str, run_b: str, deg: float = 2.0) -> dict:
    import torch

    from ntdm.camera import rotation_error
    from ntdm.evaluation.run import load_results
    from ntdm.export.results import STATUS_FAILED

    a = {(r["subset"], r["name"]): r for r in load_results(run_a)}
    b = {(r["subset"], r["name"]): r for r in load_results(run_b)}
    subsets = {s for s, _ in a} & {s for s, _ in b}
    keys = sorted(k for k in set(a) | set(b) if k[0] in subsets)
    if not keys:
        raise SystemExit(f"{run_a} and {run_b} share no subset")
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
    return {"run_a": run_a, "run_b": run_b, "deg": deg, "subsets": by_subset, "images": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_a")
    p.add_argument("run_b")
    p.add_argument("--deg", type=float, default=2.0, help="largest pose gap that counts as the same pose")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    res = compare(args.run_a, args.run_b, args.deg)
    print(f"| subset | images | same class and pose within {args.deg:g} deg | same class | both failed "
          "| failed A / B (missing) | median pose gap deg | median s / image A | B |")
    print("|---|---|---|---|---|---|---|---|---|")
    for sub, m in res["subsets"].items():
        gap = "-" if m["median_gap_deg"] is None else f"{m['median_gap_deg']:.2f}"
        print(f"| {sub} | {m['n']} | {100 * m['agree']:.1f} % | {100 * m['same_class']:.1f} % | {m['both_failed']} | "
              f"{m['failed_a']} ({m['missing_a']}) / {m['failed_b']} ({m['missing_b']}) | {gap} | "
              f"{m['median_time_a_s']:.2f} | {m['median_time_b_s']:.2f} |")
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
