"""Inference in one process against ``--workers`` processes, on a finished demo's val images.

    python scripts/bench_infer_workers.py --demo runs/demo [--workers 2] [--levels L0,L3] [--images 32]
                                          [--json out.json]

Runs the demo's inference settings (its Dr.Jit threads included) alternately in one process and
in ``--workers`` worker processes (ntdm.inference.workers), twice each (1, N, 1, N), on the first
``--images`` val images of each level, into a temporary folder, after one untimed image (kernel
compilation, the search maps). One process runs on this process's torch threads (all cores
unless ``--threads``), each of N workers on threads / N. Prints each run's wall time, images per
second and median seconds per image, the speed-up (median wall of the one-process runs over that
of the worker runs), how many images two runs of the same kind reproduced bit for bit (pose,
shape and loss), and how far the two kinds' predictions are apart (same class, rotation between
the poses: the torch thread count moves the backbone's features in the last bits, which the fits
carry); writes the same as JSON. Run it alone on the machine.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch


def _results(folder: Path) -> tuple[dict, list[float]]:
    """{(subset, name): (R, latent, instance scale, loss, category)} of the images that ran, and
    their seconds."""
    from ntdm.evaluation.run import load_results

    ok = [r for r in load_results(folder) if r.get("status") == "ok"]
    return ({(r["subset"], r["name"]): (r["R"], r["latent"], r["instance_scale"], r["loss"], r["category"])
             for r in ok}, [r["time_s"] for r in ok])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"), help="a finished `ntdm demo` folder")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--levels", default="L0,L3", help="comma-separated val subsets")
    ap.add_argument("--images", type=int, default=32, help="images per level")
    ap.add_argument("--threads", type=int, default=None, help="torch threads of this process (default: all cores)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.workers < 2:
        ap.error(f"--workers: expected >= 2, got {args.workers}")
    if args.threads:
        torch.set_num_threads(args.threads)

    from ntdm.demo import finished_demo_settings
    from ntdm.evaluation.compare import compare_runs as compare
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.models import load_models
    from ntdm.io import write_json

    try:
        s, _ = finished_demo_settings(args.demo)
    except FileNotFoundError as e:
        ap.error(f"--demo: {e}")
    model_dirs = (args.demo / "train", args.demo / "shapes")
    trained, shapes = load_models(*model_dirs)
    levels = tuple(v for v in args.levels.split(",") if v)
    cfg, maps = s.inference_config(), args.demo / "train" / "search_maps"
    rows, found = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        # untimed: the first image compiles the kernels and reads the maps, which would go to the first run
        infer_dataset(args.demo / "data", Path(tmp) / "warm-up", trained, shapes, cfg, backend=s.backend,
                      subsets=levels[:1], split="val", limit=1, seed=0, export_mesh=False, progress=False,
                      search_dir=maps)
        for run, workers in (("1a", 1), ("Na", args.workers), ("1b", 1), ("Nb", args.workers)):
            out = Path(tmp) / run
            t = time.perf_counter()
            summary = infer_dataset(args.demo / "data", out, trained, shapes, cfg, backend=s.backend, subsets=levels,
                                    split="val", limit=args.images, seed=0, export_mesh=True, progress=False,
                                    search_dir=maps, workers=workers, model_dirs=model_dirs)
            wall = time.perf_counter() - t
            found[run], times = _results(out)
            rows.append({"run": run, "workers": workers, "images": summary["images_done"], "wall_s": wall,
                         "images_per_s": summary["images_done"] / wall, "median_s_per_image": statistics.median(times),
                         "images_failed": summary["images_failed"]})
        pairs = compare(str(Path(tmp) / "1a"), str(Path(tmp) / "Na"))["images"]  # one process against workers
    same = {kind: sum(found[a][k] == found[b][k] for k in found[a] if k in found[b])
            for kind, (a, b) in {"one process": ("1a", "1b"), "workers": ("Na", "Nb")}.items()}
    agree = {"images": len(pairs), "same_class": sum(r["same_class"] for r in pairs),
             "within_2_deg": sum(r["pose_gap_deg"] < 2.0 for r in pairs),
             "median_gap_deg": statistics.median(r["pose_gap_deg"] for r in pairs)}
    walls = {w: statistics.median(r["wall_s"] for r in rows if r["workers"] == w) for w in (1, args.workers)}
    speedup = walls[1] / walls[args.workers]
    print("| run | workers | images | wall s | images / s | median s / image |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['workers']} | {r['images']} | {r['wall_s']:.1f} | {r['images_per_s']:.2f} | "
              f"{r['median_s_per_image']:.3f} |")
    print(f"speed-up (median wall, 1 process / {args.workers} workers): {speedup:.2f}x")
    print(f"bit-identical between the two runs: one process {same['one process']}, workers {same['workers']} "
          f"(of {rows[0]['images']})")
    print(f"one process against workers: same class {agree['same_class']} / {agree['images']}, pose within 2 deg "
          f"{agree['within_2_deg']}, median gap {agree['median_gap_deg']:.2f} deg")
    if args.json:
        write_json(args.json, {"rows": rows, "speedup": speedup, "identical": same, "agreement": agree,
                               "demo": str(args.demo), "levels": list(levels), "images_per_level": args.images,
                               "threads": torch.get_num_threads(), "workers": args.workers})
    return 0


if __name__ == "__main__":
    sys.exit(main())
