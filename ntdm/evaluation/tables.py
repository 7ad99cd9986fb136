"""The paper's result tables from ``{method: {split: metrics}}`` (see :mod:`ntdm.evaluation.metrics`).

- :func:`occlusion_table`: Table 1 — Acc@pi/6 and Acc@pi/18 over L0-L3, amodal IoU, top-1
  classification accuracy (percent).
- :func:`nuisance_table`: Table 2 — the OOD-CV nuisances (shape, pose, texture, context,
  weather) and their mean, one block per metric (the paper's pose and amodal IoU, and top-1
  classification, which the paper's Table 2 leaves out but every method here reports).
- :func:`ablation_table`: Table 3 — one row per setup: Acc@pi/6, Acc@pi/18, seg IoU.
A method without a number for a cell (no such output, or no images) shows ``✗``.
"""
from __future__ import annotations

import os
from pathlib import Path

from ntdm.evaluation.metrics import SPLITS_NUISANCE, SPLITS_OCCLUSION
from ntdm.export.files import write_json, write_text

MISSING = "✗"


def _pct(metrics: dict | None, key: str) -> str:
    value = None if metrics is None else metrics.get(key)
    return MISSING if value is None else f"{100.0 * value:.1f}"


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _present(metrics: dict, splits: tuple[str, ...]) -> list[str]:
    seen = {s for per_split in metrics.values() for s in per_split}
    return [s for s in splits if s in seen]


def occlusion_table(metrics: dict[str, dict[str, dict]], splits: tuple[str, ...] = SPLITS_OCCLUSION) -> str:
    """Markdown of Table 1 over the occlusion levels present in ``metrics``."""
    levels = _present(metrics, splits)
    blocks = (("acc_pi6", "Pose Acc π/6"), ("acc_pi18", "Pose Acc π/18"),
              ("amodal_iou", "Amodal IoU"), ("cls_acc", "Cls Acc"))
    head = ["Method"] + [f"{title} {lv}" for _, title in blocks for lv in levels]
    lines = [_row(head), _row(["---"] * len(head))]
    for method, per_split in metrics.items():
        lines.append(_row([method] + [_pct(per_split.get(lv), key) for key, _ in blocks for lv in levels]))
    n = [f"{lv}: {max((m.get(lv, {}).get('n', 0) for m in metrics.values()), default=0)}" for lv in levels]
    return "\n".join(lines) + f"\n\nImages per level: {', '.join(n)}. Numbers in percent.\n"


def nuisance_table(metrics: dict[str, dict[str, dict]], splits: tuple[str, ...] = SPLITS_NUISANCE) -> str:
    """Markdown of Table 2: one block per metric, a column per nuisance and their mean."""
    present = _present(metrics, splits)
    if not present:
        return ""
    out = []
    for key, title in (("acc_pi6", "Pose Acc π/6"), ("acc_pi18", "Pose Acc π/18"), ("amodal_iou", "Amodal IoU"),
                       ("cls_acc", "Cls Acc")):
        head = [title] + present + ["mean"]
        lines = [_row(head), _row(["---"] * len(head))]
        for method, per_split in metrics.items():
            vals = [per_split.get(s, {}).get(key) for s in present]
            mean = None if any(v is None for v in vals) else sum(vals) / len(vals)
            lines.append(_row([method] + [_pct(per_split.get(s), key) for s in present] + [_pct({"m": mean}, "m")]))
        out.append("\n".join(lines))
    return "\n\n".join(out) + "\n"


def ablation_table(metrics: dict[str, dict[str, dict]], split: str = "L0") -> str:
    """Markdown of Table 3: a row per setup (method key), the metrics on ``split``."""
    head = ["Setup", "Pose π/6", "Pose π/18", "Seg IoU", "Cls Acc", "median °", "s / image", "n"]
    lines = [_row(head), _row(["---"] * len(head))]
    for method, per_split in metrics.items():
        m = per_split.get(split)
        med = MISSING if m is None or m.get("median_deg") is None else f"{m['median_deg']:.1f}"
        n = "0" if m is None else str(m.get("n", 0))
        sec = MISSING if m is None or m.get("s_per_image") is None else f"{m['s_per_image']:.2f}"
        lines.append(_row([method, _pct(m, "acc_pi6"), _pct(m, "acc_pi18"), _pct(m, "amodal_iou"),
                           _pct(m, "cls_acc"), med, sec, n]))
    return "\n".join(lines) + (f"\n\nSplit {split}; numbers in percent except the median error (degrees) and the "
                               "median wall time per image (seconds).\n")


def write_metrics(out_dir: str | os.PathLike, metrics: dict[str, dict[str, dict]], settings: dict,
                  per_category: dict | None = None) -> dict[str, Path]:
    """Write ``metrics.json`` (``{METHOD: {SPLIT: {...}}}``), ``tables.md``, ``settings.json``
    (and ``metrics_per_category.json``) into ``out_dir``; returns the paths by name."""
    out = Path(out_dir)
    md = ["# Results", "", "## Occlusion (Table 1 layout)", "", occlusion_table(metrics)]
    nuis = nuisance_table(metrics)
    if nuis:
        md += ["## OOD nuisances (Table 2 layout)", "", nuis]
    if len(metrics) > 1:
        md += ["## Methods and ablations side by side (Table 3 layout, L0)", "", ablation_table(metrics, "L0")]
    paths = {
        "metrics": write_json(out / "metrics.json", metrics),
        "tables": write_text(out / "tables.md", "\n".join(md)),
        "settings": write_json(out / "settings.json", settings),
    }
    if per_category is not None:
        paths["per_category"] = write_json(out / "metrics_per_category.json", per_category)
    return paths
