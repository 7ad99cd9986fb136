"""Per-sample fallbacks of training, counted: a sample is one image at one step.

Two things can make a step train an image other than as configured, and each is counted where
it happens (:meth:`ntdm.training.trainer.Trainer.forward`):

=================== ==================================================================================
kind                what happened, and what the step did instead
=================== ==================================================================================
occluder_failed     ``TrainConfig.occlusion`` drew occluders for the image, but they could not cover a
                    fraction of its silhouette inside ``occlusion_band`` (ntdm.data.occluders.occlude
                    raised RuntimeError: an object too small or too thin); trained unoccluded
no_visible_texels   no texel of the image's object is visible at the fragment stride (a tiny or wholly
                    occluded object): no positive, no loss term, no texture update from it
=================== ==================================================================================

The counts are summed over the processes of a ``torchrun`` run, so every process holds the same
numbers. Each step's counts are in its line of ``log.jsonl`` (``faults``), the run's totals in
``metrics.json`` (``faults``: per kind, ``samples`` and ``fraction``, the faults per sample). After
every epoch the run stops with :class:`TrainingFaultError` when ``fraction`` exceeds
``TrainConfig.max_fault_fraction`` (default 0.1; ``ntdm train --max-fault-fraction``): a run
whose augmentation or views fail that often trains on something else than it says.
"""
from __future__ import annotations

FAULT_KINDS = ("occluder_failed", "no_visible_texels")


class TrainingFaultError(RuntimeError):
    """More of a run's samples fell back (:data:`FAULT_KINDS`) than ``TrainConfig.max_fault_fraction`` allows."""


def no_faults() -> dict[str, int]:
    """A zero count of every kind."""
    return dict.fromkeys(FAULT_KINDS, 0)


def fault_fraction(faults: dict[str, int], samples: int) -> float:
    """Faults per sample (0 before the first sample); a sample with two faults counts twice."""
    return sum(faults.values()) / samples if samples else 0.0


def fault_report(faults: dict[str, int], samples: int) -> dict:
    """What ``metrics.json`` says of a run's faults: the count per kind, ``samples`` and ``fraction``."""
    return {**faults, "samples": samples, "fraction": fault_fraction(faults, samples)}


def check_faults(faults: dict[str, int], samples: int, max_fraction: float) -> None:
    """Raise :class:`TrainingFaultError` when the faults per sample exceed ``max_fraction``."""
    fraction = fault_fraction(faults, samples)
    if fraction > max_fraction:
        counts = ", ".join(f"{kind} {n}" for kind, n in faults.items() if n)
        raise TrainingFaultError(
            f"training: {fraction:.1%} of the {samples} samples so far fell back ({counts}), more than "
            f"max_fault_fraction {max_fraction:g} allows (ntdm.training.faults says what each kind means); fix the "
            "data or the occlusion band, or raise --max-fault-fraction to go on (the run resumes from its checkpoint)")
