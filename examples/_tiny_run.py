"""A trained model for the examples that need one: a finished demo run, or a tiny one made here.

``trained_run(args)`` returns the folder of a run with ``data/``, ``shapes/`` and ``train/`` (the
layout of ``ntdm demo``): ``--run DIR`` when given (e.g. ``runs/demo`` after ``make demo``), else
a tiny run built under ``OUT/tiny_run`` with the public API (two categories, a few 48x64 images,
a level-2 shape model, one epoch: minutes, and features that are barely trained). Its stages
resume, so a second example reuses it.
"""
from __future__ import annotations

from pathlib import Path

CATEGORIES = ("car", "aeroplane")


def add_run_argument(p) -> None:
    p.add_argument("--run", type=Path, default=None,
                   help="a finished demo run (data/, shapes/, train/), e.g. runs/demo; default: a tiny one in OUT/tiny_run")


def trained_run(args) -> Path:
    if args.run is not None:
        return args.run
    from ntdm.data.generate import Settings, generate
    from ntdm.extras import require
    from ntdm.geometry import ShapeFitConfig, fit_shapes
    from ntdm.training import FAST, TrainConfig, train

    require("data", "the examples' tiny training run")
    root = args.out / "tiny_run"
    print(f"training a tiny model in {root} (pass --run runs/demo to use the demo's)")
    generate(root / "data", Settings(categories=CATEGORIES, per_category=2, levels=("L0",), val_per_level=1,
                                     test_per_level=1, nuisances=(), val_per_nuisance=0, instances=1,
                                     heldout_instances=0, heldout_subtypes=0, train_subtypes=2,
                                     height=48, width=64, focal=210.0, spp=1, seed=args.seed), workers=1, progress=False)
    fit_shapes(root / "data" / "CAD", root / "shapes", ShapeFitConfig.fast(steps=10, level=2, n_points=512, eval_samples=1000), seed=args.seed,
               progress=False)
    train(root / "data", root / "shapes", root / "train",
          TrainConfig(seed=args.seed).replace(**{**FAST, "epochs": 1, "feature_dim": 16,
                                                       # a thin 48x64 aeroplane may show no texel: counted, not fatal
                                                       "max_fault_fraction": 0.5}),
          categories=list(CATEGORIES), progress=False)
    return root
