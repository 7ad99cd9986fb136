#!/usr/bin/env python
"""Render timings of a backend: warm forward, warm forward+backward, first call in a fresh process.

Each config runs in its own subprocess, twice, both with a kernel cache of their own (a fresh
``DRJIT_CACHE_DIR``, so neither ~/.drjit nor an earlier run helps): the first process starts with
the cache empty, as on a fresh machine, and reports ``cold_process_s``, from the script's first
line to the end of its first forward+backward (imports, variant, scene, trace and compile), split
into ``cold_split_s`` (``import_torch``, ``import_ntdm`` (ntdm, Mitsuba and the variant), ``scene``,
``first_call``) and the kernels that call compiled (``cold_kernels``, ``cold_compile_ms``); the
second, with the kernels the first compiled now cached, measures ``first_call_s``, the first
forward+backward of a new process with a warm kernel cache, then the medians of ``--iters`` warm
calls. ``--kernel-cache user`` runs both in ~/.drjit (or ``$DRJIT_CACHE_DIR``) as it is instead. Vertices change every call (as in an optimisation), the topology does not. Modes: ``features``
(render, loss on the feature image), ``similarity`` (the similarity verb with its FG decision),
``step`` (the similarity without the FG decision, as an Adam step of inference renders it).

Besides the wall-clock medians it reports the medians of the process CPU time per call
(``*_cpu_ms``, all threads, less disturbed by other load than wall time) and, for the Mitsuba
backend, the Dr.Jit kernel launches of one warm forward+backward (``kernels_fwdbwd``) and where
its wall time went (``split_fwdbwd_ms``: ``codegen``, ``compile`` (the LLVM/PTX back end; 0 when
every kernel came from the cache), ``execute`` (the kernels' own run time) and ``trace``, the rest:
Python, Dr.Jit's tracing and AD traversal, torch, Embree's BVH build), and how
busy the whole machine was during the timed forward+backward calls (``cpu_share_fwdbwd``:
fractions steal / busy / idle of all cores' time, ``ntdm.benchmark``; printed as
``steal``: time the hypervisor gave other guests, which slows every timing of that run).

    python scripts/bench_render.py --json out.json [--backend mitsuba|raster] [--compare backend] [--render-loop]
                                   [--device auto|cpu|cuda] [--bridge autograd|drwrap|both] [--configs a,b]
    JSON: {"configs": [{"name", "backend", "bridge", "fwd_ms", "fwdbwd_ms", "fwd_cpu_ms", "fwdbwd_cpu_ms",
           "kernels_fwdbwd", "split_fwdbwd_ms", "first_call_s", "cold_process_s", "cold_split_s",
           "cold_kernels", "cold_compile_ms", "kernel_cache", "spp", "sppp", "C", "H", "W",
           "bins", "q", "mode", "iters", "device", "render_loop", "torch_threads",
           "cpu_share_fwdbwd": {"steal", "busy", "idle"} | null}], "device": "...",
           "render_loop": bool}

The Mitsuba backend is the default; ``--compare backend`` adds the raster backend's row for
every config. ``--device`` picks the torch device and with it the Mitsuba variant (cpu:
llvm_ad_rgb, cuda: cuda_ad_rgb; default cuda when torch sees a GPU). ``--bridge`` picks how the
Mitsuba renders meet torch's autograd (the ``bridge`` setting, ntdm.mi_integrator.bridge.BRIDGES;
default autograd); ``both`` times every Mitsuba config with each bridge, row by row. A raster row
has ``"bridge": null``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

_T0 = time.perf_counter()  # the script's first line: a cold process's clock starts here

CONFIGS = {
    # the paper's default: 80x100 feature map, C = 128, b = 7, q = 256, 2562-vertex sphere
    "paper_default": dict(mode="features", H=80, W=100, C=128, bins=7, q=256, level=4),
    "paper_default_similarity": dict(mode="similarity", H=80, W=100, C=128, bins=7, q=256, level=4),
    # CPU-friendly: fewer channels, a smaller texture
    "cpu_c32": dict(mode="features", H=80, W=100, C=32, bins=7, q=64, level=4),
    "cpu_c32_similarity": dict(mode="similarity", H=80, W=100, C=32, bins=7, q=64, level=4),
    # what one Adam step of inference renders: the similarity without the FG decision, with the
    # inference texture's C + 1 channels (the clutter channel), at the paper's and the demo's size
    "paper_default_step": dict(mode="step", H=80, W=100, C=128, bins=7, q=256, level=4),
    "paper_inference_step": dict(mode="step", H=80, W=100, C=129, bins=7, q=256, level=4),
    "demo_inference_step": dict(mode="step", H=24, W=30, C=33, bins=7, q=64, level=3),
}


def scene(name: str, seed: int = 0, dev=None) -> dict:
    """The benchmark scene of config ``name`` on torch device ``dev``: an ellipsoid (the
    icosphere scaled by 0.6, 0.45, 0.35: ``verts``, with ``template`` and ``faces``), a random unit
    texture [bins, q, q, C], a random unit feature map [C, H, W], background ``beta`` [C], loss
    weights ``w`` [C, H, W] (drawn in that order from ``seed``) and the camera at distance 5,
    focal so that a 0.6 radius spans 80 % of the height."""
    import torch
    import torch.nn.functional as F

    from ntdm.camera import Camera
    from ntdm.template import icosphere

    c = CONFIGS[name]
    H, W, C = c["H"], c["W"], c["C"]
    g = torch.Generator().manual_seed(seed)
    template, faces = icosphere(c["level"])
    texture = F.normalize(torch.randn(c["bins"], c["q"], c["q"], C, generator=g), dim=-1)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    w = torch.randn(C, H, W, generator=g)
    cam = Camera.from_pose(0.5, 0.2, 0.05, 5.0, H, W, focal=0.8 * H / 2 / (0.6 / 5.0), device=dev)
    out = {"template": template, "faces": faces, "texture": texture, "fmap": fmap, "beta": beta, "w": w}
    out = {k: v.to(dev) for k, v in out.items()}
    out["verts"] = out["template"] * torch.tensor([0.6, 0.45, 0.35], device=out["template"].device)
    out["camera"] = cam
    return out


def worker(name: str, backend: str, iters: int, settings: dict, seed: int = 0, device: str = "auto",
           render_loop: bool = False) -> dict:
    """Time one config in this process (the first call included); ``render_loop``: inside
    the renderer's ``loop_threads()`` (the torch threads a render loop of the backend asks for,
    as inference runs its loops), else with the process's two torch threads."""
    import contextlib

    split = {}
    t = time.perf_counter()
    import torch

    split["import_torch"] = time.perf_counter() - t
    t = time.perf_counter()
    from ntdm.benchmark import cpu_share, cpu_times
    from ntdm.device import resolve_device
    from ntdm.renderer import make_renderer
    from ntdm.threads import set_threads

    dev = resolve_device(device)
    dr = None
    if backend == "mitsuba":
        import drjit as dr

        from ntdm.variant import select_variant_for_device

        select_variant_for_device(dev)
    split["import_ntdm"] = time.perf_counter() - t
    t = time.perf_counter()
    set_threads(torch=max(1, min(2, os.cpu_count() or 1)))
    c = CONFIGS[name]
    H, W, C = c["H"], c["W"], c["C"]
    sc = scene(name, seed, dev)
    template, faces, texture, fmap, beta, w, cam, base = (
        sc[k] for k in ("template", "faces", "texture", "fmap", "beta", "w", "camera", "verts"))
    r = make_renderer(backend, H, W, **settings)
    split["scene"] = time.perf_counter() - t

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    def call(i: int, backward: bool) -> tuple[float, float]:
        v = (base * (1 + 0.01 * (i % 7))).requires_grad_(backward)
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        if c["mode"] == "features":
            out = r.render(v, faces, template, texture, cam)
            loss = (out.features * w).sum() + out.mask.sum()
        else:  # "similarity": the verb as a user calls it; "step": as an optimisation step does
            loss = r.similarity(v, faces, template, texture, cam, fmap, beta, foreground=c["mode"] == "similarity").loss
        if backward:
            loss.backward()
        float(loss)  # wait for the result (asynchronous on CUDA)
        sync()
        return time.perf_counter() - t0, time.process_time() - c0

    def history() -> list[dict]:  # the kernels launched since the last call (none without Dr.Jit)
        return [] if dr is None else dr.kernel_history()

    with r.loop_threads() if render_loop else contextlib.nullcontext():
        if dr is not None:
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            history()
        first = call(0, True)[0]
        cold = history()
        split["first_call"] = first
        process_s = time.perf_counter() - _T0
        if dr is not None:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        fwd = [call(i, False) for i in range(1, iters + 1)]
        before = cpu_times()
        fwdbwd = [call(i, True) for i in range(1, iters + 1)]
        share = cpu_share(before, cpu_times())  # how busy the machine was during the timed fwd+bwd calls
        kernels, parts = None, None
        if dr is not None:
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            history()
            wall = call(iters + 1, True)[0]
            launched = history()
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            kernels, parts = len(launched), kernel_split(launched, wall)
        threads = torch.get_num_threads()  # what the timed calls ran with
    s = getattr(r, "settings", None)

    def med(xs, k):
        return 1000 * statistics.median(x[k] for x in xs)

    return {"name": name, "backend": backend, "bridge": getattr(s, "bridge", None), "mode": c["mode"], "fwd_ms": med(fwd, 0), "fwdbwd_ms": med(fwdbwd, 0),
            "fwd_cpu_ms": med(fwd, 1), "fwdbwd_cpu_ms": med(fwdbwd, 1), "kernels_fwdbwd": kernels,
            "split_fwdbwd_ms": parts, "first_call_s": first, "process_s": process_s, "process_split_s": split,
            "compiled_kernels": sum(not k.get("cache_hit") and not k.get("cache_disk") for k in cold),
            "compile_ms": sum(k.get("backend_time", 0.0) for k in cold),
            "device": str(dev), "render_loop": bool(render_loop),
            "torch_threads": threads, "cpu_share_fwdbwd": share,
            "spp": getattr(s, "spp", None), "sppp": getattr(s, "sppp", None), "C": C, "H": H, "W": W,
            "bins": c["bins"], "q": c["q"], "vertices": int(template.shape[0]), "iters": iters}


