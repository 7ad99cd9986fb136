#!/usr/bin/env python
"""Inference time for one image and one category, at the paper's settings and at the CPU default,
for each renderer backend; prints a Markdown table and writes it as JSON (``--out``).

The measured pieces are the initial search (all 144 x k hypotheses, batched) and the median
time of one Adam step (forward + backward of the renderer and the shape network); the total is
``search + steps x step`` (wall and process CPU time; extrapolated from ``--measure-steps`` steps, so the paper's 300 steps do
not have to run in full on a CPU). Inputs are synthetic but sized like the real thing: a
DeformableMesh with an untrained MLP (the cost does not depend on its weights), a random unit
texture [7, q, q, C] and a random unit feature map, so numbers are comparable across machines.

    .venv/bin/python scripts/bench_infer.py --backends raster,mitsuba --out runs/bench_infer.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import torch
import torch.nn.functional as F

SETTINGS = {
    # name: (feature map h, w, channels C, texture q, template level, latents k, steps, init batch)
    "paper": dict(h=80, w=100, C=128, q=256, level=4, k=6, steps=300, init_batch=48),
    "cpu-default": dict(h=16, w=20, C=32, q=64, level=3, k=4, steps=30, init_batch=48),  # the demo
}


def bench_one(backend: str, s: dict, measure_steps: int, seed: int) -> dict:
    from ntdm.camera import Camera
    from ntdm.geometry import DeformableMesh
    from ntdm.inference.config import InferenceConfig
    from ntdm.inference.fit import Hypothesis, initial_search, optimize
    from ntdm.inference.objective import Target, augment_texture
    from ntdm.renderer import make_renderer

    g = torch.Generator().manual_seed(seed)
    model = DeformableMesh(s["k"], "bench", level=s["level"])
    for p in model.parameters():
        p.requires_grad_(False)
    tex = F.normalize(torch.randn(7, s["q"], s["q"], s["C"], generator=g), dim=-1)
    fmap = F.normalize(torch.randn(s["C"], s["h"], s["w"], generator=g), dim=0)
    bank = F.normalize(torch.randn(32, s["C"], generator=g), dim=1)
    target = Target(fmap, bank)
    focal = 3000.0 / 8 * s["h"] / 80  # NeMo's crops: focal 3000 px at 640 x 800, stride 8
    cam0 = Camera.from_pose(0.0, 0.0, 0.0, 5.0, s["h"], s["w"], focal=focal)
    r = make_renderer(backend, s["h"], s["w"])
    cfg = InferenceConfig(steps=measure_steps, init_batch=s["init_batch"])
    tex_aug = augment_texture(tex)
    initial_search(r, model, tex_aug, target, cam0, InferenceConfig(n_azimuth=1, n_elevation=1, n_theta=1,
                                                                    init_batch=s["init_batch"]))  # warm-up/compile
    t, c = time.perf_counter(), time.process_time()
    losses, poses, latents = initial_search(r, model, tex_aug, target, cam0, cfg)
    t_search, c_search = time.perf_counter() - t, time.process_time() - c
    best = int(losses.argmin())
    pi, li = divmod(best, losses.shape[1])
    start = Hypothesis(poses[pi, 0], poses[pi, 1], poses[pi, 2], torch.tensor(5.0), cam0.principal,
                       latents[li], torch.ones(3))
    per_step, per_step_cpu = [], []
    for _ in range(measure_steps):
        t, c = time.perf_counter(), time.process_time()
        optimize(r, model, tex_aug, target, start, focal, InferenceConfig(steps=1))
        per_step.append(time.perf_counter() - t)
        per_step_cpu.append(time.process_time() - c)
    step = statistics.median(per_step[1:] if len(per_step) > 1 else per_step)
    step_cpu = statistics.median(per_step_cpu[1:] if len(per_step_cpu) > 1 else per_step_cpu)
    return {"backend": backend, "hypotheses": int(losses.numel()), "search_s": t_search, "step_s": step,
            "steps": s["steps"], "total_s": t_search + s["steps"] * step,
            "search_cpu_s": c_search, "step_cpu_s": step_cpu, "total_cpu_s": c_search + s["steps"] * step_cpu,
            **{k: s[k] for k in ("h", "w", "C", "q", "level", "k")}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backends", default="raster,mitsuba")
    p.add_argument("--settings", default="cpu-default,paper", help=f"comma-separated of {list(SETTINGS)}")
    p.add_argument("--measure-steps", type=int, default=5)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON file for the rows")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for name in args.settings.split(","):
        for backend in args.backends.split(","):
            row = {"setting": name, **bench_one(backend, SETTINGS[name], args.measure_steps, args.seed)}
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    print("| setting | backend | feature map | C | q | level | hypotheses | search s | step s | steps | total s "
          "| total CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['backend']} | {r['h']}x{r['w']} | {r['C']} | {r['q']} | {r['level']} | "
              f"{r['hypotheses']} | {r['search_s']:.2f} | {r['step_s']:.3f} | {r['steps']} | {r['total_s']:.1f} "
              f"| {r['total_cpu_s']:.1f} |")
    if args.out:
        from ntdm.export.files import write_json

        write_json(args.out, {"rows": rows, "threads": torch.get_num_threads(), "seed": args.seed})
    return 0


if __name__ == "__main__":
    sys.exit(main())
