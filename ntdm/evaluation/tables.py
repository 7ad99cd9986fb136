"""The paper's result tables from ``{method: {split: metrics}}`` (see :mod:`ntdm.evaluation.metrics`).

- :func:`occlusion_table`: Table 1 — Acc@pi/6 and Acc@pi/18 over L0-L3, amodal IoU, top-1
  classification accuracy (percent), and the images per cell.
- :func:`nuisance_table`: Table 2 — the OOD-CV nuisances (shape, pose, texture, context,
  weather) and their mean, one block per metric (the paper's pose and amodal IoU, and top-1
  classification, which the paper's Table 2 leaves out but every method here reports).
- :func:`ablation_table`: Table 3 — one row per setup: Acc@pi/6, Acc@pi/18, seg IoU.
- :func:`paired_table`: Table 3's rows as paired differences to the reference method per split.

Every number is printed as ``value [lo, hi]``, its 95 % interval; a count cell reads ``n`` or
``n (k failed, m missing)`` where the method failed on k of the n images and left no result for
m of them (both count as wrong), and names the optimiser steps skipped for NaN/inf gradients
where there were any. A method scored with ``--allow-partial`` reads ``n (partial: m without
result not scored)``, and the table says so under it.
A method without a number for a cell (no such output, or no images) shows ``✗``.
"""
from __future__ import annotations

import os
from pathlib import Path

from ntdm.evaluation.intervals import N_RESAMPLES
from ntdm.evaluation.metrics import SPLITS_NUISANCE, SPLITS_OCCLUSION
from ntdm.io import write_json, write_text

MISSING = "✗"
BLOCKS = (("acc_pi6", "Pose Acc π/6"), ("acc_pi18", "Pose Acc π/18"), ("amodal_iou", "Amodal IoU"),
          ("cls_acc", "Cls Acc"))
INTERVALS_NOTE = ("95 % intervals in brackets: Wilson for the accuracies, a bootstrap over the images "
                  f"({N_RESAMPLES} resamples, seeded) for the IoU and the median error. n: images per cell, every "
                  "image the run covers; \"k failed\": images whose inference failed, \"m missing\": images without "
                  "a result, both counted as wrong (pose error π, misclassified, IoU 0).")
PARTIAL_NOTE = ("Partial: {methods} scored on the images with results only (--allow-partial); the images without "
                "one are left out of those numbers, not counted as wrong.")


def _value(metrics: dict | None, key: str, scale: float = 100.0, digits: int = 1) -> str:
    """``value [lo, hi]`` of ``metrics[key]`` and ``metrics[key + "_ci"]``, times ``scale``."""
    value = None if metrics is None else metrics.get(key)
    if value is None:
        return MISSING
    text = f"{scale * value:.{digits}f}"
    ci = metrics.get(f"{key}_ci")
    if ci is not None:
        text += f" [{scale * ci[0]:.{digits}f}, {scale * ci[1]:.{digits}f}]"
    return text


def _count(metrics: dict | None) -> str:
    """``n``, with ``(k failed, m missing, s skipped steps)`` where there are any; ``(partial: m
    without result not scored, ...)`` for a partial evaluation."""
    if metrics is None:
        return "0"
    notes = []
    if metrics.get("partial"):
        unscored = metrics.get("n_missing") or 0
        notes.append(f"partial: {unscored} without result not scored" if unscored else "partial")
    if metrics.get("n_failed"):
        notes.append(f"{metrics['n_failed']} failed")
    if metrics.get("n_missing") and not metrics.get("partial"):
        notes.append(f"{metrics['n_missing']} missing")
    if metrics.get("skipped_steps"):
        notes.append(f"{metrics['skipped_steps']} NaN steps skipped")
    return str(metrics.get("n", 0)) + (f" ({', '.join(notes)})" if notes else "")


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _present(metrics: dict, splits: tuple[str, ...]) -> list[str]:
    seen = {s for per_split in metrics.values() for s in per_split}
    return [s for s in splits if s in seen]


def _notes(metrics: dict) -> str:
    """The notes under a table: the intervals and counts, and which methods are partial."""
    partial = [method for method, per_split in metrics.items() if any(m.get("partial") for m in per_split.values())]
    return INTERVALS_NOTE + (" " + PARTIAL_NOTE.format(methods=", ".join(partial)) if partial else "")


def occlusion_table(metrics: dict[str, dict[str, dict]], splits: tuple[str, ...] = SPLITS_OCCLUSION) -> str:
    """Markdown of Table 1 over the occlusion levels present in ``metrics``, then the images per cell."""
    levels = _present(metrics, splits)
    head = ["Method"] + [f"{title} {lv}" for _, title in BLOCKS for lv in levels] + [f"n {lv}" for lv in levels]
    lines = [_row(head), _row(["---"] * len(head))]
    for method, per_split in metrics.items():
        lines.append(_row([method] + [_value(per_split.get(lv), key) for key, _ in BLOCKS for lv in levels]
                          + [_count(per_split.get(lv)) for lv in levels]))
    return "\n".join(lines) + f"\n\nNumbers in percent. {_notes(metrics)}\n"


