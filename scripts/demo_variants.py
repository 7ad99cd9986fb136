#!/usr/bin/env python
"""More inference settings on a finished demo run, scored beside everything the demo wrote.

Runs inference on the demo's validation images with each named variant of the demo's settings
(its model, shapes and data, nothing retrained; ``default`` is the demo's settings themselves, the
row every other is paired with when it comes first), then scores them together with the demo's
own runs (``infer/`` and, after ``ntdm demo --compare``, ``infer_ablations/*``, as its
settings.json names them) when those ran on the same split, and with the feed-forward baselines
it trained (scored again, so they are timed too); writes
``DEMO/variants/{metrics.json, tables.md, accuracy_vs_occlusion.png}`` and prints the tables.
Each variant resumes (images already done are skipped). Choose settings here, on ``val``: the
demo reports the held-out ``test`` images. ``--split test`` scores a setting chosen on ``val`` on
the demo's ``test`` images, beside the demo's own test run and baselines (folders
``DEMO/infer_variants_test/NAME``, results ``DEMO/variants_test/``).

    .venv/bin/python scripts/demo_variants.py --demo runs/demo --variants default,starts-3,stride-4
    .venv/bin/python scripts/demo_variants.py --demo runs/demo --variants no-flip --split test
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

# name: InferenceConfig overrides
VARIANTS = {
    "default": {},  # the demo's own settings on the validation images: the row the others pair with
    "clutter-max": {"clutter": "max"},
    "clutter-mean": {"clutter": "mean"},
    "starts-2": {"starts": 2},
    "starts-3": {"starts": 3},
    "flip": {"flip_start": True},  # with the CPU default's margin (0.003)
    "flip-margin-0": {"flip_start": True, "flip_margin": 0.0},  # the lower final loss always wins
    "no-flip": {"flip_start": False},  # the CPU default before the flip start (one start per category)
    "stride-4": {"feature_stride": 4},
    "steps-60": {"steps": 60},
    "coverage-cost": {"coverage_cost": True},
}


def _located(demo: Path, recorded: str) -> Path:
    """A run folder the demo recorded, found again if the demo folder was moved or the recorded
    path is relative to another working directory."""
    path = Path(recorded)
    if path.is_dir():
        return path
    parts = path.parts
    for anchor in ("infer_ablations", "infer"):
        if anchor in parts:
            return demo.joinpath(*parts[parts.index(anchor):])
    raise FileNotFoundError(f"{demo}/settings.json: run folder {recorded} not found")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--demo", default="runs/demo", help="a finished `ntdm demo` folder")
    p.add_argument("--variants", default="default,starts-3",
                   help=f"comma-separated, from {', '.join(VARIANTS)}")
    p.add_argument("--split", default="val", choices=("val", "test"),
                   help="the images to score (default val, where settings are chosen; test: to report one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None,
                   help="inference worker processes (default: the demo's infer_workers)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)

    from ntdm.baselines import evaluate_feedforward, load_feedforward
    from ntdm.demo import BASELINE_NAMES, finished_demo_settings
    from ntdm.evaluation.run import evaluate_runs
    from ntdm.evaluation.tables import ablation_table, occlusion_table
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.models import load_models

    demo = Path(args.demo)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        p.error(f"--variants: unknown {unknown}; expected names from {list(VARIANTS)}")
    try:
        s, recorded = finished_demo_settings(demo)
    except FileNotFoundError as e:
        p.error(f"--demo: {e}")
    saved = recorded.get("demo", {})
    trained, shapes = load_models(demo / "train", demo / "shapes")
    base = s.inference_config()
    data = demo / "data"

    # the variants, then the demo's own runs under the names it gave them (its settings.json) if
    # they ran on the same split (the demo's default reports `test`)
    split = args.split
    suffix = "" if split == "val" else f"_{split}"
    runs = {}
    for name in names:
        d = demo / f"infer_variants{suffix}" / name
        infer_dataset(data, d, trained, shapes, replace(base, **VARIANTS[name]), backend=s.backend,
                      subsets=s.subsets, split=split, seed=args.seed, export_mesh=False, progress=not args.quiet,
                      search_dir=demo / "train" / "search_maps",  # the demo's maps, when the settings match
                      workers=args.workers or s.infer_workers, model_dirs=(demo / "train", demo / "shapes"))
        runs[f"NTDM ({s.backend}, {name})"] = d
    if recorded.get("split", "val") == split:
        runs.update({name: _located(demo, d) for name, d in
                     recorded.get("runs", {"NTDM (" + s.backend + ")": str(demo / "infer")}).items()})
    extra = {}
    for task, name in BASELINE_NAMES.items():  # scored again (fast), so that they are timed on this machine too
        if (demo / "baselines" / task / "baseline.pt").is_file():
            model = load_feedforward(demo / "baselines" / task)
            extra[name] = evaluate_feedforward(model, data, s.subsets, split)  # per image: paired with NTDM's
    metrics = evaluate_runs(runs, data, demo / f"variants{suffix}", split=split, settings={"seed": args.seed, "demo": saved,
                                                                     "variants": {n: VARIANTS[n] for n in names}},
                            extra=extra, seed=args.seed)
    print(occlusion_table(metrics))
    for lv in s.levels:
        print(ablation_table(metrics, lv))
    print(f"written: {demo / f'variants{suffix}'}/metrics.json, tables.md, accuracy_vs_occlusion.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
