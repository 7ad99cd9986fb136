"""Training the feature extractor and the neural textures (paper Sec. 3.3).

``from ntdm.training import TrainConfig, train, save_trained, load_trained, TrainedModel``.
The path of the data: image -> ntdm.features backbone -> ntdm.image_to_surface (uv fragment from
the renderer's G-buffer, ntdm.training.views) -> ntdm.training.loss against ntdm.training.textures,
ntdm.training.background -> momentum updates (ntdm.training.trainer: one step, the epoch loop).
ntdm.training.run's :func:`train` runs it: settings from ntdm.training.config, several processes
by ntdm.training.distributed, checkpoints and resume by ntdm.training.checkpoint, metrics.json by
ntdm.training.metrics; ntdm.training.artifacts writes what inference reads.
"""
from ntdm.training.artifacts import FORMAT_VERSION, TrainedModel, load_trained, save_trained
from ntdm.training.config import FAST, TrainConfig
from ntdm.training.run import train
from ntdm.training.trainer import Trainer

__all__ = ["FAST", "FORMAT_VERSION", "TrainConfig", "TrainedModel", "Trainer", "load_trained", "save_trained", "train"]
