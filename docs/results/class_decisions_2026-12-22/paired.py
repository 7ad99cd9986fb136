"""Paired comparison of evaluated runs: python cmp.py SPLIT base other1 other2 ..."""
import json, math, sys
from math import comb

def load(name, split):
    d = json.load(open(f"/tmp/r35/out/{name}_{split}_eval/per_image.json"))
    rows = list(d.values())[0]
    return {(r["split"], r["name"]): r for r in rows}

def acc(r): return (not r["failed"]) and r["pose_error"] is not None and r["pose_error"] < math.pi / 6
def cls(r): return bool(r["correct"])
def iou(r): return r["amodal_iou"] or 0.0

def mcnemar(a, b):
    n = a + b
    if n == 0: return 1.0
    k = min(a, b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n)

split = sys.argv[1]; names = sys.argv[2:]
runs = {n: load(n, split) for n in names}
base = runs[names[0]]
levels = ["L0", "L1", "L2", "L3"]
for metric, f in (("acc_pi6", acc), ("cls", cls)):
    print(f"\n{split} {metric}: per level (car/aeroplane), and paired vs {names[0]} over L0-L3")
    for n, run in runs.items():
        cells = []
        for lv in levels:
            ks = [k for k in base if k[0] == lv]
            v = sum(f(run[k]) for k in ks) / len(ks) * 100
            cat = {c: sum(f(run[k]) for k in ks if run[k]["category"] == c) / max(1, sum(run[k]["category"] == c for k in ks)) * 100 for c in ("car", "aeroplane")}
            cells.append(f"{v:5.1f} ({cat['car']:.0f}/{cat['aeroplane']:.0f})")
        a = sum(f(run[k]) and not f(base[k]) for k in base); b = sum(f(base[k]) and not f(run[k]) for k in base)
        tot = sum(f(run[k]) for k in base) / len(base) * 100
        print(f"  {n:12s} " + " | ".join(cells) + f" | pooled {tot:5.1f}  +{a}/-{b} p={mcnemar(a, b):.3f}")
print(f"\n{split} amodal IoU mean per level (car/aeroplane)")
for n, run in runs.items():
    cells = []
    for lv in levels:
        ks = [k for k in base if k[0] == lv]
        cat = {c: sum(iou(run[k]) for k in ks if run[k]["category"] == c) / max(1, sum(run[k]["category"] == c for k in ks)) for c in ("car", "aeroplane")}
        cells.append(f"{sum(iou(run[k]) for k in ks) / len(ks):.3f} ({cat['car']:.2f}/{cat['aeroplane']:.2f})")
    print(f"  {n:12s} " + " | ".join(cells))
