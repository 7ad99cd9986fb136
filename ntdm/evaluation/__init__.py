"""Evaluation of inference results: metrics, the paper's tables, plots.

The path of data: per-image predictions (ntdm.inference outputs) + ground truth (ntdm.data)
-> :mod:`metrics` (pose error, accuracies, IoU, classification; a failed image counts as wrong;
95 % intervals from :mod:`intervals`; paired differences between methods) -> :mod:`tables`
(Markdown and ``metrics.json`` in the layout of the paper's Tables 1-3) -> :mod:`plots`; and
:mod:`compare`: whether two runs predict the same (``ntdm compare-runs``).
"""
from ntdm.evaluation.compare import agreement_table, compare_runs
from ntdm.evaluation.metrics import (
    SPLITS_NUISANCE,
    SPLITS_OCCLUSION,
    ImageScore,
    mask_iou,
    paired_by_split,
    pose_errors,
    summarize,
    summarize_by_category,
    summarize_by_split,
)
from ntdm.evaluation.tables import ablation_table, nuisance_table, occlusion_table, paired_table, write_metrics

__all__ = [
    "ImageScore",
    "SPLITS_NUISANCE",
    "SPLITS_OCCLUSION",
    "ablation_table",
    "agreement_table",
    "compare_runs",
    "mask_iou",
    "nuisance_table",
    "occlusion_table",
    "paired_by_split",
    "paired_table",
    "pose_errors",
    "summarize",
    "summarize_by_category",
    "summarize_by_split",
    "write_metrics",
]
