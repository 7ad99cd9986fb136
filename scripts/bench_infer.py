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

At the paper's setting the new path runs twice: with the convergence stop (``new_*``: the steps
it used) and with every one of the 300 steps (``full_*``, ``--full-images`` images; no
extrapolation), so the time per image can be set beside the paper's 12 s on one GPU.

``--defaults RUN`` (a finished ``ntdm demo`` folder) measures, on the demo's ``val`` images of
every level, what a user's ``ntdm infer`` costs and gets: the command itself in a fresh process,
once with no inference flags (today's default, the demo's settings) and once with the flags of
the CPU default before it (``PREVIOUS_DEFAULT``: the 12-azimuth grid, 60 steps, every category
fitted, one process). Each run's wall time is the whole command's (start-up, model loading, the
first image and its search maps included: each run renders its maps into a folder of its own,
empty at the start unless ``--defaults-maps model``), divided by the images; then Acc pi/6 and
classification per level for both, and image by image which verdicts differ (McNemar). The
folders go under ``--defaults-dir`` (default ``RUN/bench_defaults``; delete it to measure again).

    python scripts/bench_infer.py --json out.json [--backends mitsuba,raster] [--settings demo,paper]
                                  [--full-images N] [--demo runs/demo [--agreement-limit N]]
                                  [--defaults runs/demo [--defaults-limit N] [--defaults-maps fresh|model]]
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch
import torch.nn.functional as F

SETTINGS = {
    # name: feature map h x w, channels C, texture q, template level, latents k, Adam steps
    "demo": dict(h=24, w=30, C=32, q=64, level=3, k=4, steps=30),  # DemoSettings: 192x240 crops, stride 8
    "paper": dict(h=80, w=100, C=128, q=256, level=4, k=6, steps=300),
}
POSES = [(1.0, 0.3, 0.1), (4.0, 0.1, -0.2), (2.2, 0.5, 0.0), (5.5, 0.2, 0.15), (0.3, 0.0, -0.1)]
# `ntdm infer`'s CPU default before the demo's settings became it (0.4.0): the paper's 12-azimuth
# grid, 60 Adam steps, every category fitted, in one process.
PREVIOUS_DEFAULT = ["--grid", "12x4x3", "--steps", "60", "--init-batch", "36", "--prune-top", "0", "--workers", "1"]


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


def bench(setting: str, backend: str, images: int, n_cat: int, direct_steps: int, seed: int,
          full_images: int = 1) -> dict:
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
    full = []
    if new_cfg.converge_window and setting == "paper":  # every step run, nothing extrapolated
        full_cfg = replace(new_cfg, converge_window=0)
        for i in range(full_images):
            trained, shapes, image, cam = _problem(s, backend, n_cat, POSES[i % len(POSES)], seed)
            res = infer_image(image, cam, trained, shapes, renderers, full_cfg)
            full.append({"total_s": res.time_s, "search_s": statistics.mean(c.time_s for c in res.searches.values()),
                         "steps_used": statistics.mean(f.steps for f in res.fits.values())})
        rows["full_images"] = full_images
    for name, runs in (("direct", direct), ("new", new), ("full", full)):
        for k in ("total_s", "search_s", "steps_used"):
            rows[f"{name}_{k}"] = statistics.median(x[k] for x in runs) if runs else None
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
    p.add_argument("--settings", default="demo,paper",
                   help=f"comma-separated of {list(SETTINGS)}; none: no synthetic rows (with --demo or --defaults)")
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
    p.add_argument("--full-images", type=int, default=1,
                   help="synthetic images the paper's setting runs with all its steps (0: none)")
    p.add_argument("--defaults", default=None, help="a finished ntdm demo folder: time `ntdm infer` at its default "
                                                    "and at the previous default on its val images, with accuracy")
    p.add_argument("--defaults-dir", default=None, help="where the two runs go (default DEFAULTS/bench_defaults)")
    p.add_argument("--defaults-limit", type=int, default=None, help="first N val images per level")
    p.add_argument("--defaults-maps", default="fresh", choices=["fresh", "model"],
                   help="fresh: each run renders its search maps into an empty folder (a first run on a model); "
                        "model: the model's own folder, as the demo left it")
    args = p.parse_args(argv)
    if args.settings == "none":
        args.settings = ""
    from ntdm.benchmark import cpu_share, cpu_times

    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for name in [n for n in args.settings.split(",") if n]:
        for backend in args.backends.split(","):
            before = cpu_times()
            row = bench(name, backend, args.images, args.categories, args.direct_steps, args.seed, args.full_images)
            row["cpu_share"] = cpu_share(before, cpu_times())  # how busy the machine was meanwhile
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    print("| setting | backend | feature map | C | q | level | k | maps s (once) | step s | direct: search s / "
          "total s per image | new: search s / steps used / total s per image | all steps: steps / total s "
          "per image | speed-up | steal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        full = "" if r["full_total_s"] is None else f"{r['full_steps_used']:.0f} / {r['full_total_s']:.1f}"
        print(f"| {r['setting']} | {r['backend']} | {r['h']}x{r['w']} | {r['C']} | {r['q']} | {r['level']} | "
              f"{r['k']} | {r['maps_s']:.1f} | {r['step_s']:.3f} | {r['direct_search_s']:.2f} / "
              f"{r['direct_total_s']:.1f} | {r['new_search_s']:.3f} / {r['new_steps_used']:.0f} / "
              f"{r['new_total_s']:.2f} | {full} | {r['speedup']:.1f}x | {_steal(r['cpu_share'])} |")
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
    if args.defaults:
        result["defaults"] = infer_defaults(args.defaults, args.defaults_dir, args.defaults_limit, args.defaults_maps,
                                            args.seed)
        print(defaults_table(result["defaults"]))
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, result)
    return 0


