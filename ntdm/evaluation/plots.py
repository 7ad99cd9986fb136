"""Plots of ``{method: {split: metrics}}``: accuracy vs occlusion level, and per nuisance."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ntdm.evaluation.metrics import SPLITS_NUISANCE, SPLITS_OCCLUSION
from ntdm.export.files import atomic_write


def _figure():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display on a headless machine
    import matplotlib.pyplot as plt

    return plt


def plot_occlusion(metrics: dict[str, dict[str, dict]], path: str | os.PathLike) -> Path | None:
    """Acc@pi/6, Acc@pi/18 and amodal IoU (percent) against the occlusion level, a line per method."""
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
            ax.plot(levels, [np.nan if y is None else 100 * y for y in ys], marker="o", label=method)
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
    """Grouped bars of Acc@pi/6 per OOD nuisance, a bar per method; None when no nuisance split."""
    splits = [s for s in SPLITS_NUISANCE if any(s in m for m in metrics.values())]
    if not splits:
        return None
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / max(1, len(metrics))
    x = np.arange(len(splits))
    for i, (method, per_split) in enumerate(metrics.items()):
        ys = [per_split.get(s, {}).get("acc_pi6") for s in splits]
        ax.bar(x + i * width, [0 if y is None else 100 * y for y in ys], width, label=method)
    ax.set_xticks(x + 0.4 - width / 2, splits)
    ax.set_ylabel("Acc@π/6 (percent)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
    return out
