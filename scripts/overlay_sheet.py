"""Contact sheet of the per-image overlays of one inference split, captioned with the prediction.

    python scripts/overlay_sheet.py runs/demo/infer/L0 --data runs/demo/data --out docs/results/demo_overlays_L0.png

Each tile is ``NAME_overlay.png`` (predicted mask and pose drawn on the image) with
"true category -> predicted category, pose error in degrees" beneath it.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from PIL import Image, ImageDraw


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("split_dir", type=Path, help="an inference split folder (INFER/L0) with NAME.json + NAME_overlay.png")
    ap.add_argument("--data", type=Path, required=True, help="the data root (for the ground-truth poses)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--columns", type=int, default=4)
    args = ap.parse_args()

    import torch

    from ntdm.camera import pose_rotation, rotation_error
    from ntdm.data import Pascal3DDataset

    preds = sorted(p for p in args.split_dir.glob("*.json") if (p.with_name(p.stem + "_overlay.png")).exists())
    if not preds:
        raise SystemExit(f"{args.split_dir}: no NAME.json with NAME_overlay.png beside it")
    ds = Pascal3DDataset(args.data, split="val", subset=json.loads(preds[0].read_text())["subset"])
    truth = {ds[k]["name"]: ds[k] for k in range(len(ds))}
    tiles = []
    for p in preds:
        d = json.loads(p.read_text())
        gt = truth.get(d["name"])
        if gt is None:
            raise SystemExit(f"{p}: image {d['name']!r} is not in {args.data} (val, {d['subset']})")
        err = rotation_error(pose_rotation(*(torch.tensor(d[k]) for k in ("azimuth", "elevation", "theta"))),
                             pose_rotation(*(torch.tensor(gt[k]) for k in ("azimuth", "elevation", "theta"))))
        im = Image.open(p.with_name(p.stem + "_overlay.png")).convert("RGB")
        tile = Image.new("RGB", (im.width, im.height + 14), "white")
        tile.paste(im, (0, 0))
        ImageDraw.Draw(tile).text((2, im.height + 1), f"{gt['category']}->{d['category']} {math.degrees(float(err)):.0f} deg",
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
