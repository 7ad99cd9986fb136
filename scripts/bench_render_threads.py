"""Inference with one Dr.Jit thread against all cores, on a finished demo's val images.

    python scripts/bench_render_threads.py --demo runs/demo [--levels L0,L3] [--images 8] [--rounds 2] [--json out.json]
    python scripts/bench_render_threads.py --data DATA --model RUN --shapes SHAPES [--levels L0] ...

Runs the demo's inference settings (with ``--data/--model/--shapes`` instead of ``--demo``:
``ntdm infer``'s defaults, ``cpu_config()``) alternately with ``render_threads=1`` and ``None``
(all cores), ``--rounds`` times each (one, all, one, all, ...), on the first ``--images`` val
images of each level, into a temporary folder, after one untimed image (kernel compilation, the
maps). Prints a table of each run's median seconds per image and wall time, and how many images
two runs of the same setting reproduced bit for bit (pose, shape and loss; the first two runs
of each); writes the same as JSON. Run it alone on the machine.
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
    ap.add_argument("--data", type=Path, default=None, help="with --model and --shapes instead of --demo")
    ap.add_argument("--model", type=Path, default=None, help="a training run folder")
    ap.add_argument("--shapes", type=Path, default=None, help="a shape models root")
    ap.add_argument("--levels", default="L0,L3", help="comma-separated val subsets")
    ap.add_argument("--images", type=int, default=8, help="images per level")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each setting, alternated")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from ntdm.demo import finished_demo_settings
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.config import cpu_config
    from ntdm.inference.models import load_models
    from ntdm.io import write_json

    if args.data is not None:
        if args.model is None or args.shapes is None:
            ap.error("--data needs --model and --shapes")
        data, model, shapes_dir, cfg = args.data, args.model, args.shapes, cpu_config()
    else:
        try:
            s, _ = finished_demo_settings(args.demo)
        except FileNotFoundError as e:
            ap.error(f"--demo: {e}")
        data, model, shapes_dir, cfg = args.demo / "data", args.demo / "train", args.demo / "shapes", s.inference_config()
    trained, shapes = load_models(model, shapes_dir)
    levels = tuple(v for v in args.levels.split(",") if v)
    rows, found = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        # untimed: the first image compiles the kernels and reads the maps, which would go to the first run
        infer_dataset(data, Path(tmp) / "warm-up", trained, shapes, cfg, backend="mitsuba",
                      subsets=levels[:1], split="val", limit=1, seed=0, export_mesh=False, progress=False,
                      search_dir=model / "search_maps")
        plan = [(f"{name} {chr(ord('a') + i)}", threads) for i in range(args.rounds)
                for name, threads in (("1", 1), ("all", None))]
        for run, threads in plan:
            out = Path(tmp) / run.replace(" ", "_")
            t = time.perf_counter()
            infer_dataset(data, out, trained, shapes, replace(cfg, render_threads=threads),
                          backend="mitsuba", subsets=levels, split="val", limit=args.images, seed=0,
                          export_mesh=False, progress=False, search_dir=model / "search_maps")
            wall = time.perf_counter() - t
            found[run] = _results(out)
            times = [v[4] for v in found[run].values()]
            rows.append({"run": run, "render_threads": threads, "images": len(times),
                         "median_s_per_image": statistics.median(times), "wall_s": wall})
    # the same prediction: pose, shape and loss (the seconds differ by nature)
    same = {name: sum(found[a][k][:4] == found[b][k][:4] for k in found[a] if k in found[b])
            for name, (a, b) in {"one thread": ("1 a", "1 b"), "all cores": ("all a", "all b")}.items()
            if a in found and b in found}
    print("| run | render_threads | images | median s / image | wall s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['render_threads']} | {r['images']} | {r['median_s_per_image']:.3f} | {r['wall_s']:.1f} |")
    pooled = {threads: statistics.median(v[4] for run, t in plan if t == threads for v in found[run].values())
              for threads in (1, None)}
    print(f"median s / image over every round: one thread {pooled[1]:.3f}, all cores {pooled[None]:.3f}")
    if same:
        print(f"bit-identical between the two runs: one thread {same['one thread']}, all cores {same['all cores']} "
              f"(of {rows[0]['images']})")
    if args.json:
        write_json(args.json, {"rows": rows, "identical": same, "pooled_median_s_per_image": {
            "one thread": pooled[1], "all cores": pooled[None]}, "demo": None if args.data else str(args.demo),
            "data": str(data), "model": str(model), "levels": list(levels), "images_per_level": args.images})
    return 0


if __name__ == "__main__":
    sys.exit(main())
