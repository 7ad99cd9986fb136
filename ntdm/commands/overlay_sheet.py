"""``ntdm overlay-sheet SPLIT_DIR``: a contact sheet of one inference split's overlays.

Each tile is ``NAME_overlay.png`` (predicted mask and pose drawn on the image) with "true
category -> predicted category, pose error in degrees" beneath it (ntdm.evaluation.run.overlay_sheet)::

    ntdm overlay-sheet runs/demo/infer/L0 --data runs/demo/data --split test --out sheet_L0.png
"""
from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser("overlay-sheet", help="a contact sheet of an inference split's overlays",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("split_dir", help="an inference split folder (INFER/L0) with NAME.json + NAME_overlay.png")
    p.add_argument("--data", required=True, help="the data root (for the ground-truth poses)")
    p.add_argument("--split", default="val",
                   help="the split the inference ran on, as `ntdm infer --split` (default val; the demo's is test)")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--columns", type=int, default=4)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.evaluation.run import overlay_sheet

    print(f"-> {overlay_sheet(args.split_dir, args.data, args.out, args.split, args.columns)}")
    return 0
