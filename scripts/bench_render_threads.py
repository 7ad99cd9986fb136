"""Inference with one Dr.Jit thread against all cores, on a finished demo's val images.

    python scripts/bench_render_threads.py --demo runs/demo [--levels L0,L3] [--images 8] [--json out.json]

Runs the demo's inference settings alternately with ``render_threads=1`` and ``None`` (all
cores), twice each (one, all, one, all), on the first ``--images`` val images of each level,
into a temporary folder, after one untimed image (kernel compilation, the maps). Prints a table
of each run's median seconds per image and wall time, and how many images two runs of the same
setting reproduced bit for bit (pose, shape and loss); writes the same as JSON. Run it alone on
the machine.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def _results(folder: Path) -> dict:
    """{(subset, name): (R, latent, instance scale, loss, seconds)} of the images that ran."""
    from ntdm.evaluation.run import load_results

    return {(r["subset"], r["name"]): (r["R"], r["latent"], r["instance_scale"], r["loss"], r["time_s"])
            for r in load_results(folder) if r.get("status") == "ok"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"), help="a finished `ntdm demo` folder")
    ap.add_argument("--levels", default="L0,L3", help="comma-separated val subsets")
    ap.add_argument("--images", type=int, default=8, help="images per level")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from ntdm.demo import finished_demo_settings
    from ntdm.inference.batch import infer_dataset, load_models
    from ntdm.io import write_json

    try:
        s, _ = finished_demo_settings(args.demo)
    except FileNotFoundError as e:
        ap.error(f"--demo: {e}")
    trained, shapes = load_models(args.demo / "train", args.demo / "shapes")
    levels = tuple(v for v in args.levels.split(",") if v)
    rows, found = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        # untimed: the first image compiles the kernels and reads the maps, which would go to the first run
        infer_dataset(args.demo / "data", Path(tmp) / "warm-up", trained, shapes, s.inference_config(), backend="mitsuba",
                      subsets=levels[:1], split="val", limit=1, seed=0, export_mesh=False, progress=False,
                      search_dir=args.demo / "train" / "search_maps")
        for run, threads in (("1a", 1), ("all a", None), ("1b", 1), ("all b", None)):
            out = Path(tmp) / run.replace(" ", "_")
            t = time.perf_counter()
            infer_dataset(args.demo / "data", out, trained, shapes, replace(s.inference_config(), render_threads=threads),
                          backend="mitsuba", subsets=levels, split="val", limit=args.images, seed=0,
                          export_mesh=False, progress=False, search_dir=args.demo / "train" / "search_maps")
            wall = time.perf_counter() - t
            found[run] = _results(out)
            times = [v[4] for v in found[run].values()]
            rows.append({"run": run, "render_threads": threads, "images": len(times),
                         "median_s_per_image": statistics.median(times), "wall_s": wall})
    # the same prediction: pose, shape and loss (the seconds differ by nature)
    same = {name: sum(found[a][k][:4] == found[b][k][:4] for k in found[a] if k in found[b])
            for name, (a, b) in {"one thread": ("1a", "1b"), "all cores": ("all a", "all b")}.items()}
    print("| run | render_threads | images | median s / image | wall s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['render_threads']} | {r['images']} | {r['median_s_per_image']:.3f} | {r['wall_s']:.1f} |")
    print(f"bit-identical between the two runs: one thread {same['one thread']}, all cores {same['all cores']} "
          f"(of {rows[0]['images']})")
    if args.json:
        write_json(args.json, {"rows": rows, "identical": same, "demo": str(args.demo), "levels": list(levels),
                               "images_per_level": args.images})
    return 0


if __name__ == "__main__":
    sys.exit(main())
