#!/usr/bin/env python
"""The Mitsuba backend on a GPU (``cuda_ad_rgb`` with CUDA tensors): gradients, speed, inference.

Runs, each in its own process on ``--device cuda``:

1. ``scripts/gradcheck.py`` (features loss, every parameter; textured translate_x against the
   slope averaged over the finite-difference interval, ``--grad-nodes 9``, as the README explains):
   every parameter must be within 5 % of the central difference;
2. ``scripts/bench_render.py`` at the paper default (forward and forward+backward medians);
3. ``ntdm infer`` on two images of a finished demo run (``--demo``, default ``runs/demo`` as
   ``make demo`` writes it: ``data/``, ``shapes/``, ``train/``).

and prints one JSON (also written to ``--json``). Exits 2 with a message, before running
anything, when torch sees no GPU or Dr.Jit cannot run a CUDA kernel; 1 when a step fails or a
gradient is off by more than 5 %.

    python scripts/gpu_check.py [--json gpu_check.json] [--demo runs/demo] [--skip-infer]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 0.05
# translate_x is checked on its own with --grad-nodes (its slope changes inside the FD interval).
GRAD_PARAMS = "translate_y,scale,rot_x,rot_y,rot_z,distance,azimuth,vertex_bump"


def preflight() -> tuple[str | None, dict]:
    """(an error message or None, facts about the machine)."""
    import torch

    facts = {"torch": torch.__version__, "torch_cuda": torch.version.cuda}
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        return (f"gpu_check: torch sees no GPU (torch {torch.__version__}, {build}). Run it on a machine with an "
                "NVIDIA GPU and a CUDA build of torch (README, 'Install': make setup NTDM_TORCH=cuda)."), facts
    facts["gpu"] = torch.cuda.get_device_name(0)
    sys.path.insert(0, str(ROOT))
    from ntdm.variant import VariantError, select_variant_for_device

    try:
        facts["variant"] = select_variant_for_device("cuda")
    except VariantError as e:
        return f"gpu_check: torch sees {facts['gpu']} but Mitsuba/Dr.Jit cannot use it: {e}", facts
    import drjit as dr
    import mitsuba as mi

    facts.update(mitsuba=mi.__version__, drjit=dr.__version__)
    return None, facts


def _run(cmd: list[str], timeout: float) -> tuple[int, str, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        return 124, f"timed out after {timeout} s: {e.stdout or ''}{e.stderr or ''}", time.perf_counter() - t0
    return p.returncode, p.stdout + p.stderr, time.perf_counter() - t0


def _tail(text: str, n: int = 1500) -> str:
    return text[-n:]


def gradcheck(tmp: Path, timeout: float) -> dict:
    res: dict = {"tolerance": TOLERANCE, "params": {}}
    runs = [(["--params", GRAD_PARAMS], "gradcheck_main.json"),
            (["--params", "translate_x", "--grad-nodes", "9", "--fd-spp", "1024", "--fd-seeds", "16"],
             "gradcheck_translate_x.json")]
    for extra, name in runs:
        rc, out, secs = _run([sys.executable, "scripts/gradcheck.py", "--device", "cuda", "--json", str(tmp / name),
                              *extra], timeout)
        if rc != 0:
            return res | {"ok": False, "error": _tail(out)}
        data = json.loads((tmp / name).read_text())
        for k, v in data["params"].items():
            res["params"][k] = {f: v[f] for f in ("grad", "grad_se", "fd", "fd_se", "rel_err")}
        res.setdefault("seconds", 0.0)
        res["seconds"] += round(secs, 1)
    res["max_rel_err"] = max(v["rel_err"] for v in res["params"].values())
    res["ok"] = res["max_rel_err"] <= TOLERANCE
    return res


def bench(tmp: Path, timeout: float) -> dict:
    rc, out, secs = _run([sys.executable, "scripts/bench_render.py", "--device", "cuda", "--configs",
                          "paper_default_similarity,paper_default", "--json", str(tmp / "bench.json")], timeout)
    if rc != 0:
        return {"ok": False, "error": _tail(out)}
    data = json.loads((tmp / "bench.json").read_text())
    keep = ("name", "mode", "fwd_ms", "fwdbwd_ms", "fwd_cpu_ms", "fwdbwd_cpu_ms", "kernels_fwdbwd", "first_call_s",
            "cold_first_call_s", "device")
    return {"ok": True, "device": data["device"], "configs": [{k: c.get(k) for k in keep} for c in data["configs"]],
            "seconds": round(secs, 1)}


def inference(tmp: Path, demo: Path, timeout: float) -> dict:
    need = [demo / "data", demo / "shapes", demo / "train" / "model.pt"]
    missing = [str(p) for p in need if not p.exists()]
    if missing:
        return {"ok": False, "error": f"no finished demo run at {demo} (missing {missing}); run `make demo` "
                                      "(or copy a runs/demo folder) first, or pass --demo DIR"}
    out_dir = tmp / "infer"
    rc, out, secs = _run([sys.executable, "-m", "ntdm.cli", "infer", "--data", str(demo / "data"),
                          "--model", str(demo / "train"), "--shapes", str(demo / "shapes"), "--out", str(out_dir),
                          "--limit", "2", "--backend", "mitsuba", "--device", "cuda", "--quiet"], timeout)
    if rc != 0:
        return {"ok": False, "error": _tail(out), "seconds": round(secs, 1)}
    results = sorted(out_dir.rglob("*.json"))
    return {"ok": True, "images": 2, "seconds": round(secs, 1), "seconds_per_image": round(secs / 2, 1),
            "outputs": [str(p.relative_to(out_dir)) for p in results][:4]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="also write the JSON here")
    ap.add_argument("--demo", default=str(ROOT / "runs" / "demo"), help="a finished `make demo` run folder")
    ap.add_argument("--skip-infer", action="store_true", help="gradients and speed only")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per step")
    a = ap.parse_args(argv)
    error, facts = preflight()
    if error:
        print(error, file=sys.stderr)
        return 2
    report = {"machine": facts}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        report["gradcheck"] = gradcheck(tmp, a.timeout)
        report["bench_render"] = bench(tmp, a.timeout)
        report["inference"] = {"ok": None, "skipped": True} if a.skip_infer else inference(tmp, Path(a.demo), a.timeout)
    report["ok"] = all(report[k]["ok"] is not False for k in ("gradcheck", "bench_render", "inference"))
    text = json.dumps(report, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
