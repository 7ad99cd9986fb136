"""Contact sheet of the per-image overlays of one inference split, captioned with the prediction.

    python scripts/overlay_sheet.py runs/demo/infer/L0 --data runs/demo/data --split test --out sheet_L0.png

Each tile is ``NAME_overlay.png`` (predicted mask and pose drawn on the image) with
"true category -> predicted category, pose error in degrees" beneath it.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from PIL import Image, ImageDraw


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("split_dir", type=Path, help="an inference split folder (INFER/L0) with NAME.json + NAME_overlay.png")
    ap.add_argument("--data", type=Path, required=True, help="the data root (for the ground-truth poses)")
    ap.add_argument("--split", default="val", choices=("train", "val", "test"),
                    help="the split the inference ran on, as `ntdm infer --split` (default val; the demo's is test)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--columns", type=int, default=4)
    args = ap.parse_args()

    from ntdm.evaluation.run import score_results
    from ntdm.export.results import read_result

    results = [r for r in map(read_result, sorted(args.split_dir.glob("*.json"))) if r.get("overlay")]
    if not results:
        raise SystemExit(f"{args.split_dir}: no result JSON with an overlay beside it")
    # The evaluation's own matching and pose error (raises naming any image missing from the data)
    scores = {sc.name: sc for sc in score_results(results, args.data, split=args.split)}
    tiles = []
    for r in results:
        sc = scores[r["name"]]
        im = Image.open(r["overlay"]).convert("RGB")
        tile = Image.new("RGB", (im.width, im.height + 14), "white")
        tile.paste(im, (0, 0))
        ImageDraw.Draw(tile).text((2, im.height + 1), f"{sc.category}->{r['category']} {math.degrees(sc.pose_error):.0f} deg",
                                  fill="black")
        tiles.append(tile)
    cols = min(args.columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    w, h = tiles[0].size
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    for i, t in enumerate(tiles):
        sheet.paste(t, ((i % cols) * w, (i // cols) * h))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp.png")
    sheet.save(tmp)
    tmp.replace(args.out)  # atomic: an interrupted run leaves the previous sheet
    print(f"{len(tiles)} overlays -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
