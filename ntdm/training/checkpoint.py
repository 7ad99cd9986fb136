"""A run folder's checkpoint and stage record: save / load ``checkpoint.pt`` and the resume rule.

``checkpoint.pt`` is a trainer's whole state as a dict (``Trainer.state_dict``: model, optimiser,
schedule, counters and its log under ``"log"``), written atomically with ``log.jsonl`` beside it;
this module reads and writes that dict, and knows nothing of the trainer.
Whether a folder may be resumed is decided before by its ntdm.fingerprint stage record
(:func:`train_stage`): the same settings (more ``epochs`` may be asked), inputs and code.
"""
from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import torch

from ntdm.fingerprint import Stage, digest, files_digest, folder_identity
from ntdm.io import atomic_write, write_text
from ntdm.training.artifacts import MODEL_FILE, load_trained
from ntdm.training.config import TrainConfig
from ntdm.training.metrics import METRICS_FILE

CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "log.jsonl"


def save_checkpoint(out: Path, state: dict) -> None:
    """``out/checkpoint.pt`` (``state``, a trainer's state dict) and ``out/log.jsonl`` (one line
    per entry of ``state["log"]``), each written atomically."""
    atomic_write(out / CHECKPOINT_FILE, lambda tmp: torch.save(state, tmp))
    write_text(out / LOG_FILE, "".join(json.dumps(e) + "\n" for e in state["log"]))


def load_checkpoint(out: Path, map_location: torch.device | str = "cpu") -> dict | None:
    """The state dict in ``out/checkpoint.pt``, its tensors on ``map_location``; None when there
    is none. Whether it may be resumed (settings, inputs and code) the run's stage record has
    decided before (ntdm.fingerprint)."""
    path = out / CHECKPOINT_FILE
    if not path.is_file():
        return None
    try:  # a damaged checkpoint (atomic writes never leave a half-written one) is named, not unpickled raw
        return torch.load(path, map_location=map_location, weights_only=False)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError) as err:
        raise ValueError(f"{path}: not a readable training checkpoint (truncated or corrupt: "
                         f"{str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__}); "
                         f"delete it to train afresh") from None


def _dataset_identity(ds) -> str:
    """Content identity of a data set: the identity of its folder and the items it lists for a
    Pascal3DDataset (ntdm.fingerprint.folder_identity), the items themselves for a sequence of
    item dicts."""
    if hasattr(ds, "root") and hasattr(ds, "items"):
        return digest([folder_identity(ds.root), ds.split, ds.subset, ds.items])
    return digest([ds[i] for i in range(len(ds))])


def train_stage(out: Path, config: TrainConfig, categories: list[str], train_set, val_set, shape_models: dict,
                device: torch.device) -> Stage:
    """The ntdm.fingerprint stage of a training run: every setting but ``checkpoint_every`` (a
    resumed run is the uninterrupted one) and ``max_fault_fraction`` (whether the run stops, not
    what it computes), ``epochs`` growable, the device type; inputs: both splits, the shape
    models and a weights file."""
    settings = {k: v for k, v in dataclasses.asdict(config).items() if k not in ("checkpoint_every", "max_fault_fraction")}
    inputs = {"train images": _dataset_identity(train_set), "val images": _dataset_identity(val_set),
              "shapes": digest({c: shape_models[c] for c in categories})}
    if isinstance(config.pretrained, str):  # a path: its content counts, not its name
        settings["pretrained"] = "weights file"
        inputs["weights"] = files_digest([config.pretrained])
    settings.update(categories=list(categories), device=device.type)
    return Stage(out, "train", settings, inputs, growable=("epochs",),
                 owned=(MODEL_FILE, METRICS_FILE, LOG_FILE, CHECKPOINT_FILE))


def finished_metrics(out: Path) -> dict | None:
    """metrics.json of a finished run if it and model.pt read back, else None (then the run is
    resumed from its checkpoint, which writes them again)."""
    try:
        metrics = json.loads((out / METRICS_FILE).read_text())
        load_trained(out)
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return metrics if isinstance(metrics, dict) else None
