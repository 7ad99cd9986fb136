"""The two torch <-> Dr.Jit bridges timed against each other (docs/decisions/101-drwrap-bridge.md).

Both bridges of ntdm.mi_integrator.bridge run the same Dr.Jit passes; what differs is the glue:
"autograd" is two hand-written ``torch.autograd.Function``s over DLPack, "drwrap" is
``dr.wrap(source="torch", target="drjit")`` around two ``dr.CustomOp``s (its conversions, its
flatten/unflatten of the arguments, a Dr.Jit AD traversal that reaches the custom operation).
This times one verb through each, alternating the bridges call by call so that both see the same
machine load, and reports medians (ms) of a forward pass without gradients and of a forward and
backward pass. Scenes as scripts/bench_render.py's: an ellipsoid of the level-``level``
icosphere, a random unit texture [bins, q, q, C], a random unit feature map, weights and the
background ``beta``, camera at distance 5.

    python -m ntdm.experiments.bridge_timing --configs paper_default,small --iters 15 --json out.json
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from ntdm.camera import Camera
from ntdm.device import resolve_device
from ntdm.io import write_json
from ntdm.renderer import make_renderer
from ntdm.template import icosphere


@dataclass(frozen=True)
class BridgeConfig:
    """One timed scene and verb (``mode``: "features" = render, "similarity" = the fused pass)."""

    mode: str
    H: int
    W: int
    C: int
    bins: int = 7
    q: int = 256
    level: int = 4


CONFIGS = {
    "paper_default": BridgeConfig("features", 80, 100, 128),
    "paper_default_similarity": BridgeConfig("similarity", 80, 100, 128),
    "small": BridgeConfig("features", 32, 40, 8, q=16, level=3),
    "small_similarity": BridgeConfig("similarity", 32, 40, 8, q=16, level=3),
}


def _scene(c: BridgeConfig, dev: torch.device, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    template, faces = icosphere(c.level, device=dev)
    draw = {"texture": (c.bins, c.q, c.q, c.C), "fmap": (c.C, c.H, c.W), "beta": (c.C,), "w": (c.C + 1, c.H, c.W)}
    s = {k: torch.randn(*shape, generator=g).to(dev) for k, shape in draw.items()}
    s["texture"], s["fmap"], s["beta"] = F.normalize(s["texture"], dim=-1), F.normalize(s["fmap"], dim=0), \
        F.normalize(s["beta"], dim=0)
    s.update(template=template, faces=faces, verts=template * torch.tensor([0.6, 0.45, 0.35], device=dev),
             camera=Camera.from_pose(0.5, 0.2, 0.05, 5.0, c.H, c.W, focal=0.8 * c.H / 2 / (0.6 / 5.0), device=dev))
    return s


def time_bridges(c: BridgeConfig, iters: int = 10, seed: int = 0, device: str = "auto",
                 settings: dict | None = None) -> dict:
    """Medians over ``iters`` alternated calls of each bridge, after one warm-up call each.

    Args:
        c: the scene and verb.
        iters: timed calls per bridge and pass.
        seed: of the random texture, feature map and weights.
        device: torch device (and with it the Mitsuba variant).
        settings: Mitsuba renderer settings (default: the renderer's, spp 4, sppp 0.5).

    Returns:
        ``{"config", "iters", "device", bridge: {"fwd_ms", "fwdbwd_ms"}}`` for both bridges.
    """
    from ntdm.mi_integrator import bridge
    from ntdm.variant import select_variant_for_device

    dev = resolve_device(device)
    select_variant_for_device(dev)
    s = _scene(c, dev, seed)
    r = make_renderer("mitsuba", c.H, c.W, **(settings or {}))
    times: dict[str, dict[str, list[float]]] = {b: {"fwd": [], "fwdbwd": []} for b in bridge.BRIDGES}

    def call(which: str, i: int, backward: bool) -> float:
        v = (s["verts"] * (1 + 0.01 * (i % 7))).requires_grad_(backward)  # new vertices every call
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        t0 = time.perf_counter()
        with torch.set_grad_enabled(backward):
            v_cam, rot, _ = r._camera_frame(v, s["camera"], c.bins)
            job = r._job(v_cam, s["faces"], s["template"], s["texture"], s["camera"], s["beta"])
            if c.mode == "features":
                img = bridge.feature_image(job, v_cam, rot, r._temperature, bridge=which)
            else:
                f, offset, gain, pw = r._pixel_weights(s["fmap"], s["beta"], True)
                img = bridge.similarity_image(job, v_cam, rot, r._temperature, f, offset, gain, True, pw=pw,
                                              bridge=which)
            loss = (img * s["w"][: img.shape[-1]].permute(1, 2, 0)).sum()
            if backward:
                loss.backward()
        float(loss.detach())  # waits for the result (asynchronous on CUDA)
        return 1000 * (time.perf_counter() - t0)

    for which in bridge.BRIDGES:  # warm-up: compile or load the kernels of both passes
        call(which, 0, True)
    for i in range(1, iters + 1):
        order = bridge.BRIDGES if i % 2 else bridge.BRIDGES[::-1]
        for backward in (False, True):
            for which in order:
                times[which]["fwdbwd" if backward else "fwd"].append(call(which, i, backward))
    out = {"config": asdict(c), "iters": iters, "device": str(dev), "settings": asdict(r.settings)}
    for which, t in times.items():
        out[which] = {"fwd_ms": round(statistics.median(t["fwd"]), 1),
                      "fwdbwd_ms": round(statistics.median(t["fwdbwd"]), 1)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", default=",".join(CONFIGS), help="comma-separated subset of " + ",".join(CONFIGS))
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)  # as the Mitsuba verbs run torch on the CPU (Renderer.loop_threads)
    rows = []
    for name in a.configs.split(","):
        row = {"name": name, **time_bridges(CONFIGS[name], a.iters, device=a.device)}
        rows.append(row)
        print(f"{name:26s} autograd {row['autograd']['fwd_ms']:7.1f} / {row['autograd']['fwdbwd_ms']:7.1f} ms   "
              f"drwrap {row['drwrap']['fwd_ms']:7.1f} / {row['drwrap']['fwdbwd_ms']:7.1f} ms  (fwd / fwd+bwd)",
              flush=True)
    if a.json:
        write_json(a.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
