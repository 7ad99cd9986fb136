"""``ntdm compare-runs A B``: do two inference runs predict the same (ntdm.evaluation.compare)?

Per image both result folders hold: the same class, and the rotation between the two poses
below ``--deg`` degrees; prints a Markdown table per subset and writes the per-image rows with
``--json``.
"""
from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser("compare-runs", help="whether two inference result folders predict the same",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_a", help="an `ntdm infer` output folder")
    p.add_argument("run_b", help="another, over (some of) the same images")
    p.add_argument("--deg", type=float, default=2.0, help="largest pose gap that counts as the same pose")
    p.add_argument("--json", default=None, help="write the result (subsets and per-image rows) here")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.evaluation.compare import agreement_table, compare_runs
    from ntdm.io import write_json

    res = compare_runs(args.run_a, args.run_b, args.deg)
    print(agreement_table(res))
    if args.json:
        write_json(args.json, res)
    return 0
