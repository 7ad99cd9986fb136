"""``ntdm evaluate``: metrics, paper-layout tables and plots of inference result folders.

Every image the split's lists name for the subsets (and categories) a run covers is scored: a
failed image and an image without a result both count as wrong, shown as ``n (k failed, m
missing)``. ``--allow-partial`` scores only the images with results and says "partial".
The rules: docs/evaluation-counting.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def _run(text: str) -> tuple[str, str]:
    """``METHOD=INFER_DIR`` (or a bare ``INFER_DIR``, method "NTDM") -> (method, dir). A name or a
    path may itself hold "=": the split is the first "=" after which an existing folder follows
    (the first "=" when none does, so that the missing folder is the one reported)."""
    cuts = [i for i, ch in enumerate(text) if ch == "="]
    at = next((i for i in cuts if Path(text[i + 1:]).is_dir()), None)
    if at is None:
        if not cuts or Path(text).is_dir():  # a bare folder (its name may hold "=")
            return "NTDM", text
        at = cuts[0]
    return text[:at], text[at + 1:]


def _unique_methods(runs: list[tuple[str, str]]) -> dict[str, str]:
    """{method: dir}; two folders under one method name are refused (the second would replace the
    first)."""
    out: dict[str, str] = {}
    for method, path in runs:
        if method in out:
            raise ValueError(f"ntdm evaluate: method {method!r} is given twice ({out[method]} and {path}); "
                             f"name each folder, e.g. {method}-a={out[method]} {method}-b={path}")
        out[method] = path
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="score inference results: metrics.json, tables.md, plots",
                              description=__doc__)
    p.add_argument("runs", nargs="+", type=_run, help="METHOD=INFER_DIR (or just INFER_DIR for NTDM)")
    p.add_argument("--data", required=True, help="data root with the ground truth")
    p.add_argument("--out", required=True, help="results folder")
    p.add_argument("--split", default="val",
                   help="the data set's split the results are of (val, test, shift, ...; the loader names them all)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the bootstrap intervals (recorded in settings.json; the same seed, the same numbers)")
    p.add_argument("--diagnose", action="store_true",
                   help="also diagnose each run (ntdm.evaluation.diagnosis: amodal swelling, wrong-class margins, "
                        "search or fit, the two class rules) into OUT/diagnosis.json")
    p.add_argument("--allow-partial", action="store_true",
                   help="score only the images that have a result JSON (the tables then say 'partial'); by default "
                        "every image of the run's subsets counts, one without a result as wrong ('missing')")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.evaluation.run import evaluate_runs, failed_images, unscored_images
    from ntdm.evaluation.tables import occlusion_table

    metrics = evaluate_runs(_unique_methods(args.runs), args.data, args.out, args.split, {"seed": args.seed},
                            seed=args.seed, allow_partial=args.allow_partial)
    print(occlusion_table(metrics))
    failed = failed_images(metrics)
    if failed:
        print("images whose inference failed or left no result (scored as wrong): "
              + ", ".join(f"{m}: {n}" for m, n in failed.items()))
    unscored = unscored_images(metrics)
    if unscored:
        print("partial (--allow-partial): images without a result, not scored: "
              + ", ".join(f"{m}: {n}" for m, n in unscored.items()))
    if args.diagnose:
        from ntdm.evaluation.diagnosis import diagnose, table
        from ntdm.io import write_json

        report = {}
        for method, folder in _unique_methods(args.runs).items():
            report[method] = diagnose(folder, args.data, args.split)
            print(f"diagnosis of {method}:\n{table(report[method]['rows'])}")
        write_json(Path(args.out) / "diagnosis.json", report)
    print(f"written: {args.out}/metrics.json, tables.md, per_image.json, plots"
          + (", diagnosis.json" if args.diagnose else ""))
    return 0
