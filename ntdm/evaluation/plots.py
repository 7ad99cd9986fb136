"""Plots of ``{method: {split: metrics}}``: accuracy vs occlusion level, and per nuisance."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ntdm.evaluation.metrics import SPLITS_NUISANCE, SPLITS_OCCLUSION
from ntdm.extras import require
from ntdm.io import atomic_write


def _figure():
    require("plots", "the plots of ntdm evaluate")
    import matplotlib

    matplotlib.use("Agg")  # files only, no display on a headless machine
    import matplotlib.pyplot as plt

    return plt


def plot_occlusion(metrics: dict[str, dict[str, dict]], path: str | os.PathLike) -> Path | None:
    """Acc@pi/6, Acc@pi/18 and amodal IoU (percent) against the occlusion level, a line per method,
    each point with its 95 % interval."""
    levels = [lv for lv in SPLITS_OCCLUSION if any(lv in m for m in metrics.values())]
    if not levels:
        return None
    plt = _figure()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, (key, title) in zip(axes, (("acc_pi6", "Acc@π/6"), ("acc_pi18", "Acc@π/18"), ("amodal_iou", "amodal IoU"))):
        for method, per_split in metrics.items():
            ys = [per_split.get(lv, {}).get(key) for lv in levels]
            if all(y is None for y in ys):
                continue
            # the 95 % interval of each point as an error bar (Wilson / bootstrap, see metrics)
            cis = [per_split.get(lv, {}).get(f"{key}_ci") for lv in levels]
            y = np.array([np.nan if v is None else 100 * v for v in ys])
            lo = np.array([np.nan if c is None else 100 * c[0] for c in cis])
            hi = np.array([np.nan if c is None else 100 * c[1] for c in cis])
            ax.errorbar(levels, y, yerr=np.nan_to_num(np.stack([y - lo, hi - y])), marker="o", capsize=3,
                        label=method)
        ax.set_title(title)
        ax.set_xlabel("occlusion level")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("percent")
    for ax in axes:
        if ax.lines:
            ax.legend(fontsize=8)
            break
    fig.tight_layout()
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
    return out


def plot_nuisances(metrics: dict[str, dict[str, dict]], path: str | os.PathLike) -> Path | None:
    """Grouped bars of Acc@pi/6 per OOD nuisance, a bar per method with its 95 % interval; None
    when no nuisance split."""
    splits = [s for s in SPLITS_NUISANCE if any(s in m for m in metrics.values())]
    if not splits:
        return None
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / max(1, len(metrics))
    x = np.arange(len(splits))
    for i, (method, per_split) in enumerate(metrics.items()):
        ys = [per_split.get(s, {}).get("acc_pi6") for s in splits]
        cis = [per_split.get(s, {}).get("acc_pi6_ci") for s in splits]
        y = np.array([0.0 if v is None else 100 * v for v in ys])
        err = np.array([[0.0, 0.0] if c is None else [y[j] - 100 * c[0], 100 * c[1] - y[j]]
                        for j, c in enumerate(cis)]).T
        ax.bar(x + i * width, y, width, yerr=err, capsize=2, label=method)
    ax.set_xticks(x + 0.4 - width / 2, splits)
    ax.set_ylabel("Acc@π/6 (percent)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
    return out
