#!/usr/bin/env python
"""Do two inference runs predict the same? For every image both result folders hold: the same
class, and the rotation between their poses below ``--deg`` degrees (an image that failed in one
run counts as a disagreement, failed in both as an agreement; ``failed_a`` / ``failed_b`` count
them). Prints a Markdown table per
subset and writes JSON (``--json``); e.g. the search from pre-rendered maps against the direct
search on the same images:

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
    common = sorted(set(a) & set(b))
    if not common:
        raise SystemExit(f"{run_a} and {run_b} share no image")
    rows = []
    for key in common:
        ra, rb = a[key], b[key]
        failed_a, failed_b = ra.get("status") == STATUS_FAILED, rb.get("status") == STATUS_FAILED
        if failed_a or failed_b:  # a failed image has no pose: the runs agree only if both failed
            same_class = failed_a and failed_b
            gap = 0.0 if same_class else 180.0
        else:
            gap = math.degrees(float(rotation_error(torch.tensor(ra["R"], dtype=torch.float64),
                                                    torch.tensor(rb["R"], dtype=torch.float64))))
            same_class = ra["category"] == rb["category"]
        rows.append({"subset": key[0], "name": key[1], "same_class": same_class, "pose_gap_deg": gap,
                     "agree": same_class and gap < deg, "failed_a": failed_a, "failed_b": failed_b,
                     "time_a_s": ra.get("time_s"), "time_b_s": rb.get("time_s")})
    by_subset = {}
    for sub in sorted({r["subset"] for r in rows}) + ["all"]:
        rs = [r for r in rows if sub in ("all", r["subset"])]
        by_subset[sub] = {"n": len(rs), "agree": float(np.mean([r["agree"] for r in rs])),
                          "same_class": float(np.mean([r["same_class"] for r in rs])),
                          "median_gap_deg": statistics.median(r["pose_gap_deg"] for r in rs),
                          "failed_a": sum(r["failed_a"] for r in rs), "failed_b": sum(r["failed_b"] for r in rs),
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
    print(f"| subset | images | same class and pose within {args.deg:g} deg | same class | median pose gap deg "
          "| median s / image A | B |")
    print("|---|---|---|---|---|---|---|")
    for sub, m in res["subsets"].items():
        print(f"| {sub} | {m['n']} | {100 * m['agree']:.1f} % | {100 * m['same_class']:.1f} % | "
              f"{m['median_gap_deg']:.2f} | {m['median_time_a_s']:.2f} | {m['median_time_b_s']:.2f} |")
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