def nuisance_table(metrics: dict[str, dict[str, dict]], splits: tuple[str, ...] = SPLITS_NUISANCE) -> str:
    """Markdown of Table 2: one block per metric, a column per nuisance and their mean (no
    interval: a mean of proportions over different images), then the images per cell."""
    present = _present(metrics, splits)
    if not present:
        return ""
    out = []
    for key, title in BLOCKS:
        head = [title] + present + ["mean"]
        lines = [_row(head), _row(["---"] * len(head))]
        for method, per_split in metrics.items():
            vals = [per_split.get(s, {}).get(key) for s in present]
            mean = None if any(v is None for v in vals) else sum(vals) / len(vals)
            lines.append(_row([method] + [_value(per_split.get(s), key) for s in present] + [_value({"m": mean}, "m")]))
        out.append("\n".join(lines))
    head = ["n"] + present
    out.append("\n".join([_row(head), _row(["---"] * len(head))]
                         + [_row([method] + [_count(per_split.get(s)) for s in present])
                            for method, per_split in metrics.items()]))
    return "\n\n".join(out) + f"\n\nNumbers in percent. {_notes(metrics)}\n"


def ablation_table(metrics: dict[str, dict[str, dict]], split: str = "L0") -> str:
    """Markdown of Table 3: a row per setup (method key), the metrics on ``split``."""
    head = ["Setup", "Pose π/6", "Pose π/18", "Seg IoU", "Cls Acc", "median °", "s / image", "n"]
    lines = [_row(head), _row(["---"] * len(head))]
    for method, per_split in metrics.items():
        m = per_split.get(split)
        sec = MISSING if m is None or m.get("s_per_image") is None else f"{m['s_per_image']:.2f}"
        lines.append(_row([method, _value(m, "acc_pi6"), _value(m, "acc_pi18"), _value(m, "amodal_iou"),
                           _value(m, "cls_acc"), _value(m, "median_deg", scale=1.0), sec, _count(m)]))
    return "\n".join(lines) + (f"\n\nSplit {split}; numbers in percent except the median error (degrees) and the "
                               f"median wall time per image (seconds). {_notes(metrics)}\n")


def _difference(d: dict | None) -> str:
    """``+diff [lo, hi]`` in percent points, with ``(better/worse, p=...)`` for the accuracies."""
    if d is None:
        return MISSING
    text = f"{100 * d['diff']:+.1f} [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}]"
    if "better" in d:
        p = d["p_mcnemar"]
        text += f" ({d['better']}/{d['worse']}, p={'<0.001' if p < 0.001 else f'{p:.3f}'})"
    return text


def paired_table(metrics: dict[str, dict[str, dict]],
                 splits: tuple[str, ...] = SPLITS_OCCLUSION + SPLITS_NUISANCE) -> str:
    """Markdown of the paired differences (``metrics[method][split]["paired"]``, see
    ntdm.evaluation.run.evaluate_runs): one block per metric, a row per method, a column per
    split; "" when no method has any."""
    present = [s for s in _present(metrics, splits)
               if any("paired" in per_split.get(s, {}) for per_split in metrics.values())]
    if not present:
        return ""
    reference = next(per_split[s]["paired"]["reference"] for per_split in metrics.values() for s in present
                     if "paired" in per_split.get(s, {}))
    out = []
    for key, title in BLOCKS:
        rows = [(method, [per_split.get(s, {}).get("paired", {}).get(key) for s in present])
                for method, per_split in metrics.items()]
        rows = [(method, cells) for method, cells in rows if any(c is not None for c in cells)]
        if not rows:
            continue
        head = [f"{title}: {reference} − row"] + present
        out.append("\n".join([_row(head), _row(["---"] * len(head))]
                             + [_row([method] + [_difference(c) for c in cells]) for method, cells in rows]))
    note = (f"Differences in percent points, {reference} minus the row, on the images both scored (a failed "
            "image counts as wrong for the method that failed); 95 % paired bootstrap interval (images resampled, "
            f"both methods' scores of an image together; {N_RESAMPLES} resamples, seeded); for the accuracies "
            "(a/b, p=...): a images only the reference gets right, b only the row, p the exact two-sided McNemar "
            "test on them.")
    return "\n\n".join(out) + f"\n\n{note}\n"


def write_metrics(out_dir: str | os.PathLike, metrics: dict[str, dict[str, dict]], settings: dict,
                  per_category: dict | None = None) -> dict[str, Path]:
    """Write ``metrics.json`` (``{METHOD: {SPLIT: {...}}}``), ``tables.md`` (Tables 1-3 and the
    paired differences where ``metrics`` has them), ``settings.json`` (and
    ``metrics_per_category.json``) into ``out_dir``; returns the paths by name."""
    out = Path(out_dir)
    md = ["# Results", "", "## Occlusion (Table 1 layout)", "", occlusion_table(metrics)]
    nuis = nuisance_table(metrics)
    if nuis:
        md += ["## OOD nuisances (Table 2 layout)", "", nuis]
    if len(metrics) > 1:
        md += ["## Methods and ablations side by side (Table 3 layout, L0)", "", ablation_table(metrics, "L0")]
    paired = paired_table(metrics)
    if paired:
        md += ["## Paired differences on the same images (Table 3 rows, per split)", "", paired]
    paths = {
        "metrics": write_json(out / "metrics.json", metrics),
        "tables": write_text(out / "tables.md", "\n".join(md)),
        "settings": write_json(out / "settings.json", settings),
    }
    if per_category is not None:
        paths["per_category"] = write_json(out / "metrics_per_category.json", per_category)
    return paths
