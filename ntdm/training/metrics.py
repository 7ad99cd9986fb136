"""What a training run reports: held-out correspondence accuracy and the run's ``metrics.json``.

``correspondence_acc``: held-out object pixels whose best-matching texel of their category
under the true view lies within tau of the true uv (ntdm.training.correspondence);
``chance_acc`` the same for a uniformly random texel, computed exactly; then throughput,
timings and losses of the run (:func:`run_metrics`).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ntdm.training.config import TrainConfig
from ntdm.training.correspondence import correspondence_hits
from ntdm.training.faults import fault_report
from ntdm.training.textures import NeuralTextures
from ntdm.training.views import View

METRICS_FILE = "metrics.json"


@torch.no_grad()
def evaluate_correspondence(backbone: nn.Module, textures: NeuralTextures, dataset, views: list[View], tau: float,
                            device: torch.device | str = "cpu") -> dict:
    """Correspondence accuracy and chance over the on-object pixels of ``dataset`` (see
    ntdm.training.correspondence), overall and per category."""
    backbone.eval()
    per_cat: dict[str, list[Tensor]] = {}
    for i, v in enumerate(views):
        item = dataset[i]
        if item["category"] not in textures.categories:
            continue
        f = backbone(item["image"][None].to(device))[0][:, : v.hit.shape[0], : v.hit.shape[1]]
        ok, chance = correspondence_hits(f, v.uv.to(f), v.hit.to(device), v.alpha.to(f),
                                         textures.texture(item["category"]), tau)
        acc = per_cat.setdefault(item["category"], [[], []])
        acc[0].append(ok.float())
        acc[1].append(chance)
    out = {"per_category": {}}
    all_ok, all_chance = [], []
    for c, (ok, chance) in sorted(per_cat.items()):
        ok, chance = torch.cat(ok), torch.cat(chance)
        all_ok.append(ok)
        all_chance.append(chance)
        out["per_category"][c] = {"correspondence_acc": float(ok.mean()) if ok.numel() else math.nan,
                                  "chance_acc": float(chance.mean()) if chance.numel() else math.nan,
                                  "pixels": int(ok.numel())}
    ok = torch.cat(all_ok) if all_ok else torch.zeros(0, device=device)
    chance = torch.cat(all_chance) if all_chance else torch.zeros(0, device=device)
    out.update(correspondence_acc=float(ok.mean()) if ok.numel() else math.nan,
               chance_acc=float(chance.mean()) if chance.numel() else math.nan, pixels=int(ok.numel()))
    return out


def run_metrics(trainer, corr: dict, config: TrainConfig, train_images: int, val_images: int, processes: int,
                gbuffer_seconds: float, resumed: bool) -> dict:
    """The content of ``metrics.json``: ``corr`` from :func:`evaluate_correspondence` and the
    counters and log of ``trainer`` (a :class:`~ntdm.training.trainer.Trainer`); seconds are
    wall-clock, ``images_per_cpu_s`` counts this process's CPU time."""
    epoch_loss: dict[int, list[float]] = {}
    for e in trainer.log:
        epoch_loss.setdefault(e["epoch"], []).append(e["loss"])
    return {
        "correspondence_acc": corr["correspondence_acc"],
        "chance_acc": corr["chance_acc"],
        "images_per_s": trainer.images_seen / trainer.train_seconds if trainer.train_seconds > 0 else math.nan,
        # CPU time of this (rank-0) process: under DDP, images of all processes per one's CPU time.
        "images_per_cpu_s": trainer.images_seen / trainer.train_cpu_seconds if trainer.train_cpu_seconds > 0 else math.nan,
        "heldout_pixels": corr["pixels"],
        "per_category": corr["per_category"],
        "tau": config.tau,
        "backbone": config.backbone,
        "renderer": config.renderer,
        "train_images": train_images,
        "val_images": val_images,
        "epochs": trainer.epoch,
        "steps": trainer.global_step,
        "processes": processes,
        "train_seconds": trainer.train_seconds,
        "gbuffer_seconds": gbuffer_seconds,
        "final_loss": trainer.log[-1]["loss"] if trainer.log else math.nan,
        "faults": fault_report(trainer.faults, trainer.images_seen),
        "epoch_loss": {str(k): sum(v) / len(v) for k, v in sorted(epoch_loss.items())},
        "resumed": resumed,
    }
