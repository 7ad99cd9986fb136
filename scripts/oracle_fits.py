#!/usr/bin/env python
"""Search or model? Each image fitted twice, from the pipeline's search and from its true pose.

For every image of the chosen split and levels (its ground-truth category only), runs the demo's
inference as ``ntdm demo`` does (search, Adam from the best hypothesis), and a second fit from
the oracle start: the annotated azimuth, elevation and in-plane angle at the search's distance,
once per start latent of the search, the lowest final loss kept. Both final hypotheses are then
scored again under the same renderer seed, so that the Mitsuba backend's sampling noise cannot
decide between them. Where the pipeline's pose is wrong (error >= pi/6):

- ``search``: the oracle's fit ends at a lower loss, so the model prefers the true pose and a
  better search or more starts would have found it;
- ``model``: the oracle's fit ends at the same or a higher loss, so the model itself prefers the
  wrong pose (features, textures or the loss), and no search can fix it.

``--noise-seeds K`` asks whether the renderer's sampling noise could have decided a verdict: both
final hypotheses are rescored under K more seeds (common samples per seed), and each row gets the
standard deviation of the difference of the two losses over those seeds (``margin_sd``) beside the
margin itself (``margin`` = pipeline loss - oracle loss under the first seed); a wrong pose whose
margin is within 2 ``margin_sd`` of zero counts as ``uncertain`` in the summary (its verdict is
kept).

Prints a table per level and writes the per-image rows, and beside the JSON a bar chart of the
verdicts per level (``oracle.png`` for ``oracle.json``). Use the ``val`` split (the demo reports
``test``): this chooses what to work on.

    .venv/bin/python scripts/oracle_fits.py --demo runs/demo --levels L0,L3 --json oracle.json
    .venv/bin/python scripts/oracle_fits.py --plot oracle.json   # the chart again from a JSON
    JSON: {"rows": [{"level", "category", "index", "name", "pipeline_loss", "pipeline_error_deg",
           "oracle_loss", "oracle_error_deg", "start_error_deg", "verdict", "margin",
           "margin_sd" (null without --noise-seeds), "pipeline_loss_sd", "oracle_loss_sd"}],
           "summary": {level: {"n", "right", "search", "model", "oracle_right", "uncertain"}},
           "noise_seeds": K, "settings": {...}}
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
import zlib
from pathlib import Path

import torch

WRONG = math.pi / 6  # the accuracy threshold the demo reports
UNCERTAIN_SD = 2.0  # a wrong pose's verdict is uncertain when |margin| < this many margin_sd


def _verdict(pipeline_error: float, pipeline_loss: float, oracle_loss: float) -> str:
    """``right`` when the pipeline's pose is within pi/6, else ``search`` or ``model`` (module doc)."""
    if pipeline_error < WRONG:
        return "right"
    return "search" if oracle_loss < pipeline_loss else "model"


def uncertain(row: dict) -> bool:
    """Whether a wrong pose's verdict lies within the sampling noise: ``|margin| <
    UNCERTAIN_SD * margin_sd`` (False for right poses and for rows without ``margin_sd``)."""
    sd = row.get("margin_sd")
    return row["verdict"] != "right" and sd is not None and abs(row["margin"]) < UNCERTAIN_SD * sd


def spread(values: list[float]) -> float:
    """The sample standard deviation of ``values`` (at least two; n - 1 in the denominator)."""
    return statistics.stdev(values)


def summarize(rows: list[dict]) -> dict:
    """Per level: images, right, wrong by search, wrong by model, the oracle fit's own accuracy,
    and the wrong poses whose verdict the sampling noise could have decided (:func:`uncertain`)."""
    out: dict[str, dict] = {}
    for r in rows:
        s = out.setdefault(r["level"], {"n": 0, "right": 0, "search": 0, "model": 0, "oracle_right": 0,
                                        "uncertain": 0})
        s["n"] += 1
        s[r["verdict"]] += 1
        s["oracle_right"] += int(math.radians(r["oracle_error_deg"]) < WRONG)
        s["uncertain"] += int(uncertain(r))
    return out


