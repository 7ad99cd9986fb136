"""The backend comparison's report: ``comparison.md`` (markdown tables) and its three plots.

Both read only the report dict of ntdm.experiments.compare_backends (the content of
``comparison.json``), so a finished comparison can be re-rendered without rerunning it.
"""
from __future__ import annotations

import math
import statistics
from pathlib import Path

import numpy as np

from ntdm.io import atomic_write


def _save_figure(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"), suffix=".png")


def _median(xs) -> float:
    return statistics.median(xs) if xs else math.nan


def markdown_report(rep: dict) -> str:
    """The comparison as markdown: per-scene table, medians, the sigma sweep and the speed table."""
    lines = ["# Backend comparison: Mitsuba (projective sampling) vs raster (soft silhouette)", "",
             f"seed {rep['seed']}; raster settings {rep['raster_settings']}; "
             f"mitsuba settings {rep['mitsuba_settings']}.", "",
             "Gradients of the similarity loss w.r.t. pose, scale and 3 vertex bumps (pixel units). "
             "`own FD`: each backend against central differences of its own forward (raster: hard, "
             "8x8 samples; Mitsuba: high spp, common random numbers). `Mitsuba FD`: against the "
             "unbiased Mitsuba reference. Mitsuba gradient = mean of "
             f"{rep['settings']['mitsuba_estimates']} default-settings estimates.", "",
             "| scene | mask IoU | feat L2 (rel) | Mitsuba rel err / cos (own FD) | raster rel err / cos (own FD) "
             "| raster rel err / cos (Mitsuba FD) |",
             "|---|---|---|---|---|---|"]
    for s in rep["scenes"]:
        gm, gr, gx = s["grad"]["mitsuba"], s["grad"]["raster"], s["grad_vs_mitsuba_fd"]["raster"]
        lines.append(f"| {s['name']} | {s['mask_iou']:.3f} | {s['feat_l2']:.3f} ({s['feat_l2_rel']:.3f}) | "
                     f"{gm['rel_err']:.3f} / {gm['cosine']:.3f} | {gr['rel_err']:.3f} / {gr['cosine']:.3f} | "
                     f"{gx['rel_err']:.3f} / {gx['cosine']:.3f} |")
    sc = rep["scenes"]
    lines += ["", f"Medians over {len(sc)} scenes: mask IoU {_median([s['mask_iou'] for s in sc]):.3f}; "
              f"Mitsuba rel err {_median([s['grad']['mitsuba']['rel_err'] for s in sc]):.3f} "
              f"(one estimate: {_median([s['grad']['mitsuba']['single_estimate_rel_err'] for s in sc]):.3f}); "
              f"raster rel err vs own FD {_median([s['grad']['raster']['rel_err'] for s in sc]):.3f}, "
              f"vs Mitsuba FD {_median([s['grad_vs_mitsuba_fd']['raster']['rel_err'] for s in sc]):.3f}; "
              f"raster hard FD vs Mitsuba FD {_median([s['grad_vs_mitsuba_fd']['raster_hard_fd']['rel_err'] for s in sc]):.3f}.",
              "", f"## Soft rasterizer vs sigma ({rep['sigma_sweep']['scene']}, "
              f"{rep['sigma_sweep']['shifts']} sub-pixel shifts; errors relative to the reference norm)", "",
              "| sigma (px^2) | cull_backfaces | bias | std | median cosine |", "|---|---|---|---|---|"]
    for row in rep["sigma_sweep"]["rows"]:
        lines.append(f"| {row['sigma']:g} | {row['cull_backfaces']} | {row['bias']:.3f} | {row['std']:.3f} | "
                     f"{row['cosine_median']:.3f} |")
    sp = rep["speed"]
    su = sp["setup"]
    lines += ["", f"## Speed (similarity loss, {su['vertices']} vertices, {su['height']}x{su['width']}, "
              f"C = {su['channels']}, {su['bins']} bins, q = {su['texture_size']}, median of {su['reps']}, "
              f"{su['threads']} threads, alternating)", "",
              "| backend | forward ms | forward+backward ms |", "|---|---|---|",
              f"| mitsuba | {sp['mitsuba_fwd_ms']:.1f} | {sp['mitsuba_fwdbwd_ms']:.1f} |",
              f"| raster | {sp['raster_fwd_ms']:.1f} | {sp['raster_fwdbwd_ms']:.1f} |", "",
              f"ratio raster / mitsuba (forward+backward): {sp['ratio_raster_over_mitsuba']:.3f}; "
              f"forward: {sp['ratio_fwd_raster_over_mitsuba']:.3f}", ""]
    return "\n".join(lines)


def plot_report(rep: dict, out: Path) -> None:
    """Write grad_errors.png, sigma_sweep.png and speed.png into ``out``."""
    from ntdm.extras import require

    require("plots", "the plots of ntdm compare-backends")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s["name"] for s in rep["scenes"]]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(names)), 4))
    series = [("Mitsuba vs own FD", [s["grad"]["mitsuba"]["rel_err"] for s in rep["scenes"]]),
              ("raster vs own (hard) FD", [s["grad"]["raster"]["rel_err"] for s in rep["scenes"]]),
              ("raster vs Mitsuba FD", [s["grad_vs_mitsuba_fd"]["raster"]["rel_err"] for s in rep["scenes"]])]
    for k, (label, ys) in enumerate(series):
        ax.bar(x + (k - 1) * 0.27, ys, 0.27, label=label)
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("relative gradient error")
    ax.legend(fontsize=8)
    _save_figure(fig, out / "grad_errors.png")
    plt.close(fig)

    rows = rep["sigma_sweep"]["rows"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for cull, style in ((False, "-"), (True, "--")):
        part = [r for r in rows if r["cull_backfaces"] == cull]
        s = [r["sigma"] for r in part]
        tag = "front faces" if cull else "all faces"
        ax.plot(s, [r["bias"] for r in part], "o" + style, color="C0", label=f"bias, {tag}")
        ax.plot(s, [r["std"] for r in part], "s" + style, color="C1", label=f"std over sub-pixel shifts, {tag}")
    ax.set_xscale("log")
    ax.set_xlabel("sigma (squared pixels)")
    ax.set_ylabel("error / |reference|")
    ax.set_title("soft rasterizer gradient vs hard 8x8 FD")
    ax.legend(fontsize=8)
    _save_figure(fig, out / "sigma_sweep.png")
    plt.close(fig)

    sp = rep["speed"]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.bar([0, 1], [sp["mitsuba_fwd_ms"], sp["raster_fwd_ms"]], 0.35, label="forward")
    ax.bar([0.35, 1.35], [sp["mitsuba_fwdbwd_ms"], sp["raster_fwdbwd_ms"]], 0.35, label="forward+backward")
    ax.set_xticks([0.17, 1.17], ["mitsuba", "raster"])
    ax.set_ylabel("median ms")
    ax.legend(fontsize=8)
    _save_figure(fig, out / "speed.png")
    plt.close(fig)
