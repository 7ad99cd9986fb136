#!/usr/bin/env python
"""Alternated A/B timing of one Adam step's render (Mitsuba similarity forward+backward) between
two checkouts of ntdm, e.g. a commit before a change and the working tree.

Each pair runs config by config in fresh processes, the ``--old`` tree first and then the
``--new`` one (``PYTHONPATH`` points at the tree, so both use this environment's packages); the
machine's drift between pairs then shows in the pairs, not in the ratio. A step renders the
similarity without the FG decision where the code has ``foreground=False``; code from before that
flag renders it (as its Adam steps did).

    git worktree add /tmp/old <commit>
    python scripts/bench_render_ab.py --old /tmp/old --new . --pairs 3 --json ab.json
    JSON: {"pairs": [{"config", "old_ms", "new_ms", "ratio", "old_cpu_ms", "new_cpu_ms"}],
           "median_ratio": {config: r}, "old", "new", "configs": {name: settings}}
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

# name -> (H, W, C, bins, q, icosphere level); C + 1 is what inference renders (the clutter channel)
CONFIGS = {
    "paper_c128": (80, 100, 128, 7, 256, 4),
    "paper_inference_c129": (80, 100, 129, 7, 256, 4),
    "demo_inference_c33": (24, 30, 33, 7, 64, 3),
}


def worker(name: str, iters: int) -> dict:
    import torch
    import torch.nn.functional as F

    from ntdm.variant import select_variant_for_device

    select_variant_for_device(torch.device("cpu"))
    from ntdm.camera import Camera
    from ntdm.renderer import make_renderer
    from ntdm.template import icosphere

    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    H, W, C, b, q, level = CONFIGS[name]
    g = torch.Generator().manual_seed(0)
    template, faces = icosphere(level)
    texture = F.normalize(torch.randn(b, q, q, C, generator=g), dim=-1)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    cam = Camera.from_pose(0.5, 0.2, 0.05, 5.0, H, W, focal=0.8 * H / 2 / (0.6 / 5.0))
    r = make_renderer("mitsuba", H, W)
    base = template * torch.tensor([0.6, 0.45, 0.35])

    def call(i: int) -> tuple[float, float]:
        v = (base * (1 + 0.01 * (i % 7))).requires_grad_(True)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            out = r.similarity(v, faces, template, texture, cam, fmap, beta, foreground=False)
        except TypeError:  # code from before the flag
            out = r.similarity(v, faces, template, texture, cam, fmap, beta)
        out.loss.backward()
        float(v.grad.sum())
        return time.perf_counter() - t0, time.process_time() - c0

    for i in range(5):
        call(i)
    ts = [call(i) for i in range(iters)]
    return {"ms": 1000 * statistics.median(t[0] for t in ts), "cpu_ms": 1000 * statistics.median(t[1] for t in ts)}


def run(tree: str, name: str, iters: int) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--iters", str(iters)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd="/").stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", help="checkout of the code before (a git worktree)")
    ap.add_argument("--new", default=".", help="checkout of the code after (default: here)")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker, a.iters)))
        return 0
    if not a.old:
        ap.error("--old is required")
    names = [n for n in a.configs.split(",") if n]
    for n in names:
        if n not in CONFIGS:
            ap.error(f"--configs: unknown {n!r}; expected some of {sorted(CONFIGS)}")
    pairs = []
    for k in range(a.pairs):
        for n in names:
            o, w = run(a.old, n, a.iters), run(a.new, n, a.iters)
            pairs.append({"pair": k, "config": n, "old_ms": o["ms"], "new_ms": w["ms"], "ratio": w["ms"] / o["ms"],
                          "old_cpu_ms": o["cpu_ms"], "new_cpu_ms": w["cpu_ms"]})
            print(f"pair {k}  {n:22s} old {o['ms']:7.1f} ms  new {w['ms']:7.1f} ms  ratio {w['ms'] / o['ms']:.2f}",
                  flush=True)
    med = {n: statistics.median(p["ratio"] for p in pairs if p["config"] == n) for n in names}
    print("median ratio (new / old): " + ", ".join(f"{n} {r:.2f}" for n, r in med.items()))
    if a.json:
        from ntdm.io import write_json

        write_json(a.json, {"pairs": pairs, "median_ratio": med, "old": os.path.abspath(a.old),
                            "new": os.path.abspath(a.new), "configs": {n: CONFIGS[n] for n in names}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