def plot(summary: dict, path: str | Path) -> Path:
    """Stacked bars per level: right, wrong by the search, wrong by the model (image counts)."""
    from ntdm.evaluation.plots import _figure
    from ntdm.io import atomic_write

    plt = _figure()
    levels = list(summary)
    fig, ax = plt.subplots(figsize=(2.6 + 0.9 * len(levels), 3.4))
    bottom = [0] * len(levels)
    for key, label, colour in (("right", "right (< π/6)", "#4c9f50"), ("search", "wrong: search", "#e0a030"),
                               ("model", "wrong: model", "#c04040")):
        counts = [summary[lv][key] for lv in levels]
        ax.bar(levels, counts, bottom=bottom, label=label, color=colour)
        bottom = [b + c for b, c in zip(bottom, counts)]
    ax.set_ylabel("images")
    ax.set_title("pipeline's pose: right, or wrong by search / model")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))  # beside the bars, not on them
    fig.tight_layout()
    out = atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demo", default="runs/demo", help="a finished `ntdm demo` folder (its model, shapes, data, settings)")
    p.add_argument("--split", default="val", choices=["val", "test"])
    p.add_argument("--levels", default="L0,L3", help="comma-separated subsets")
    p.add_argument("--limit", type=int, default=None, help="images per category and level (the first ones)")
    p.add_argument("--noise-seeds", type=int, default=0, metavar="K",
                   help="rescore both final hypotheses under K more seeds: the sampling noise of each verdict "
                        "(0: off; at least 2)")
    p.add_argument("--json", help="write the rows and the summary here (and the chart beside it, .png)")
    p.add_argument("--plot", metavar="JSON", help="only draw the chart of a JSON this script wrote")
    args = p.parse_args(argv)
    if args.plot:
        print(plot(json.loads(Path(args.plot).read_text())["summary"], Path(args.plot).with_suffix(".png")))
        return 0
    if args.noise_seeds == 1 or args.noise_seeds < 0:
        p.error(f"--noise-seeds: expected 0 (off) or at least 2 seeds, got {args.noise_seeds}")

    from ntdm.variant import select_variant_for_device

    select_variant_for_device(torch.device("cpu"))
    from ntdm.camera import pose_rotation, rotation_error
    from ntdm.data import Pascal3DDataset
    from ntdm.demo import finished_demo_settings
    from ntdm.inference.fit import FitProblem, Hypothesis, fit_categories, optimize_many
    from ntdm.inference.models import load_models, renderers_for
    from ntdm.inference.objective import Objective, Target, augment_texture
    from ntdm.inference.pipeline import _search, extract_features, feature_camera, inference_stride

    demo = Path(args.demo)
    try:
        s, recorded = finished_demo_settings(demo)
    except FileNotFoundError as e:
        p.error(f"--demo: {e}")
    saved = recorded.get("demo", {})
    cfg = s.inference_config()
    trained, shapes = load_models(demo / "train", demo / "shapes")
    renderers = renderers_for(trained, cfg, s.backend)
    stride = inference_stride(trained, cfg)
    levels = [lv for lv in args.levels.split(",") if lv]

    def error_deg(h: Hypothesis, R_gt: torch.Tensor) -> float:
        return math.degrees(float(rotation_error(pose_rotation(h.azimuth, h.elevation, h.theta), R_gt)))

    rows = []
    t0 = time.perf_counter()
    for level in levels:
        for cat in s.categories:
            data = Pascal3DDataset(demo / "data", args.split, [cat], level)
            for i in range(len(data) if args.limit is None else min(args.limit, len(data))):
                item = data[i]
                seed = zlib.crc32(f"{level}/{cat}/{i}".encode()) & 0x7FFFFFFF  # stable across processes
                renderers.reseed(seed)
                g = torch.Generator().manual_seed(seed)
                fmap = extract_features(trained.backbone, item["image"], int(trained.stride), int(trained.stride) // stride)
                target = Target(fmap, trained.background, cfg.clutter)
                cam_f = feature_camera(item["camera"], fmap, stride)
                r = renderers.get(cam_f.height, cam_f.width)
                model, tex = shapes[cat], trained.textures[cat].float()
                search, _ = _search(renderers, r, model, tex, target, cam_f, cfg, g, demo / "train" / "search_maps", cat)
                fit = fit_categories(r, {cat: model}, {cat: tex}, target, cam_f, cfg, {cat: search})[cat]
                truth = [torch.tensor(float(item[k])) for k in ("azimuth", "elevation", "theta")]
                starts = [Hypothesis(*[t.clone() for t in truth], torch.tensor(float(cfg.distance)), cam_f.principal.clone(),
                                     z.clone(), torch.ones(3)) for z in search[2]]
                aug = augment_texture(tex)
                with r.loop_threads():
                    traces = optimize_many([FitProblem(r, model, aug, target, cam_f.focal, h) for h in starts], cfg)
                objective = Objective.from_config(target, cfg)

                def rescore(h: Hypothesis, k: int = 0) -> float:
                    renderers.reseed((seed + k) & 0x7FFFFFFF)  # the same samples for every hypothesis compared
                    with torch.no_grad():
                        out = objective(r, model(h.z, h.scale), model.faces, model.template, aug,
                                        h.camera(target.height, target.width, cam_f.focal), h.scale, h.z,
                                        foreground=False)
                    return float(out.reconstruction)

                oracle = min((tr.result for tr in traces), key=rescore)
                R_gt = pose_rotation(*truth)
                row = {"level": level, "category": cat, "index": i, "name": data.name(i),
                       "pipeline_loss": rescore(fit.result), "pipeline_error_deg": error_deg(fit.result, R_gt),
                       "oracle_loss": rescore(oracle), "oracle_error_deg": error_deg(oracle, R_gt),
                       "start_error_deg": error_deg(fit.start, R_gt)}
                row["verdict"] = _verdict(math.radians(row["pipeline_error_deg"]), row["pipeline_loss"], row["oracle_loss"])
                row["margin"] = row["pipeline_loss"] - row["oracle_loss"]
                row["margin_sd"] = row["pipeline_loss_sd"] = row["oracle_loss_sd"] = None
                if args.noise_seeds:
                    # seeds 1..K after the verdict's own seed 0 (both hypotheses under each)
                    lp = [rescore(fit.result, k) for k in range(1, args.noise_seeds + 1)]
                    lo = [rescore(oracle, k) for k in range(1, args.noise_seeds + 1)]
                    row["margin_sd"] = spread([a - b for a, b in zip(lp, lo)])
                    row["pipeline_loss_sd"], row["oracle_loss_sd"] = spread(lp), spread(lo)
                rows.append(row)
                print(f"{level} {cat:10s} {i:3d}  pipeline {row['pipeline_error_deg']:6.1f} deg loss {row['pipeline_loss']:.5f}"
                      f"  oracle {row['oracle_error_deg']:6.1f} deg loss {row['oracle_loss']:.5f}  {row['verdict']}"
                      + (f"  margin {row['margin']:+.5f} (sd {row['margin_sd']:.5f})" if args.noise_seeds else ""),
                      flush=True)
    summary = summarize(rows)
    print("\n| level | images | right | wrong: search | wrong: model | oracle fit right | wrong, within the noise |"
          "\n|---|---|---|---|---|---|---|")
    for lv, v in summary.items():
        noise = v["uncertain"] if args.noise_seeds else "-"
        print(f"| {lv} | {v['n']} | {v['right']} | {v['search']} | {v['model']} | {v['oracle_right']} | {noise} |")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.json:
        from ntdm.io import write_json

        write_json(args.json, {"rows": rows, "summary": summary, "split": args.split, "noise_seeds": args.noise_seeds,
                               "settings": {"demo": saved}})
        print(f"written: {args.json}, {plot(summary, Path(args.json).with_suffix('.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
