#!/usr/bin/env python
"""Inference time per image: the direct path (every hypothesis rendered for every image, the
fits one after the other, all steps) against the new path (pre-rendered search maps, the fits
batched, the convergence stop), at the demo's and the paper's settings, for each backend, in
one run; prints a Markdown table and writes JSON (``--json``).

The direct path is inference as it was: every hypothesis rendered per image, every candidate
category fitted for all steps. The new path is today's: at the demo's settings the demo's own
inference config (see :func:`configs`), at the paper's InferenceConfig() with the cached search
and the convergence stop. Both paths run the real ``ntdm.inference.pipeline.infer_image`` on a synthetic but sized-alike
problem: ``--categories`` untrained DeformableMesh models (their cost does not depend on the
MLP's weights), smooth random unit textures [7, q, q, C], and an image whose feature map is the
first category's rendering at a known pose over clutter drawn near a background bank, so the fits
have something to converge to and the steps used are meaningful. The backbone is replaced by
that fixed feature map (the backbone's time is not the subject; the demo reports it).

Measured per (setting, backend): ``maps_s`` (rendering the search maps, once per model and
camera geometry; a later process reads them from disk), and for each path the search time per
category, the median time of one Adam step, the steps used, and the total per image (median of
``--images`` images with different true poses; the direct path's total runs ``--direct-steps``
steps and adds the rest as median steps, so the paper's 300 steps need not run on a CPU), and
``cpu_share``: how busy the whole machine was while the row ran (fractions steal / busy / idle
of all cores' time, ``ntdm.benchmark``; the table prints the steal, time the
hypervisor gave other guests, which slows every timing of that row).

``--demo RUN`` (a finished ``ntdm demo`` folder) adds, in the same run, whether the new path
predicts what the direct path does on real images: the settings the demo ran with
(``ntdm.demo.finished_demo_settings``, its Dr.Jit threads included) over the demo's ``val`` images of
every level, once with the cached search and once with ``search="direct"`` (the reference),
then per image the same class and a rotation between the two poses below 2 degrees
(``ntdm compare-runs``). The two result folders go under ``--agreement-dir`` (default
``RUN/bench_agreement``) and resume like any ``ntdm infer`` output; ``--agreement-limit N``
takes the first N images per level.

    python scripts/bench_infer.py --json out.json [--backends mitsuba,raster] [--settings demo,paper]
                                  [--demo runs/demo [--agreement-limit N]]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace

import torch
import torch.nn.functional as F

SETTINGS = {
    # name: feature map h x w, channels C, texture q, template level, latents k, Adam steps
    "demo": dict(h=24, w=30, C=32, q=64, level=3, k=4, steps=30),  # DemoSettings: 192x240 crops, stride 8
    "paper": dict(h=80, w=100, C=128, q=256, level=4, k=6, steps=300),
}
POSES = [(1.0, 0.3, 0.1), (4.0, 0.1, -0.2), (2.2, 0.5, 0.0), (5.5, 0.2, 0.15), (0.3, 0.0, -0.1)]


class _FixedFeatures(torch.nn.Module):
    """Backbone stand-in: returns the prepared feature map whatever the image."""

    def __init__(self, fmap: torch.Tensor):
        super().__init__()
        self.fmap = fmap

    def forward(self, image):
        return self.fmap[None].expand(image.shape[0], -1, -1, -1)


def _problem(s: dict, backend: str, n_cat: int, pose, seed: int):
    """(trained model stand-in, shapes, image, image camera) for one synthetic image."""
    from ntdm.camera import Camera
    from ntdm.geometry import DeformableMesh
    from ntdm.renderer import make_renderer
    from ntdm.training.artifacts import TrainedModel

    g = torch.Generator().manual_seed(seed)
    shapes, textures = {}, {}
    for i in range(n_cat):
        name = f"cat{i}"
        m = DeformableMesh(s["k"], name, cad_names=[f"{j + 1:02d}" for j in range(s["k"])], level=s["level"])
        for p in m.parameters():
            p.requires_grad_(False)
        shapes[name] = m
        base = torch.randn(1, s["C"], 6, 12, generator=g).expand(7, -1, -1, -1)
        tex = F.interpolate(base, size=(s["q"], s["q"]), mode="bicubic", align_corners=False)
        textures[name] = F.normalize(tex, dim=1).permute(0, 2, 3, 1).contiguous()
    focal = 3000.0 / 8 * s["h"] / 80  # NeMo's crops: focal 3000 px at 640 x 800, stride 8
    cam_f = Camera.from_pose(*pose, 5.0, s["h"], s["w"], focal=focal)
    m0 = shapes["cat0"]
    with torch.no_grad():
        out = make_renderer("raster", s["h"], s["w"]).render(m0(m0.one_hot(1)), m0.faces, m0.template,
                                                             textures["cat0"], cam_f)
    bank = F.normalize(torch.randn(8, s["C"], generator=g), dim=1)
    pick = torch.randint(0, 8, (s["h"], s["w"]), generator=g)
    clutter = F.normalize(bank[pick].permute(2, 0, 1) + 0.5 * torch.randn(s["C"], s["h"], s["w"], generator=g), dim=0)
    a = out.mask[None]
    fmap = F.normalize(a * F.normalize(out.features, dim=0) + (1 - a) * clutter, dim=0)
    trained = TrainedModel(_FixedFeatures(fmap), textures, bank, list(shapes), 5.0, 8)
    image = torch.rand(3, 8 * s["h"], 8 * s["w"], generator=g)
    cam_img = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 8 * s["h"], 8 * s["w"], focal=8 * focal)
    return trained, shapes, image, cam_img


def _timed_steps(fn, n: int) -> float:
    """Median wall time of ``n`` calls of ``fn`` after one warm-up call."""
    fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def configs(setting: str):
    """(new, direct) InferenceConfig of a setting. demo: the demo's own settings (cached search on
    the 24-azimuth grid, only the best category fitted, each start with its flip, convergence
    stop) against the path before (direct search on the 12-azimuth grid, every category fitted
    from one start, all steps); paper: InferenceConfig() against the same with the direct search
    and no convergence stop."""
    from ntdm.demo import DemoSettings
    from ntdm.inference.config import InferenceConfig

    if setting == "demo":
        new = DemoSettings().inference_config()
        return new, replace(new, search="direct", converge_window=0, n_azimuth=12, prune_top=None, flip_start=False)
    new = InferenceConfig(steps=SETTINGS[setting]["steps"])
    return new, replace(new, search="direct", converge_window=0)


def bench(setting: str, backend: str, images: int, n_cat: int, direct_steps: int, seed: int) -> dict:
    from ntdm.inference.fit import FitProblem, Hypothesis, optimize_many
    from ntdm.inference.models import Renderers
    from ntdm.inference.objective import Target, augment_texture
    from ntdm.inference.pipeline import infer_image

    s = SETTINGS[setting]
    new_cfg, direct_cfg = configs(setting)
    direct_cfg = replace(direct_cfg, steps=min(direct_steps, s["steps"]))
    renderers = Renderers(backend)
    rows = {"setting": setting, "backend": backend, "categories": n_cat, **s}

    # Search maps: rendered once per model and geometry (the first image pays it).
    trained, shapes, image, cam = _problem(s, backend, n_cat, POSES[0], seed)
    t = time.perf_counter()
    infer_image(image, cam, trained, shapes, renderers, replace(new_cfg, steps=0))
    rows["maps_s"] = (time.perf_counter() - t) / n_cat

    # One Adam step of one fit (forward + backward + update), the same code for both paths.
    target = Target(trained.backbone.fmap, trained.background, new_cfg.clutter)
    m0 = shapes["cat0"]
    r = renderers.get(s["h"], s["w"])
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.3), torch.tensor(0.0), torch.tensor(5.0),
                       torch.tensor([s["w"] / 2, s["h"] / 2]), m0.one_hot(1), torch.ones(3))
    prob = FitProblem(r, m0, augment_texture(trained.textures["cat0"]), target, cam.focal / 8, start)
    one = replace(new_cfg, steps=1, converge_window=0)
    rows["step_s"] = _timed_steps(lambda: optimize_many([prob], one), 5)

    new, direct = [], []
    for i in range(images):
        trained, shapes, image, cam = _problem(s, backend, n_cat, POSES[i % len(POSES)], seed)
        res = infer_image(image, cam, trained, shapes, renderers, new_cfg)
        new.append({"total_s": res.time_s, "search_s": statistics.mean(c.time_s for c in res.searches.values()),
                    "steps_used": statistics.mean(f.steps for f in res.fits.values()), "fitted": len(res.fits)})
        res_d = infer_image(image, cam, trained, shapes, renderers, direct_cfg)
        fitted = n_cat if direct_cfg.prune_top is None else min(n_cat, direct_cfg.prune_top)
        rest = (s["steps"] - direct_cfg.steps) * fitted * rows["step_s"]
        direct.append({"total_s": res_d.time_s + rest,
                       "search_s": statistics.mean(c.time_s for c in res_d.searches.values()),
                       "steps_used": s["steps"]})
        # Same start? The initial searches must pick the same best hypothesis per category.
        new[-1]["same_start"] = all(abs(res.searches[c].init_loss - res_d.searches[c].init_loss) < 5e-3
                                    for c in shapes)
    for name, runs in (("direct", direct), ("new", new)):
        for k in ("total_s", "search_s", "steps_used"):
            rows[f"{name}_{k}"] = statistics.median(x[k] for x in runs)
    rows["speedup"] = rows["direct_total_s"] / rows["new_total_s"]
    rows["same_best_initial_loss"] = sum(x["same_start"] for x in new)
    rows["images"] = images
    rows["new_fitted_categories"] = statistics.median(x["fitted"] for x in new)
    rows["config_new"], rows["config_direct"] = new_cfg.to_dict(), replace(direct_cfg, steps=s["steps"]).to_dict()
    return rows


def _steal(share: dict | None) -> str:
    """The hypervisor's steal share of a row's run, as the table prints it."""
    return "" if share is None else f"{100 * share['steal']:.0f} %"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backends", default="mitsuba,raster")
    p.add_argument("--settings", default="demo,paper", help=f"comma-separated of {list(SETTINGS)}")
    p.add_argument("--images", type=int, default=3, help="synthetic images per setting and backend")
    p.add_argument("--categories", type=int, default=2, help="candidate categories per image")
    p.add_argument("--direct-steps", type=int, default=10,
                   help="Adam steps the direct path runs per fit before extrapolating the rest")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="JSON file for the rows")
    p.add_argument("--demo", default=None, help="a finished ntdm demo folder: also measure cached vs direct "
                                                "agreement on its val images")
    p.add_argument("--agreement-dir", default=None, help="where the two inference runs go (default DEMO/bench_agreement)")
    p.add_argument("--agreement-limit", type=int, default=None, help="first N val images per level")
    args = p.parse_args(argv)
    from ntdm.benchmark import cpu_share, cpu_times

    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for name in args.settings.split(","):
        for backend in args.backends.split(","):
            before = cpu_times()
            row = bench(name, backend, args.images, args.categories, args.direct_steps, args.seed)
            row["cpu_share"] = cpu_share(before, cpu_times())  # how busy the machine was meanwhile
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    print("| setting | backend | feature map | C | q | level | k | maps s (once) | step s | direct: search s / "
          "total s per image | new: search s / steps used / total s per image | speed-up | steal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['backend']} | {r['h']}x{r['w']} | {r['C']} | {r['q']} | {r['level']} | "
              f"{r['k']} | {r['maps_s']:.1f} | {r['step_s']:.3f} | {r['direct_search_s']:.2f} / "
              f"{r['direct_total_s']:.1f} | {r['new_search_s']:.3f} / {r['new_steps_used']:.0f} / "
              f"{r['new_total_s']:.2f} | {r['speedup']:.1f}x | {_steal(r['cpu_share'])} |")
    result = {"rows": rows, "threads": torch.get_num_threads(), "seed": args.seed,
              "categories_per_image": args.categories}
    if args.demo:
        agreement = cached_vs_direct(args.demo, args.agreement_dir, args.agreement_limit, args.seed)
        result["agreement"] = agreement
        print("\n| val subset | images | same class and pose within 2 deg as direct | median gap deg "
              "| median s / image cached | direct |")
        print("|---|---|---|---|---|---|")
        for sub, m in agreement["subsets"].items():
            print(f"| {sub} | {m['n']} | {round(m['agree'] * m['n'])} ({100 * m['agree']:.1f} %) | "
                  f"{m['median_gap_deg']:.2f} | {m['median_time_a_s']:.2f} | {m['median_time_b_s']:.2f} |")
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, result)
    return 0


def cached_vs_direct(demo: str, out: str | None, limit: int | None, seed: int) -> dict:
    """Infer the demo's val images with its settings, cached and direct; compare_runs' answer."""
    from pathlib import Path

    from ntdm.demo import finished_demo_settings
    from ntdm.evaluation.compare import compare_runs as compare
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.models import load_models

    root = Path(demo)
    settings, _ = finished_demo_settings(root)
    trained, shapes = load_models(root / "train", root / "shapes")
    out_root = Path(out) if out else root / "bench_agreement"
    cfg = settings.inference_config()
    folders = {}
    for search in ("cached", "direct"):
        folders[search] = out_root / search
        infer_dataset(root / "data", folders[search], trained, shapes, replace(cfg, search=search),
                      settings.backend, tuple(settings.levels), "val", limit=limit, seed=seed,
                      export_mesh=False, progress=True, search_dir=root / "train" / "search_maps")
    res = compare(str(folders["cached"]), str(folders["direct"]))
    res["config"] = cfg.to_dict()
    return res


if __name__ == "__main__":
    sys.exit(main())
