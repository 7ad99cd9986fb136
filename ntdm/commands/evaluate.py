"""``ntdm evaluate``: metrics, paper-layout tables and plots of inference result folders."""
from __future__ import annotations

import argparse


def _run(text: str) -> tuple[str, str]:
    if "=" in text:
        method, path = text.split("=", 1)
        return method, path
    return "NTDM", text


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="score inference results: metrics.json, tables.md, plots",
                              description=__doc__)
    p.add_argument("runs", nargs="+", type=_run, help="METHOD=INFER_DIR (or just INFER_DIR for NTDM)")
    p.add_argument("--data", required=True, help="data root with the ground truth")
    p.add_argument("--out", required=True, help="results folder")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the bootstrap intervals (recorded in settings.json; the same seed, the same numbers)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.evaluation.run import evaluate_runs, failed_images
    from ntdm.evaluation.tables import occlusion_table

    metrics = evaluate_runs(dict(args.runs), args.data, args.out, args.split, {"seed": args.seed}, seed=args.seed)
    print(occlusion_table(metrics))
    failed = failed_images(metrics)
    if failed:
        print("images whose inference failed (scored as wrong): " + ", ".join(f"{m}: {n}" for m, n in failed.items()))
    print(f"written: {args.out}/metrics.json, tables.md, per_image.json, plots")
    return 0