def kernel_split(launched: list[dict], wall_s: float) -> dict:
    """Where a call's ``wall_s`` went, in ms, from the Dr.Jit kernel history of its launches:
    ``codegen`` (IR to source), ``compile`` (the back end; cached kernels cost none), ``execute``
    (the kernels' run time) and ``trace`` (the rest of the wall time)."""
    parts = {"codegen": sum(k.get("codegen_time", 0.0) for k in launched),
             "compile": sum(k.get("backend_time", 0.0) for k in launched),
             "execute": sum(k.get("execution_time", 0.0) for k in launched)}
    parts["trace"] = max(0.0, 1000 * wall_s - sum(parts.values()))
    return parts


def run_config(name: str, backend: str, iters: int, settings: dict, seed: int = 0, device: str = "auto",
               render_loop: bool = False, kernel_cache: str = "fresh") -> dict:
    """Time one config in two fresh processes (the first cold, the second with the kernels the first
    compiled); ``kernel_cache``: "fresh" (a new empty DRJIT_CACHE_DIR for the pair) or "user"
    (~/.drjit, whatever it holds)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--backend", backend,
           "--iters", str(iters), "--settings", json.dumps(settings), "--seed", str(seed), "--device", device]
    cmd += ["--render-loop"] if render_loop else []
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_render_drjit_") as cache:
        env = dict(os.environ, **({"DRJIT_CACHE_DIR": cache} if kernel_cache == "fresh" else {}))
        for _ in range(2):  # first process: an empty (or the user's) cache; second: what the first compiled
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
            results.append(json.loads(out.strip().splitlines()[-1]))
    cold, res = results
    res.update(cold_process_s=cold["process_s"], cold_split_s=cold["process_split_s"],
               cold_kernels=cold["compiled_kernels"], cold_compile_ms=cold["compile_ms"],
               cold_first_call_s=cold["first_call_s"], kernel_cache=kernel_cache)
    return res


def device_name(backend: str, device: str = "auto") -> str:
    import torch

    from ntdm.device import resolve_device
    from ntdm.variant import variant_for_device

    dev = resolve_device(device)
    variant = variant_for_device(dev) if backend == "mitsuba" else "torch"
    if dev.type == "cuda":
        return f"{torch.cuda.get_device_name(dev)}, {variant}"
    return f"{os.cpu_count()}-core CPU ({platform.processor() or platform.machine()}), {variant}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--backend", default="mitsuba", choices=["mitsuba", "raster"])
    ap.add_argument("--compare", choices=["backend"], help="backend: also time the other backend, row by row")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                    help="torch device / Mitsuba variant (default: cuda when torch sees a GPU)")
    ap.add_argument("--bridge", default=None, choices=["autograd", "drwrap", "both"],
                    help="Mitsuba: the torch <-> Dr.Jit bridge (docs/decisions/101-drwrap-bridge.md; default: "
                         "the setting's default, autograd); both: a row per bridge")
    ap.add_argument("--configs", default=",".join(CONFIGS), help="comma-separated subset of " + ",".join(CONFIGS))
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--settings", default="{}", help='backend settings as JSON, e.g. \'{"spp": 4, "sppp": 1}\'')
    ap.add_argument("--seed", type=int, default=0, help="seed of the random texture, feature map and weights")
    ap.add_argument("--render-loop", action="store_true",
                    help="time the calls inside the renderer's loop_threads(), as inference's render loops run "
                         "(the Mitsuba backend on the CPU: one torch thread)")
    ap.add_argument("--kernel-cache", default="fresh", choices=["fresh", "user"],
                    help="fresh (default): each config's two processes share a new, empty Dr.Jit kernel cache, the "
                         "first process cold as on a fresh machine; user: ~/.drjit as it is")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    settings = json.loads(a.settings)
    if a.worker:
        print(json.dumps(worker(a.worker, a.backend, a.iters, settings, a.seed, a.device, a.render_loop)))
        return 0
    from ntdm.device import resolve_device

    try:
        resolve_device(a.device)
    except ValueError as e:
        ap.error(str(e))
    if a.bridge is not None and a.backend != "mitsuba" and not a.compare:
        ap.error("--bridge: the Mitsuba backend's setting; this run times no Mitsuba config")
    if a.bridge is not None and "bridge" in settings:
        ap.error("--bridge and --settings' \"bridge\": give one")
    bridges = ["autograd", "drwrap"] if a.bridge == "both" else [a.bridge]
    backends = [a.backend] + ([b for b in ("mitsuba", "raster") if b != a.backend] if a.compare else [])
    configs = []
    for name in [s for s in a.configs.split(",") if s]:
        if name not in CONFIGS:
            ap.error(f"--configs: unknown {name!r}; expected some of {sorted(CONFIGS)}")
        for backend, which in [(b, w) for b in backends for w in (bridges if b == "mitsuba" else [None])]:
            # Settings are the main backend's; the comparison row runs on its own defaults (and the bridge).
            row = dict(settings) if backend == a.backend else {}
            row.update({"bridge": which} if which is not None else {})
            res = run_config(name, backend, a.iters, row, a.seed, a.device, a.render_loop, a.kernel_cache)
            kern = f"  {res['kernels_fwdbwd']} kernels" if res.get("kernels_fwdbwd") is not None else ""
            share = res.get("cpu_share_fwdbwd")
            kern += f"  steal {100 * share['steal']:.0f} %" if share else ""
            label = f"{backend}/{res['bridge']}" if res["bridge"] else backend
            parts = res.get("split_fwdbwd_ms")
            kern += (" (" + " ".join(f"{k} {v:.1f}" for k, v in parts.items()) + " ms)") if parts else ""
            print(f"{name:26s} {label:17s} fwd {res['fwd_ms']:7.1f} ms (cpu {res['fwd_cpu_ms']:6.1f})  fwd+bwd "
                  f"{res['fwdbwd_ms']:7.1f} ms (cpu {res['fwdbwd_cpu_ms']:6.1f}){kern}  first call "
                  f"{res['first_call_s']:.2f} s  cold process {res['cold_process_s']:.2f} s ("
                  + " ".join(f"{k} {v:.2f}" for k, v in res["cold_split_s"].items())
                  + f"; {res['cold_kernels']} kernels compiled in {res['cold_compile_ms'] / 1000:.2f} s)", flush=True)
            configs.append(res)
    out = {"configs": configs, "device": device_name(a.backend, a.device), "backend": a.backend,
           "backends": backends, "settings": settings, "render_loop": a.render_loop, "kernel_cache": a.kernel_cache}
    if a.json:
        from ntdm.io import write_json

        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
