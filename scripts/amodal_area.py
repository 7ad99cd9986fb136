#!/usr/bin/env python
"""How much the fitted meshes swell: predicted amodal area over true amodal area, per image.

In Eq. 6 an object pixel scores ``max(f.F', c) >= c``, so covering more pixels never costs the
reconstruction loss anything, and under occlusion a fit may grow over the occluders. This script
measures it on a finished inference run: for every image, the area of the predicted amodal mask
(``NAME_amodal.png``) over the area of the ground-truth amodal mask, summarised per subset (L0-L3
or a nuisance) and true category, and split by whether the image was classified right.

Every image the run covers counts, as ``ntdm evaluate`` counts it (docs/evaluation-counting.md,
where such an image scores IoU 0): an image whose result failed, or that has no result, predicted
no mask, so its ratio is 0 and it is classified wrong (``predicted`` null; ``failed`` /
``missing`` true; per row ``failed``: how many of its images).

    python scripts/amodal_area.py runs/demo/infer --data runs/demo/data --split test --json area.json [--png area.png]

Prints a table (n, median ratio, share of images above 1.5x and 2x) and writes JSON:
{"infer", "data", "split", "rows": [{"subset", "category", "classified", "n", "failed", "median",
"iqr", "above_1_5", "above_2"}], "images": [{"name", "subset", "category", "predicted", "ratio",
"failed", "missing"}]}; ``--png`` a strip chart of the ratios (log scale: the failed and missing,
at 0, are left out of it) per subset and category.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

SUBSET_ORDER = ("L0", "L1", "L2", "L3")


def area_ratios(infer_dir: str | os.PathLike, data_root: str | os.PathLike, split: str) -> list[dict]:
    """One entry per image ``infer_dir`` covers (:func:`ntdm.evaluation.run.covered_images`) whose
    ground truth has a non-empty amodal mask: name, subset, true and predicted category,
    predicted / true amodal area (pixels of the masks), and whether its result failed or is
    missing (then ratio 0, predicted None)."""
    from ntdm.evaluation.run import covered_images, match_results
    from ntdm.export.results import STATUS_FAILED
    from ntdm.io import read_mask_png

    results, _, datasets, absent = covered_images(infer_dir, data_root, split)
    found = [(r, ds, k) for r, ds, k in match_results(results, data_root, split, datasets)]
    found += [(None, datasets[s], k) for s, ks in absent.items() for k in ks]
    out = []
    for r, ds, k in found:
        item = ds[k]
        if item.get("amodal_mask") is None:
            continue
        true = int(item["amodal_mask"].numpy().astype(bool).sum())
        if true == 0:
            continue
        failed = r is not None and r["status"] == STATUS_FAILED
        pred = 0 if r is None or failed else int(read_mask_png(r["amodal_mask"]).astype(bool).sum())
        out.append({"name": ds.name(k), "subset": ds.subset, "category": item["category"],
                    "predicted": None if r is None or failed else r["category"], "ratio": pred / true,
                    "failed": failed, "missing": r is None})
    if not any(not (i["failed"] or i["missing"]) for i in out):
        raise ValueError(f"{infer_dir}: no successful result with a ground-truth amodal mask")
    return out


def summarise(images: list[dict]) -> list[dict]:
    """Rows per (subset, true category, classified: all / right / wrong) with at least one image."""
    subsets = sorted({i["subset"] for i in images}, key=lambda s: (SUBSET_ORDER.index(s) if s in SUBSET_ORDER
                                                                   else len(SUBSET_ORDER), s))
    rows = []
    for s in subsets:
        for c in sorted({i["category"] for i in images}):
            for which in ("all", "right", "wrong"):
                x = np.array([i["ratio"] for i in images if i["subset"] == s and i["category"] == c and
                              (which == "all" or (i["predicted"] == c) == (which == "right"))])
                if x.size == 0:
                    continue
                q1, q3 = np.percentile(x, [25, 75])
                failed = sum(i["failed"] or i["missing"] for i in images if i["subset"] == s and i["category"] == c
                             and (which == "all" or (i["predicted"] == c) == (which == "right")))
                rows.append({"subset": s, "category": c, "classified": which, "n": int(x.size), "failed": failed,
                             "median": float(np.median(x)), "iqr": [float(q1), float(q3)],
                             "above_1_5": float(np.mean(x > 1.5)), "above_2": float(np.mean(x > 2.0))})
    return rows


def plot(images: list[dict], path: str | os.PathLike) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    subsets = sorted({i["subset"] for i in images}, key=lambda s: (SUBSET_ORDER.index(s) if s in SUBSET_ORDER
                                                                   else len(SUBSET_ORDER), s))
    cats = sorted({i["category"] for i in images})
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(subsets) * len(cats), 3.6))
    rng = np.random.default_rng(0)  # horizontal jitter only
    ticks, labels = [], []
    for a, s in enumerate(subsets):
        for b, c in enumerate(cats):
            x0 = a * (len(cats) + 1) + b
            for right, colour in ((True, "tab:blue"), (False, "tab:red")):
                y = [i["ratio"] for i in images if i["subset"] == s and i["category"] == c and
                     (i["predicted"] == c) == right and i["ratio"] > 0]
                ax.scatter(x0 + rng.uniform(-0.25, 0.25, len(y)), y, s=9, color=colour, alpha=0.7,
                           label=("classified right" if right else "classified wrong") if a == b == 0 else None)
            ticks.append(x0)
            labels.append(f"{s}\n{c}")
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(ticks, labels, fontsize=8)
    ax.set_ylabel("predicted / true amodal area")
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = Path(path).with_name(Path(path).name + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("infer", help="an `ntdm infer` output folder (SUBSET/NAME.json with NAME_amodal.png)")
    ap.add_argument("--data", required=True, help="the data root the inference ran on")
    ap.add_argument("--split", default="val", choices=("train", "val", "test"))
    ap.add_argument("--json", help="write the rows and the per-image ratios here")
    ap.add_argument("--png", help="write a strip chart of the ratios here")
    args = ap.parse_args(argv)
    try:
        images = area_ratios(args.infer, args.data, args.split)
    except (FileNotFoundError, ValueError) as e:
        print(f"amodal_area: {e}", file=sys.stderr)
        return 2
    rows = summarise(images)
    print(f"{'subset':8s} {'category':10s} {'classified':10s} {'n':>4s} {'failed':>6s} {'median':>7s} {'IQR':>13s} "
          f"{'>1.5x':>6s} {'>2x':>6s}")
    for r in rows:
        print(f"{r['subset']:8s} {r['category']:10s} {r['classified']:10s} {r['n']:4d} {r['failed']:6d} {r['median']:7.2f} "
              f"{r['iqr'][0]:6.2f}-{r['iqr'][1]:<6.2f} {100 * r['above_1_5']:5.1f}% {100 * r['above_2']:5.1f}%")
    if args.json:
        tmp = Path(args.json).with_name(Path(args.json).name + ".tmp")
        tmp.write_text(json.dumps({"infer": str(args.infer), "data": str(args.data), "split": args.split,
                                   "rows": rows, "images": images}, indent=1))
        tmp.replace(args.json)
    if args.png:
        plot(images, args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
