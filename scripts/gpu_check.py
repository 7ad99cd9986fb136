#!/usr/bin/env python
"""The Mitsuba backend on a GPU (``cuda_ad_rgb`` with CUDA tensors): gradients, speed, inference.

Runs, each in its own process:

1. ``ntdm gradcheck --device cuda``: the features loss, every parameter within 5 % of its
   central difference; translate_x against the slope averaged over the difference's interval
   with the seeds that make it pass on the CPU (``--grad-nodes 9 --grad-seeds 60 --fd-spp 1024
   --fd-seeds 16``, docs/results/gradcheck_mitsuba_translate_x_2026-12-18_stratified.json);
2. ``scripts/bench_render.py`` at the paper's size (features and similarity, C = 128, 80 x 100),
   on cuda and on the CPU;
3. ``ntdm infer`` on the first ``--images`` validation images of a finished run (``--demo``: a
   folder with ``data/``, ``shapes/``, ``train/model.pt``, as ``make demo`` writes ``runs/demo``),
   on cuda and on the CPU, with the same seeds.

Gates (:func:`verdict`; each NaN-safe: a non-finite number fails, it is never skipped over):
every gradient's relative error <= 5 %; every timing finite and positive; inference: every image
finished on both devices, and the same class with poses within 2 degrees of each other on at
least 90 % of the images. A step that did not run fails the check unless a flag said it was meant
(``--skip-infer``). Writes one JSON (``--json``) and prints a table: CPU ms against GPU ms for
the features and the similarity, seconds per image, the agreement. Exit status: 0 all gates
passed, 1 a gate failed, 2 no GPU (torch sees none, or Dr.Jit cannot run a CUDA kernel), before
anything runs.

The CPU side can be computed beforehand, on another machine (the device machines lent here have
no libLLVM for Dr.Jit's CPU backend): ``--prepare DIR`` runs steps 2 and 3 on the CPU only and
copies what the GPU run needs (the run's ``data/val``, ``shapes/``, ``train/model.pt``) into DIR;
``--cpu-from DIR`` then takes the CPU side from there.

    python scripts/gpu_check.py [--json gpu_check.json] [--demo runs/demo] [--images 6] [--skip-infer]
    python scripts/gpu_check.py --prepare .gpu_check [--demo runs/demo] [--images 6]
    python scripts/gpu_check.py --cpu-from .gpu_check --json gpu_check.json

On a lent device machine (docs/gpu.md), in one call. Here, once: ``echo /.whl/ >> .git/info/exclude;
echo /.gpu_check/ >> .git/info/exclude``; the wheels that its image lacks, for its Python 3.12
(``python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp
--platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 -d .whl mitsuba==3.9.1
drjit==1.5.0 trimesh rtree manifold3d efficientnet-lite-pytorch==0.1.0``); then
``python scripts/gpu_check.py --prepare .gpu_check``. The run carries ``.whl`` and ``.gpu_check``
(64 MiB in all: ``du -sh .whl .gpu_check``) and its command is

    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl \
      && export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 \
      && python3 scripts/gpu_check.py --cpu-from .gpu_check --json $OUT/gpu_check.json
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # ntdm from this tree (a device machine runs it without installing it)

from ntdm.io import write_json  # noqa: E402 - after the path

TOLERANCE = 0.05  # relative gradient error
POSE_DEG = 2.0  # cuda and cpu poses of an image agree within this
AGREE_SHARE = 0.9  # ... on at least this share of the images (with the same class)
GRAD_PARAMS = "translate_y,scale,rot_x,rot_y,rot_z,distance,azimuth,vertex_bump"
# translate_x alone: its slope changes inside the difference's interval (ntdm.experiments.gradcheck)
TRANSLATE_X = ["--params", "translate_x", "--grad-nodes", "9", "--grad-seeds", "60", "--fd-spp", "1024",
               "--fd-seeds", "16"]
BENCH_CONFIGS = ("paper_default", "paper_default_similarity")
STEPS = ("gradcheck", "bench_render", "bench_cpu", "inference")


# ---- Gates: pure functions of the step records (tests/test_gpu_check.py) ----

def worst(values) -> float:
    """The largest value, NaN when there is none or any is not finite (Python's ``max`` skips a
    NaN that is not first, so a NaN error would pass a ``max(...) <= tol`` gate)."""
    values = [float(v) for v in values]
    if not values or not all(math.isfinite(v) for v in values):
        return math.nan
    return max(values)


def gate_gradcheck(params: dict, tolerance: float = TOLERANCE) -> dict:
    """``{"max_rel_err", "ok"}`` over ``{name: {"rel_err", ...}}``; ok only when it is finite and
    within ``tolerance`` (a NaN gradient fails: ``nan <= tol`` is False)."""
    err = worst(p.get("rel_err", math.nan) for p in params.values())
    return {"max_rel_err": err, "ok": bool(err <= tolerance)}


def gate_bench(configs: list[dict]) -> bool:
    """Every config timed, with finite positive forward and forward+backward medians."""
    times = [c.get(k, math.nan) for c in configs for k in ("fwd_ms", "fwdbwd_ms")]
    return bool(configs) and all(t is not None and math.isfinite(t) and t > 0 for t in times)


def pose_difference_deg(R_a, R_b) -> float:
    """Angle of the relative rotation of two 3x3 rotations, degrees (NaN for a NaN matrix)."""
    import numpy as np

    from ntdm.camera import rotation_error_np

    return float(np.degrees(rotation_error_np(np.asarray(R_a, float), np.asarray(R_b, float))))


def compare_inference(gpu: dict[str, dict], cpu: dict[str, dict], max_deg: float = POSE_DEG,
                      min_share: float = AGREE_SHARE) -> dict:
    """Per image (the union of both runs' names): the two classes and the pose difference;
    ``agree`` when both finished (``status: ok``), the classes match and the poses lie within
    ``max_deg``. ``ok``: at least ``min_share`` of the images agree (a missing, failed or NaN
    image disagrees)."""
    rows = []
    for name in sorted(set(gpu) | set(cpu)):
        g, c = gpu.get(name, {}), cpu.get(name, {})
        done = g.get("status", "ok") == "ok" == c.get("status", "ok") and "R" in g and "R" in c
        deg = pose_difference_deg(g["R"], c["R"]) if done else math.nan
        same = done and g.get("category") == c.get("category")
        rows.append({"name": name, "gpu_category": g.get("category"), "cpu_category": c.get("category"),
                     "pose_diff_deg": deg, "agree": bool(same and deg <= max_deg)})
    share = sum(r["agree"] for r in rows) / len(rows) if rows else math.nan
    return {"images": rows, "agree_share": share, "max_deg": max_deg, "min_share": min_share,
            "ok": bool(share >= min_share)}


def verdict(report: dict, allowed_skips: frozenset[str] = frozenset()) -> tuple[bool, list[str]]:
    """(all gates passed, the failures). A step passes only with ``ok is True``; a skipped step
    (``skipped``, ``ok`` None) passes only when its name is in ``allowed_skips``; a missing step
    fails."""
    failures = []
    for name in STEPS:
        step = report.get(name)
        if step is None:
            failures.append(f"{name}: did not run")
        elif step.get("skipped"):
            if name not in allowed_skips:
                failures.append(f"{name}: skipped without a flag saying so")
        elif step.get("ok") is not True:
            failures.append(f"{name}: {step.get('error') or 'gate failed'}")
    return not failures, failures


# ---- Steps ----

def preflight() -> tuple[str | None, dict]:
    """(an error message or None, facts about the machine)."""
    import torch

    facts = {"torch": torch.__version__, "torch_cuda": torch.version.cuda}
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        return (f"gpu_check: torch sees no GPU (torch {torch.__version__}, {build}). Run it on a machine with an "
                "NVIDIA GPU and a CUDA build of torch (make setup NTDM_TORCH=cuda; docs/gpu.md)."), facts
    facts["gpu"] = torch.cuda.get_device_name(0)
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


def _failed(out: str, secs: float) -> dict:
    return {"ok": False, "error": out[-1500:], "seconds": round(secs, 1)}


def gradcheck(tmp: Path, timeout: float) -> dict:
    params, seconds = {}, 0.0
    for extra, name in ((["--params", GRAD_PARAMS], "main"), (TRANSLATE_X, "translate_x")):
        path = tmp / f"gradcheck_{name}.json"
        rc, out, secs = _run([sys.executable, "-m", "ntdm.cli", "gradcheck", "--device", "cuda", "--json",
                              str(path), *extra], timeout)
        seconds += secs
        if rc != 0:
            return _failed(out, seconds)
        for k, v in json.loads(path.read_text())["params"].items():
            params[k] = {f: v.get(f) for f in ("grad", "grad_se", "fd", "fd_se", "rel_err")}
    return {"tolerance": TOLERANCE, "params": params, "seconds": round(seconds, 1), **gate_gradcheck(params)}


def bench(tmp: Path, device: str, timeout: float) -> dict:
    path = tmp / f"bench_{device}.json"
    rc, out, secs = _run([sys.executable, "scripts/bench_render.py", "--device", device, "--configs",
                          ",".join(BENCH_CONFIGS), "--json", str(path)], timeout)
    if rc != 0:
        return _failed(out, secs)
    data = json.loads(path.read_text())
    keep = ("name", "mode", "fwd_ms", "fwdbwd_ms", "kernels_fwdbwd", "first_call_s", "cold_first_call_s")
    configs = [{k: c.get(k) for k in keep} for c in data["configs"]]
    return {"device": data["device"], "configs": configs, "seconds": round(secs, 1), "ok": gate_bench(configs)}


def read_results(folder: Path) -> dict[str, dict]:
    """``{image name: result JSON}`` of an ``ntdm infer`` output folder (summaries left out)."""
    out = {}
    for p in sorted(folder.rglob("*.json")):
        if not p.name.startswith(("summary", ".")):
            rec = json.loads(p.read_text())
            out[rec.get("name", p.stem)] = rec
    return out


def inference(demo: Path, out_dir: Path, device: str, images: int, timeout: float) -> dict:
    """``ntdm infer`` on the first ``images`` validation images of ``demo`` on ``device``: the
    result JSONs and the mean seconds per image. Exit status 3 (some images failed) still yields
    the others: the comparison counts the failed ones as disagreeing."""
    need = [demo / "data", demo / "shapes", demo / "train" / "model.pt"]
    missing = [str(p) for p in need if not p.exists()]
    if missing:
        return {"ok": False, "error": f"no finished run at {demo} (missing {missing}); run `make demo` "
                                      "(or copy a runs/demo folder) first, or pass --demo DIR"}
    with tempfile.TemporaryDirectory() as maps:  # search maps: large, and rendered anew on each device
        rc, out, secs = _run([sys.executable, "-m", "ntdm.cli", "infer", "--data", str(demo / "data"),
                              "--model", str(demo / "train"), "--shapes", str(demo / "shapes"), "--out", str(out_dir),
                              "--search-maps", maps, "--limit", str(images), "--backend", "mitsuba",
                              "--device", device, "--seed", "0", "--quiet", "--overwrite"], timeout)
    if rc not in (0, 3):  # 3: some images failed, the others finished
        return _failed(out, secs)
    results = read_results(out_dir)
    times = [r["time_s"] for r in results.values() if r.get("status", "ok") == "ok"]
    return {"ok": True, "device": device, "images": len(results), "seconds": round(secs, 1),
            "seconds_per_image": round(sum(times) / len(times), 2) if times else math.nan, "results": results}


# ---- The report ----

def table(report: dict) -> str:
    """CPU ms vs GPU ms per benchmark config, seconds per image, the agreement."""
    def ms(step: dict, name: str, key: str) -> str:
        row = next((c for c in step.get("configs", []) if c["name"] == name), {})
        v = row.get(key)
        return f"{v:9.1f}" if isinstance(v, (int, float)) else f"{'-':>9s}"

    cpu, gpu = report.get("bench_cpu", {}), report.get("bench_render", {})
    lines = [f"{'':28s}{'CPU':>9s}{'GPU':>9s}", f"{'render (ms)':28s}"]
    for name in BENCH_CONFIGS:
        for key, label in (("fwd_ms", "fwd"), ("fwdbwd_ms", "fwd+bwd")):
            lines.append(f"  {name + ' ' + label:26s}{ms(cpu, name, key)}{ms(gpu, name, key)}")
    inf_c, inf_g = report.get("inference_cpu", {}), report.get("inference_gpu", {})

    def per_image(step: dict) -> str:
        v = step.get("seconds_per_image")
        return f"{v:9.2f}" if isinstance(v, (int, float)) else f"{'-':>9s}"

    lines.append(f"{'inference (s per image)':28s}{per_image(inf_c)}{per_image(inf_g)}")
    agree = report.get("inference", {})
    if "agree_share" in agree:
        n = len(agree["images"])
        lines.append(f"agreement: {sum(r['agree'] for r in agree['images'])} of {n} images (same class, pose "
                     f"within {agree['max_deg']} degrees); needed {agree['min_share']:.0%}")
    grad = report.get("gradcheck", {})
    if "max_rel_err" in grad:
        lines.append(f"gradients: max relative error {100 * grad['max_rel_err']:.2f} % (gate {100 * TOLERANCE:.0f} %)")
    return "\n".join(lines)


def cpu_side(demo: Path, out: Path, images: int, timeout: float) -> dict:
    """Steps 2 and 3 on the CPU: ``{"bench_cpu", "inference_cpu"}`` (inference results in ``out/infer``)."""
    out.mkdir(parents=True, exist_ok=True)
    return {"bench_cpu": bench(out, "cpu", timeout),
            "inference_cpu": inference(demo, out / "infer", "cpu", images, timeout)}


def prepare(folder: Path, demo: Path, images: int, timeout: float) -> int:
    """``--prepare``: the CPU side and the run's inputs, copied into ``folder`` for a GPU machine."""
    folder.mkdir(parents=True, exist_ok=True)
    for sub in ("data/val", "shapes", "train/model.pt"):
        src, dst = demo / sub, folder / "demo" / sub
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(src, dst, dirs_exist_ok=True) if src.is_dir() else shutil.copy2(src, dst)
    side = cpu_side(folder / "demo", folder, images, timeout)
    write_json(folder / "cpu.json", side)
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 2**20
    print(f"gpu_check: CPU side in {folder} ({size:.1f} MiB); ok: bench {side['bench_cpu']['ok']}, "
          f"inference {side['inference_cpu']['ok']}")
    return 0 if side["bench_cpu"]["ok"] and side["inference_cpu"]["ok"] else 1


def gpu_report(a: argparse.Namespace, facts: dict) -> dict:
    """Every step on cuda, the CPU side (run here or read from ``--cpu-from``), the gates."""
    report: dict = {"machine": facts, "date": time.strftime("%Y-%m-%d %H:%M")}
    demo = Path(a.cpu_from) / "demo" if a.cpu_from else Path(a.demo)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        report["gradcheck"] = gradcheck(tmp, a.timeout)
        report["bench_render"] = bench(tmp, "cuda", a.timeout)
        if not a.skip_infer:
            report["inference_gpu"] = inference(demo, tmp / "infer_cuda", "cuda", a.images, a.timeout)
        if a.cpu_from:
            report.update(json.loads((Path(a.cpu_from) / "cpu.json").read_text()))
        elif a.skip_infer:
            report["bench_cpu"] = bench(tmp, "cpu", a.timeout)
        else:
            report.update(cpu_side(demo, tmp / "cpu", a.images, a.timeout))
    if a.skip_infer:
        report["inference"] = {"ok": None, "skipped": True}
    else:
        runs = (report["inference_gpu"], report["inference_cpu"])
        bad = [r.get("error") or "failed" for r in runs if r.get("ok") is not True]
        report["inference"] = {"ok": False, "error": bad[0]} if bad else compare_inference(
            runs[0]["results"], runs[1]["results"])
    report["ok"], report["failures"] = verdict(report, frozenset({"inference"} if a.skip_infer else ()))
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="also write the JSON here")
    ap.add_argument("--demo", default=str(ROOT / "runs" / "demo"), help="a finished `make demo` run folder")
    ap.add_argument("--images", type=int, default=6, help="validation images inferred on each device")
    ap.add_argument("--skip-infer", action="store_true", help="gradients and speed only (the check says so)")
    ap.add_argument("--prepare", metavar="DIR", help="compute the CPU side into DIR (no GPU needed) and stop")
    ap.add_argument("--cpu-from", metavar="DIR", help="take the CPU side from a --prepare folder")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per step")
    a = ap.parse_args(argv)
    if a.prepare:
        return prepare(Path(a.prepare), Path(a.demo), a.images, a.timeout)
    error, facts = preflight()
    if error:
        print(error, file=sys.stderr)
        return 2
    report = gpu_report(a, facts)
    if a.json:
        write_json(a.json, report)
    print(table(report))
    print("gpu_check: all gates passed" if report["ok"] else "gpu_check: FAILED\n  " + "\n  ".join(report["failures"]))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
