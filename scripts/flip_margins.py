#!/usr/bin/env python
"""Which ``--flip-margin``? Pose accuracy of one ``--flip-start`` run under every margin, recomputed.

A run with ``ntdm infer --flip-start`` records every start it fitted (the result JSON's
``starts``: the search's pick first, flip starts last, each with its final pose and loss). The
fits do not depend on the margin, only the choice among them does
(``ntdm.inference.choice.choose_start``), so one run answers for every margin: per image, per fitted
category, the start the margin would choose; then the category by the lowest chosen loss plus its
coverage cost (the ``separate`` rule of ``ntdm infer``); then that start's pose against the
annotation. Choose the margin on a ``val`` run; report on ``test``.

Every image the run covers counts, as ``ntdm evaluate`` counts it (docs/evaluation-counting.md):
an image whose result failed or that has no result is in ``n`` and is wrong under every margin
(``failed``, ``missing``); it is not a mirror, having no pose.

    .venv/bin/python scripts/flip_margins.py runs/X/infer_flip --data runs/X/data --split val \\
        --margins 0,0.002,0.005,0.01,0.02 --json margins.json
    JSON: {"margins": [...], "levels": {level: {"n", "failed", "missing", "acc": [per margin],
           "flips": [per margin], "switched": [per margin: images whose chosen start is a flip]}},
           "infer_dir", "split"}

``flips``: poses more than 2.5 rad (143 degrees) from the truth, the front/back mirrors.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

WRONG = math.pi / 6  # the accuracy threshold the demo reports
FLIP = 2.5  # rad: a pose error beyond this is a front/back mirror


def choose(starts: list[dict], margin: float) -> dict:
    """The start ``ntdm.inference.fit.fit_categories`` chooses under ``margin``, from the result
    JSON's ``starts`` entries (:func:`~ntdm.inference.choice.chosen_start`'s rule)."""
    from ntdm.inference.choice import choose_start

    best = 0
    for i, o in enumerate(starts[1:], 1):
        if choose_start(o["loss"], o["flip"], starts[best]["loss"], starts[best]["flip"], margin):
            best = i
    return starts[best]


def predicted(result: dict, margin: float) -> tuple[str, dict]:
    """(category, chosen start) of a result under ``margin``: per fitted category its chosen start,
    the category by the lowest chosen loss plus its coverage cost (0 when none was charged)."""
    costs = result.get("coverage_costs") or {}
    chosen = {c: choose(s, margin) for c, s in result["starts"].items()}
    cat = min(chosen, key=lambda c: chosen[c]["loss"] + costs.get(c, 0.0))
    return cat, chosen[cat]


def sweep(infer_dir: Path, data: Path, split: str, margins: list[float]) -> dict:
    """Per level: images (the failed and missing among them), and per margin the accuracy within
    pi/6, the mirrors, the switched images."""

    from ntdm.camera import pose_rotation
    from ntdm.evaluation.metrics import pose_errors
    from ntdm.evaluation.run import covered_images, match_results
    from ntdm.export.results import STATUS_FAILED

    every, _, datasets, absent = covered_images(infer_dir, data, split)
    missing = [r["name"] for r in every if r["status"] != STATUS_FAILED and "starts" not in r]
    if missing:
        raise SystemExit(f"{infer_dir}: {len(missing)} results without 'starts' (e.g. {missing[0]}): "
                         "rerun `ntdm infer --flip-start` with this version")
    levels: dict[str, dict] = {}

    def level(subset: str) -> dict:
        return levels.setdefault(subset, {"n": 0, "failed": 0, "missing": 0, "acc": [0] * len(margins),
                                          "flips": [0] * len(margins), "switched": [0] * len(margins)})

    for subset, ks in absent.items():  # a covered image without a result: in n, wrong under every margin
        if not ks:
            continue
        row = level(subset)
        row["n"] += len(ks)
        row["missing"] += len(ks)
    for r, ds, k in match_results(every, data, split, datasets):
        row = level(ds.subset)
        row["n"] += 1
        if r["status"] == STATUS_FAILED:  # the same
            row["failed"] += 1
            continue
        item = ds[k]
        R_gt = pose_rotation(item["azimuth"], item["elevation"], item["theta"]).double().numpy()
        for i, m in enumerate(margins):
            _, s = predicted(r, m)
            a, e, t = s["result"][:3]
            R = pose_rotation(a, e, t).double().numpy()
            err = float(pose_errors(R[None], R_gt[None])[0])
            row["acc"][i] += int(err < WRONG)
            row["flips"][i] += int(err > FLIP)
            row["switched"][i] += int(s["flip"])
    return {"margins": margins, "levels": dict(sorted(levels.items())), "infer_dir": str(infer_dir), "split": split}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("infer_dir", type=Path, help="an `ntdm infer --flip-start` result folder")
    p.add_argument("--data", type=Path, required=True, help="its data root (the ground truth)")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--margins", default="0,0.002,0.005,0.01,0.02",
                   help="comma-separated margins (reconstruction loss), each >= 0")
    p.add_argument("--json", help="write the table here")
    args = p.parse_args(argv)
    try:
        margins = [float(x) for x in args.margins.split(",") if x.strip()]
    except ValueError:
        p.error(f"--margins: expected comma-separated numbers, got {args.margins!r}")
    if not margins or any(not math.isfinite(m) or m < 0 for m in margins):
        p.error(f"--margins: expected finite numbers >= 0, got {args.margins!r}")
    out = sweep(args.infer_dir, args.data, args.split, margins)
    print("| level | images | " + " | ".join(f"margin {m:g}: right / mirrors / switched" for m in margins) + " |")
    print("|---|---|" + "---|" * len(margins))
    for lv, row in out["levels"].items():
        cells = [f"{100 * a / row['n']:.1f} % ({a}) / {f} / {s}"
                 for a, f, s in zip(row["acc"], row["flips"], row["switched"])]
        n = f"{row['n']} ({row['failed']} failed, {row['missing']} missing)" if row["failed"] or row["missing"] \
            else str(row["n"])
        print(f"| {lv} | {n} | " + " | ".join(cells) + " |")
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, out)
        print(f"written: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
