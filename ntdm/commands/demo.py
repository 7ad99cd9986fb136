"""``ntdm demo``: the whole pipeline on a small generated benchmark (see ntdm.demo).

Exit status 0; 3 when any method failed on any image (the run finishes the other images and
writes metrics.json and tables.md, where a failed image counts as wrong and the tables say how
many failed per cell; a rerun on the same --out tries the failed images again); 2 for bad input.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields, replace

from ntdm.commands import comma_list


def register(subparsers) -> None:
    from ntdm.demo import COMPARE_ROWS, DEMO_STAGES, DemoSettings
    from ntdm.device import add_device_argument

    p = subparsers.add_parser("demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                              help="make data, fit shapes, train, infer, evaluate (minutes on a CPU: docs/demo.md)")
    p.add_argument("--out", default="runs/demo",
                   help="output folder (resumed when it exists, stage by stage, with the same settings and code)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    add_device_argument(p)
    for f in fields(DemoSettings):
        if f.name == "compare":
            continue  # its own flag below: bare --compare means every row group
        if f.type in ("int", "float", "str", "int | None"):
            kind = {"int": int, "float": float, "str": str, "int | None": int}[f.type]
            p.add_argument("--" + f.name.replace("_", "-"), type=kind, default=None, help=f"default {f.default}")
        elif f.type == "tuple[str, ...]":
            p.add_argument("--" + f.name.replace("_", "-"), type=comma_list, default=None,
                           help=f"comma-separated, default {','.join(f.default) or 'none'}")
    p.add_argument("--compare", nargs="?", const=COMPARE_ROWS, default=None, type=_rows, metavar="ROWS",
                   help="also the comparison rows of Table 3: a comma list of " + ",".join(COMPARE_ROWS)
                        + " (ablations: w/o BG, fix shape, random/average latent init; backend: the other "
                        "renderer; single-bin: a b = 1 model; baselines: Res-Pose and Res-Class); "
                        "bare --compare: all of them")
    p.add_argument("--overwrite", nargs="?", const=True, default=False, type=_stages, metavar="STAGES",
                   help="recompute the named stages (a comma list of " + ",".join(DEMO_STAGES) + ") and every "
                        "stage that reads them, deleting their outputs; bare --overwrite: every stage. Needed "
                        "when OUT holds results of other settings or code (the error names the stage)")
    p.set_defaults(func=main)


def _stages(text: str) -> tuple[str, ...]:
    """--overwrite's comma list of demo stages, checked at parse time."""
    from ntdm.demo import overwritten_stages

    names = comma_list(text)
    try:
        overwritten_stages(names)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if not names:
        raise argparse.ArgumentTypeError(f"expected a comma list of stages, got {text!r}")
    return names


def _rows(text: str) -> tuple[str, ...]:
    """--compare's comma list of row groups ("all" = every one), checked at parse time."""
    from ntdm.demo import COMPARE_ROWS, check_compare_rows

    rows = COMPARE_ROWS if text == "all" else comma_list(text)
    if not rows:
        raise argparse.ArgumentTypeError(f"expected a comma list of {','.join(COMPARE_ROWS)} or all, got {text!r}")
    try:
        return check_compare_rows(rows)
    except ValueError as err:  # the settings' own check, as an argparse error
        raise argparse.ArgumentTypeError(str(err)) from None


def settings_from_args(args: argparse.Namespace):
    """The DemoSettings of a parsed ``ntdm demo`` command line: the defaults, with every field the
    command line set (a flag is named like its field)."""
    from ntdm.demo import DemoSettings

    changes = {f.name: getattr(args, f.name) for f in fields(DemoSettings) if getattr(args, f.name, None) is not None}
    if args.compare is not None:
        changes["compare"] = args.compare
    return replace(DemoSettings(), **changes)


def main(args: argparse.Namespace) -> int:
    from ntdm.demo import run_demo
    from ntdm.evaluation.metrics import SPLITS_NUISANCE
    from ntdm.evaluation.tables import nuisance_table, occlusion_table
    from ntdm.extras import require

    require("data", "ntdm demo")  # it generates its benchmark, and plots its results
    require("plots", "ntdm demo")
    res = run_demo(args.out, args.seed, settings_from_args(args), progress=not args.quiet,
                   device=args.device, overwrite=args.overwrite)
    print(f"test split:\n{occlusion_table(res['metrics'])}")
    held = tuple(n for n in SPLITS_NUISANCE if any(n in m for m in res["metrics"].values()))
    if held:
        print(f"out-of-distribution subsets of the test split:\n{nuisance_table(res['metrics'], held)}")
    if "metrics_shift" in res:
        print(f"domain-shift split (a second image pipeline):\n{occlusion_table(res['metrics_shift'])}")
    print("stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in res["times_s"].items()))
    for k, v in res["paths"].items():
        print(f"{k:>8}: {v}")
    if res["failed"]:
        from ntdm.inference.batch import EXIT_IMAGES_FAILED

        print("images failed (counted as wrong in the metrics): "
              + ", ".join(f"{m}: {n}" for m, n in res["failed"].items()), file=sys.stderr)
        return EXIT_IMAGES_FAILED
    return 0
