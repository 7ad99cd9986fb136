"""A whole training run, :func:`train`: data and shape models in, a run folder out.

The order: the process group (ntdm.training.distributed), the stage rule (ntdm.fingerprint via
ntdm.training.checkpoint: resume, keep a finished run, or stop), the trainer and its checkpoint,
the cached views (ntdm.training.views), the E-step start and the epochs
(ntdm.training.trainer), then ``model.pt`` (ntdm.training.artifacts) and ``metrics.json``
(ntdm.training.metrics) from rank 0.
"""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

from ntdm.determinism import deterministic
from ntdm.device import resolve_device
from ntdm.features.backbone import STRIDE
from ntdm.io import write_json
from ntdm.training.artifacts import save_trained
from ntdm.training.checkpoint import finished_metrics, load_checkpoint, train_stage
from ntdm.training.config import TrainConfig
from ntdm.training.distributed import Distributed, process_group
from ntdm.training.metrics import METRICS_FILE, evaluate_correspondence, run_metrics
from ntdm.training.trainer import Trainer, initial_textures, run_epochs
from ntdm.training.views import prepare_views


def _categories(train_set, shapes: dict, requested: list[str] | None) -> list[str]:
    cats = sorted({train_set[i]["category"] for i in range(len(train_set))}) if requested is None else list(requested)
    missing = [c for c in cats if c not in shapes]
    if missing:
        raise ValueError(f"shapes: no deformable mesh for categories {missing}; the shape models cover {sorted(shapes)}")
    return cats


@deterministic()
def train(data: str | os.PathLike, shapes: str | os.PathLike, out: str | os.PathLike, config: TrainConfig,
          categories: list[str] | None = None, progress: bool = True, device: str | None = None,
          train_set=None, val_set=None, shape_models: dict | None = None, overwrite: bool = False) -> dict:
    """Train on ``data`` (NeMo layout, split "train"; "val" is held out for the metrics) with the
    shape models under ``shapes``; write ``out/model.pt``, ``out/metrics.json``, ``out/log.jsonl``
    and periodic ``out/checkpoint.pt``. Returns the metrics.

    Resuming follows ntdm.fingerprint (:func:`~ntdm.training.checkpoint.train_stage`): a run
    folder of the same settings (more ``epochs`` may be asked), inputs and code resumes from its
    checkpoint, or is returned as it is when it had finished; anything else raises
    StaleOutputError; ``overwrite`` deletes the run's files first.

    ``train_set``/``val_set``/``shape_models`` may be passed instead of being read from ``data`` /
    ``shapes`` (sequences of items in the ntdm.data format and a {category: DeformableMesh}).
    Under ``torchrun`` the process group is started here (gloo on CPU, nccl on CUDA) and
    destroyed on return.
    """
    with process_group(resolve_device(device)) as dev:
        return _train(data, shapes, out, config, categories, progress, dev, train_set, val_set, shape_models,
                      overwrite)


def _train(data, shapes, out, config: TrainConfig, categories, progress: bool, dev, train_set,
           val_set, shape_models, overwrite: bool) -> dict:
    """:func:`train` on the device ``dev`` (a torch.device), inside its process group."""
    if train_set is None or val_set is None:
        from ntdm.data import Pascal3DDataset

        train_set = train_set if train_set is not None else Pascal3DDataset(data, split="train", categories=categories)
        val_set = val_set if val_set is not None else Pascal3DDataset(data, split="val", categories=categories)
    if shape_models is None:
        from ntdm.geometry import load_shape_models

        shape_models = load_shape_models(shapes)
    if len(train_set) == 0:
        raise ValueError(f"{data}: the train split has no images")
    out = Path(out)
    cats = _categories(train_set, shape_models, categories)
    ddp = Distributed()
    if config.batch_size < ddp.world:
        raise ValueError(f"batch_size {config.batch_size} is smaller than the {ddp.world} processes")
    main = ddp.rank == 0
    stage = train_stage(out, config, cats, train_set, val_set, shape_models, dev)
    finished = None
    if main:  # one process applies the rule (and deletes on overwrite) before any reads the checkpoint
        before = stage.begin(overwrite)
        if before is not None and before["status"] == "complete" and before["settings"] == stage.settings:
            finished = finished_metrics(out)
    if ddp.all_gather(finished is not None)[0]:
        if main:
            stage.complete()
        return finished or {}
    trainer = Trainer(config, cats, dev)
    state = load_checkpoint(out, trainer.device)
    resumed = state is not None
    if resumed:
        trainer.load_state_dict(state)
    ddp.barrier()

    t0 = time.perf_counter()
    views = prepare_views(train_set, shape_models, config.renderer, config, progress and main, device=dev)
    prepare_seconds = time.perf_counter() - t0
    cat_index = {c: k for k, c in enumerate(cats)}
    item_cat = [cat_index.get(train_set[i]["category"], -1) for i in range(len(train_set))]
    usable = [i for i, k in enumerate(item_cat) if k >= 0]

    if not trainer.textures_estimated:
        initial_textures(trainer, train_set, views, item_cat, usable, progress and main)
    run_epochs(trainer, out, train_set, views, item_cat, usable, progress)

    metrics: dict = {}
    if main:
        save_trained(out, trainer.backbone, trainer.textures.as_dict(), trainer.background.bank,
                     config.view_temperature, STRIDE, dataclasses.asdict(config))
        # Held-out pixels are those of the stride-8 feature map, the resolution inference works at.
        # The metric reads no flip channels: no G-buffers at the flipped poses for these views.
        val_views = prepare_views(val_set, shape_models, config.renderer, config, progress, stride=STRIDE, device=dev,
                                  flips=False)
        corr = evaluate_correspondence(trainer.backbone, trainer.textures, val_set, val_views, config.tau, dev)
        metrics = run_metrics(trainer, corr, config, train_images=len(usable), val_images=len(val_set),
                              processes=ddp.world, gbuffer_seconds=prepare_seconds, resumed=resumed)
        write_json(out / METRICS_FILE, metrics)
        stage.complete()
    ddp.barrier()
    return metrics