def infer_defaults(demo: str, out: str | None, limit: int | None, maps: str, seed: int) -> dict:
    """``ntdm infer`` on the demo's val images of every level, at its default and at
    :data:`PREVIOUS_DEFAULT`, each in a fresh process, the whole command timed; scored and paired.
    Returns {"runs": {name: {"flags", "wall_s", "images", "s_per_image", "mean_image_s",
    "levels": {level: {"n", "acc_pi6", "cls_acc"}}}}, "paired": {level: {metric: paired
    difference, default minus previous}}, "maps": maps}."""
    from dataclasses import replace as replace_score

    from ntdm.demo import finished_demo_settings
    from ntdm.evaluation.metrics import paired_by_split, summarize_by_split
    from ntdm.evaluation.run import score_run

    root = Path(demo)
    settings, _ = finished_demo_settings(root)
    out_root = Path(out) if out else root / "bench_defaults"
    levels = ",".join(settings.levels)
    runs, scores = {}, {}
    for name, flags in (("previous", PREVIOUS_DEFAULT), ("default", [])):
        folder = out_root / name
        cmd = [sys.executable, "-c", "import sys; from ntdm.cli import main; sys.exit(main())", "infer",
               "--data", str(root / "data"), "--model", str(root / "train"), "--shapes", str(root / "shapes"),
               "--out", str(folder), "--split", "val", "--subsets", levels, "--seed", str(seed), "--no-mesh",
               "--quiet", *flags]
        cmd += ["--limit", str(limit)] if limit else []
        if maps == "fresh":
            shutil.rmtree(out_root / f"maps_{name}", ignore_errors=True)
            cmd += ["--search-maps", str(out_root / f"maps_{name}")]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
        if proc.returncode not in (0, 3):  # 3: some image failed, which the scores count as wrong
            raise RuntimeError(f"ntdm infer ({name}) exited {proc.returncode}: {proc.stderr[-2000:]}")
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        image_scores, _ = score_run(folder, root / "data", "val")
        # each image once more under the split "all": the levels pooled, summarised and paired alike
        scores[name] = image_scores + [replace_score(x, split="all") for x in image_scores]
        runs[name] = {"flags": flags, "wall_s": wall, "images": summary["images_done"],
                      "skipped_existing": summary["images_skipped_existing"], "failed": summary["images_failed"],
                      "s_per_image": wall / max(1, summary["images_done"]), "mean_image_s": summary["mean_time_s"],
                      "levels": {lv: {k: m[k] for k in ("n", "acc_pi6", "cls_acc", "n_failed")}
                                 for lv, m in summarize_by_split(scores[name], seed=seed).items()}}
    paired = paired_by_split(scores["previous"], scores["default"], seed=seed)
    return {"runs": runs, "paired": paired, "maps": maps, "levels": list(settings.levels)}


def defaults_table(res: dict) -> str:
    """The Markdown tables of :func:`infer_defaults`: per run its time and accuracies, then per
    level the verdicts only one of the two got right."""
    levels = res["levels"] + ["all"]
    lines = ["| `ntdm infer` | images | wall s | s / image (wall / images) | " + " | ".join(
        f"Acc pi/6 {lv}" for lv in levels) + " | " + " | ".join(f"Cls {lv}" for lv in levels) + " |",
        "|---|---|---|---|" + "---|" * (2 * len(levels))]
    for name, r in res["runs"].items():
        label = "default (no flags)" if name == "default" else "previous default: " + " ".join(r["flags"])
        acc = " | ".join(f"{100 * r['levels'][lv]['acc_pi6']:.1f}" for lv in levels)
        cls = " | ".join(f"{100 * r['levels'][lv]['cls_acc']:.1f}" for lv in levels)
        lines.append(f"| {label} | {r['images']} | {r['wall_s']:.0f} | {r['s_per_image']:.2f} | {acc} | {cls} |")
    lines += ["", "| level | Acc pi/6: only default right / only previous right (McNemar p) | "
              "Cls: only default / only previous (p) |", "|---|---|---|"]
    for lv in levels:
        d = res["paired"].get(lv, {})

        def cell(metric):
            m = d.get(metric)
            # paired_by_split(reference=previous, other=default): "worse" = only the default right
            return "" if m is None else f"{m['worse']} / {m['better']} (p = {m['p_mcnemar']:.2f})"
        lines.append(f"| {lv} | {cell('acc_pi6')} | {cell('cls_acc')} |")
    return "\n".join(lines)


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
