#!/usr/bin/env python
"""Noise of the Mitsuba backend's pose gradients, split into the silhouette and the interior term.

The scene of scripts/bench_render.py at the paper's default (``bench_render.scene``: 80x100,
C = 128, b = 7, q = 256, 2562-vertex ellipsoid, spp 4): the similarity loss of a feature map
rendered at the scene's pose (with noise added), at a nearby pose, differentiated w.r.t. the
camera's azimuth, elevation, in-plane rotation and distance, once per seed. The silhouette term of a gradient is the gradient minus that of the same
seed with ``sppp = 0`` (the interior samples are the same: the silhouette pass has a random
stream of its own). For each sampler (``--samplers``: ``stratified`` or ``independent``, each
with an ``sppp``), it reports the relative standard deviation over the seeds (sd / |mean|) of the
silhouette term per parameter, and that of the whole gradient, whose noise the interior term's
spp 4 dominates. Mean values across samplers agree within their standard errors (the estimators
are unbiased); a sampler with a smaller relative sd needs fewer samples for the same noise.

    python scripts/silhouette_noise.py --json out.json [--seeds 24] [--samplers independent:1,stratified:0.5]
    JSON: {"params", "seeds", "rows": [{"sampler", "sppp", "samples", "silhouette_mean",
           "silhouette_rel_sd", "total_mean", "total_rel_sd", "fwdbwd_ms"}], "device", "date"}
"""
from __future__ import annotations

import argparse
import datetime
import statistics
import sys
import time

PARAMS = ("azimuth", "elevation", "theta", "distance")
SCENE = "paper_default_similarity"  # scripts/bench_render.py's scene at the paper's default
SAMPLERS = "independent:1,stratified:1,independent:0.5,stratified:0.5,stratified:0.25"


def _parse_samplers(text: str) -> list[tuple[str, float]]:
    out = []
    for item in [s for s in text.split(",") if s]:
        name, _, sppp = item.partition(":")
        if name not in ("stratified", "independent") or not sppp:
            raise ValueError(f"--samplers: expected items like stratified:0.5 or independent:1, got {item!r}")
        out.append((name, float(sppp)))
    return out


def measure(samplers: list[tuple[str, float]], seeds: int) -> dict:
    import torch
    import torch.nn.functional as F
    from bench_render import CONFIGS, scene

    from ntdm.camera import Camera
    from ntdm.mi_integrator.integrator import silhouette_samples
    from ntdm.renderer import make_renderer
    from ntdm.variant import select_variant_for_device

    select_variant_for_device(torch.device("cpu"))
    torch.set_num_threads(1)
    H, W = CONFIGS[SCENE]["H"], CONFIGS[SCENE]["W"]
    sc = scene(SCENE)
    template, faces, texture, beta, verts = (sc[k] for k in ("template", "faces", "texture", "beta", "verts"))
    focal = sc["camera"].focal
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():  # the target: the object at the scene's pose, with noise
        reference = make_renderer("mitsuba", H, W, spp=64, sppp=0, vary_seed=False)
        target = reference.render(verts, faces, template, texture, sc["camera"], background=beta).features
        target = F.normalize(target + 0.3 * torch.randn(target.shape, generator=g), dim=0)

    def gradient(renderer) -> tuple[torch.Tensor, float]:
        pose = [torch.tensor(x, requires_grad=True) for x in (0.6, 0.25, 0.1, 5.2)]
        cam = Camera.from_pose(*pose, H, W, focal=focal)
        t0 = time.perf_counter()
        loss = renderer.similarity(verts, faces, template, texture, cam, target, beta, foreground=False).loss
        grad = torch.stack(torch.autograd.grad(loss, pose))
        return grad, time.perf_counter() - t0

    rows = []
    for name, sppp in samplers:
        settings = dict(spp=4, seed=1000, vary_seed=True)
        full = make_renderer("mitsuba", H, W, sppp=sppp, stratify_silhouette=name == "stratified", **settings)
        interior = make_renderer("mitsuba", H, W, sppp=0, **settings)  # same seeds, same interior samples
        gradient(full), gradient(interior)  # warm-up (kernels); both sequences advance alike
        totals, sils, times = [], [], []
        for _ in range(seeds):
            total, dt = gradient(full)
            sils.append(total - gradient(interior)[0])
            totals.append(total)
            times.append(dt)
        T, S = torch.stack(totals), torch.stack(sils)

        def rel_sd(x: torch.Tensor) -> list[float]:
            return (x.std(0) / x.mean(0).abs()).tolist()

        rows.append({"sampler": name, "sppp": sppp, "samples": silhouette_samples(H, W, sppp),
                     "silhouette_mean": S.mean(0).tolist(), "silhouette_sem": (S.std(0) / seeds ** 0.5).tolist(),
                     "silhouette_rel_sd": rel_sd(S), "total_mean": T.mean(0).tolist(), "total_rel_sd": rel_sd(T),
                     "fwdbwd_ms": 1000 * statistics.median(times)})
        r = rows[-1]
        print(f"{name:12s} sppp {sppp:5.2f} ({r['samples']:5d} samples)  silhouette rel sd "
              + " ".join(f"{p} {100 * v:6.1f} %" for p, v in zip(PARAMS, r["silhouette_rel_sd"]))
              + "   whole gradient " + " ".join(f"{100 * v:6.0f} %" for v in r["total_rel_sd"])
              + f"   {r['fwdbwd_ms']:.0f} ms", flush=True)
    return {"params": list(PARAMS), "seeds": seeds, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--samplers", default=SAMPLERS, help=f"comma-separated sampler:sppp items (default {SAMPLERS})")
    a = ap.parse_args(argv)
    try:
        samplers = _parse_samplers(a.samplers)
    except ValueError as e:
        ap.error(str(e))
    from bench_render import device_name

    out = measure(samplers, a.seeds)
    out |= {"device": device_name("mitsuba", "cpu"), "date": datetime.date.today().isoformat()}
    if a.json:
        from ntdm.io import write_json

        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
