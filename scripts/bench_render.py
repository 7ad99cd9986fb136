#!/usr/bin/env python
"""Render timings of a backend: warm forward, warm forward+backward, first call in a fresh process.

Each config runs in its own subprocess, twice: the first process may compile kernels (reported as
``cold_first_call_s``; Dr.Jit caches them in ~/.drjit), the second measures ``first_call_s``, the
first forward+backward of a new process with a warm kernel cache, then the medians of ``--iters``
warm calls. Vertices change every call (as in an optimisation), the topology does not.

    python scripts/bench_render.py --json out.json [--backend mitsuba] [--configs a,b]
    JSON: {"configs": [{"name", "fwd_ms", "fwdbwd_ms", "first_call_s", "cold_first_call_s",
           "spp", "sppp", "C", "H", "W", "bins", "q", "mode", "iters"}], "device": "..."}
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

CONFIGS = {
    # the paper's default: 80x100 feature map, C = 128, b = 7, q = 256, 2562-vertex sphere
    "paper_default": dict(mode="features", H=80, W=100, C=128, bins=7, q=256, level=4),
    "paper_default_similarity": dict(mode="similarity", H=80, W=100, C=128, bins=7, q=256, level=4),
    # CPU-friendly: fewer channels, a smaller texture
    "cpu_c32": dict(mode="features", H=80, W=100, C=32, bins=7, q=64, level=4),
    "cpu_c32_similarity": dict(mode="similarity", H=80, W=100, C=32, bins=7, q=64, level=4),
}


def worker(name: str, backend: str, iters: int, settings: dict, seed: int = 0) -> dict:
    """Time one config in this process (the first call included)."""
    import torch
    import torch.nn.functional as F

    from ntdm.camera import Camera
    from ntdm.renderer import make_renderer
    from ntdm.template import icosphere

    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    c = CONFIGS[name]
    H, W, C = c["H"], c["W"], c["C"]
    g = torch.Generator().manual_seed(seed)
    template, faces = icosphere(c["level"])
    texture = F.normalize(torch.randn(c["bins"], c["q"], c["q"], C, generator=g), dim=-1)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    w = torch.randn(C, H, W, generator=g)
    cam = Camera.from_pose(0.5, 0.2, 0.05, 5.0, H, W, focal=0.8 * H / 2 / (0.6 / 5.0))
    r = make_renderer(backend, H, W, **settings)
    base = template * torch.tensor([0.6, 0.45, 0.35])

    def call(i: int, backward: bool) -> float:
        v = (base * (1 + 0.01 * (i % 7))).requires_grad_(backward)
        t0 = time.perf_counter()
        if c["mode"] == "features":
            out = r.render(v, faces, template, texture, cam)
            loss = (out.features * w).sum() + out.mask.sum()
        else:
            loss = r.similarity(v, faces, template, texture, cam, fmap, beta).loss
        if backward:
            loss.backward()
        return time.perf_counter() - t0

    first = call(0, True)
    fwd = [call(i, False) for i in range(1, iters + 1)]
    fwdbwd = [call(i, True) for i in range(1, iters + 1)]
    s = getattr(r, "settings", None)
    return {"name": name, "mode": c["mode"], "fwd_ms": 1000 * statistics.median(fwd),
            "fwdbwd_ms": 1000 * statistics.median(fwdbwd), "first_call_s": first,
            "spp": getattr(s, "spp", None), "sppp": getattr(s, "sppp", None), "C": C, "H": H, "W": W,
            "bins": c["bins"], "q": c["q"], "vertices": int(template.shape[0]), "iters": iters}


def run_config(name: str, backend: str, iters: int, settings: dict, seed: int = 0) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--backend", backend,
           "--iters", str(iters), "--settings", json.dumps(settings), "--seed", str(seed)]
    results = []
    for _ in range(2):  # first process: may compile; second: warm kernel cache
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
    res = results[1]
    res["cold_first_call_s"] = results[0]["first_call_s"]
    return res


def device_name(backend: str) -> str:
    if backend == "mitsuba":
        from ntdm.variant import select_variant

        variant = select_variant()
    else:
        variant = "torch"
    return f"{os.cpu_count()}-core CPU ({platform.processor() or platform.machine()}), {variant}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--backend", default="mitsuba", choices=["mitsuba", "raster"])
    ap.add_argument("--configs", default=",".join(CONFIGS), help="comma-separated subset of " + ",".join(CONFIGS))
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--settings", default="{}", help='backend settings as JSON, e.g. \'{"spp": 4, "sppp": 1}\'')
    ap.add_argument("--seed", type=int, default=0, help="seed of the random texture, feature map and weights")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    settings = json.loads(a.settings)
    if a.worker:
        print(json.dumps(worker(a.worker, a.backend, a.iters, settings, a.seed)))
        return 0
    configs = []
    for name in [s for s in a.configs.split(",") if s]:
        if name not in CONFIGS:
            ap.error(f"--configs: unknown {name!r}; expected some of {sorted(CONFIGS)}")
        res = run_config(name, a.backend, a.iters, settings, a.seed)
        print(f"{name:26s} fwd {res['fwd_ms']:7.1f} ms  fwd+bwd {res['fwdbwd_ms']:7.1f} ms  first call "
              f"{res['first_call_s']:.2f} s (cold {res['cold_first_call_s']:.2f} s)", flush=True)
        configs.append(res)
    out = {"configs": configs, "device": device_name(a.backend), "backend": a.backend, "settings": settings}
    if a.json:
        from ntdm.export.files import write_json

        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
