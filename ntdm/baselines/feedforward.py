"""Res-Pose and Res-Class: an ImageNet classifier (ntdm.features.backbone.make_classifier: the
trunk, its global average pool) with its last linear layer replaced by task heads.

Pose is classification over bins (as the paper's Res50-Pose, following NeMo/StarMap's baseline):
azimuth in ``n_azimuth`` bins over [0, 2 pi), elevation and theta in bins over [-pi/2, pi/2]; the
prediction is the centre of the arg-max bin of each head and the loss the sum of the three cross
entropies. The classifier has one head over the categories. ``task="pose+class"`` puts both on
one backbone (loss: the sum of all four cross entropies), a cheaper stand-in for the two
separate networks where training time is short (the demo on a CPU). All train with Adam on the
"train" split for the given number of epochs; the checkpoint is ``run_dir/baseline.pt`` with a
``format_version``.

The trunk is the classifier's, not NTDM's feature extractor: NTDM's stride-8 upsampling stages
and unit ``feature_dim`` features serve dense correspondences, and a global average over them
left the demo's joint baseline at chance on pose (``docs/decisions/019-joint-baseline-recipe.md``).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ntdm.determinism import deterministic
from ntdm.io import atomic_write, to_list, to_numpy
from ntdm.settings import POSITIVE_INT, Settings, setting

_AUGMENT_STREAM = 0xBA5E  # separates the augmentation draws from every other seeded generator
FORMAT_VERSION = 2  # 2: the classifier trunk (1: NTDM's feature extractor, averaged)
TASKS = ("pose", "class", "pose+class")


@dataclass(frozen=True)
class AngleBins(Settings):
    """The pose heads' classes: bins of azimuth over [0, 2 pi), elevation and in-plane angle over
    [-pi/2, pi/2]."""

    n_azimuth: int = setting(24, POSITIVE_INT)
    n_elevation: int = setting(12, POSITIVE_INT)
    n_theta: int = setting(12, POSITIVE_INT)

    @staticmethod
    def _index(x: Tensor, lo: float, hi: float, n: int) -> Tensor:
        return ((x - lo) / (hi - lo) * n).floor().long().clamp(0, n - 1)

    @staticmethod
    def _centre(i: Tensor, lo: float, hi: float, n: int) -> Tensor:
        return lo + (i.float() + 0.5) * (hi - lo) / n

    def encode(self, a: Tensor, e: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Angles [N] (radians) -> bin indices [N] of each head."""
        return (self._index(torch.remainder(a, 2 * math.pi), 0.0, 2 * math.pi, self.n_azimuth),
                self._index(e, -math.pi / 2, math.pi / 2, self.n_elevation),
                self._index(torch.remainder(t + math.pi, 2 * math.pi) - math.pi, -math.pi / 2, math.pi / 2, self.n_theta))

    def decode(self, ia: Tensor, ie: Tensor, it: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Bin indices -> bin-centre angles."""
        return (self._centre(ia, 0.0, 2 * math.pi, self.n_azimuth),
                self._centre(ie, -math.pi / 2, math.pi / 2, self.n_elevation),
                self._centre(it, -math.pi / 2, math.pi / 2, self.n_theta))


class FeedForward(nn.Module):
    """Classifier trunk -> pooled features -> heads. ``task``: "pose", "class" or "pose+class"."""

    def __init__(self, task: str, categories: list[str], backbone: str = "effnet_lite0",
                 bins: AngleBins = AngleBins(), pretrained: bool | str = True):
        super().__init__()
        from ntdm.features.backbone import make_classifier

        if task not in TASKS:
            raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
        self.task, self.categories, self.bins = task, list(categories), bins
        self.config = {"task": task, "categories": self.categories, "backbone": backbone, "bins": asdict(bins)}
        self.backbone = make_classifier(backbone, pretrained=pretrained)
        sizes = ((bins.n_azimuth, bins.n_elevation, bins.n_theta) if self.does_pose else ()) + (
            (len(self.categories),) if self.does_class else ())
        self.heads = nn.ModuleList([nn.Linear(self.backbone.out_dim, n) for n in sizes])

    @property
    def does_pose(self) -> bool:
        return "pose" in self.task.split("+")

    @property
    def does_class(self) -> bool:
        return "class" in self.task.split("+")

    def forward(self, image: Tensor) -> list[Tensor]:
        """image [N, 3, H, W] in [0, 1] -> logits of every head."""
        h = self.backbone(image)
        return [head(h) for head in self.heads]

    def loss(self, batch: dict) -> Tensor:
        logits = self(batch["image"])
        targets = ()
        if self.does_pose:
            targets += self.bins.encode(batch["azimuth"], batch["elevation"], batch["theta"])
        if self.does_class:
            targets += (torch.tensor([self.categories.index(c) for c in batch["category"]], device=logits[-1].device),)
        return sum(F.cross_entropy(lg, tg) for lg, tg in zip(logits, targets))

    @torch.no_grad()
    def predict(self, image: Tensor) -> dict:
        logits = self(image)
        out = {}
        if self.does_pose:
            a, e, t = self.bins.decode(*(lg.argmax(-1) for lg in logits[:3]))
            out.update(azimuth=a, elevation=e, theta=t)
        if self.does_class:
            out["category"] = [self.categories[i] for i in to_list(logits[-1].argmax(-1))]
        return out


@deterministic()
def train_feedforward(data_root: str | os.PathLike, out_dir: str | os.PathLike, task: str, epochs: int = 6,
                      batch_size: int = 8, lr: float = 1e-3, categories: list[str] | None = None, seed: int = 0,
                      progress: bool = True, overwrite: bool = False, occlusion: float = 0.0,
                      occlusion_band: tuple[float, float] = (0.1, 0.4), photometric: float = 0.0) -> FeedForward:
    """Train a baseline on ``data_root``'s train split (all categories jointly); saves
    ``out_dir/baseline.pt``. A baseline of the same settings, training images and code is
    loaded instead of retrained (ntdm.fingerprint); one of others raises StaleOutputError, and
    ``overwrite`` retrains.

    ``occlusion`` / ``occlusion_band`` and ``photometric``: the augmentations NTDM's training has
    (ntdm.training.occlusion, ntdm.training.photometric), as probabilities per image and step, so
    that the baseline can be tuned with the same levers; 0 trains on the images as they are."""
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    from ntdm.data import Pascal3DDataset, collate
    from ntdm.fingerprint import Stage, digest, folder_identity

    path = Path(out_dir) / "baseline.pt"
    ds = Pascal3DDataset(data_root, split="train", categories=categories, subset="L0")
    stage = Stage(Path(out_dir), "baseline", {"format_version": FORMAT_VERSION, "task": task, "epochs": epochs,
                                              "batch_size": batch_size, "lr": lr, "categories": categories,
                                              "seed": seed, "occlusion": occlusion,
                                              "occlusion_band": list(occlusion_band), "photometric": photometric},
                  inputs={"train images": digest([folder_identity(data_root), ds.items])}, owned=("baseline.pt",))
    before = stage.begin(overwrite)
    if before is not None and before["status"] == "complete" and path.is_file():
        model = load_feedforward(out_dir)
        stage.complete()
        return model
    torch.manual_seed(seed)
    model = FeedForward(task, ds.categories)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    loader = DataLoader(ds, batch_size=batch_size, shuffle=True, collate_fn=collate,
                        generator=torch.Generator().manual_seed(seed))
    t0 = time.perf_counter()
    model.train()
    for epoch in tqdm(range(epochs), desc=f"baseline {task}", disable=not progress):
        for step, batch in enumerate(loader):
            if occlusion > 0 or photometric > 0:
                batch = dict(batch, image=augment_images(batch, occlusion, occlusion_band, photometric,
                                                          [seed, epoch, step]))
            opt.zero_grad(set_to_none=True)
            model.loss(batch).backward()
            opt.step()
    recalibrate_batch_norm(model, loader)
    model.eval()
    payload = {"format_version": FORMAT_VERSION, "config": model.config, "state_dict": model.state_dict(),
               "train_s": time.perf_counter() - t0, "epochs": epochs, "seed": seed}
    atomic_write(path, lambda tmp: torch.save(payload, tmp))
    stage.complete()
    return model


def augment_images(batch: dict, occlusion: float, band: tuple[float, float], photometric: float,
                   key: list[int]) -> Tensor:
    """The batch's images [B, 3, H, W], each occluded with probability ``occlusion`` (training
    occluders over its amodal mask, covering a fraction in ``band``) and then passed through a random
    camera with probability ``photometric``; every draw seeded by ``key`` and the image's place."""
    from ntdm.data.occluders import occlude
    from ntdm.training.occlusion import training_patch
    from ntdm.training.photometric import random_camera

    masks = batch.get("amodal_mask")
    out = []
    for k, image in enumerate(batch["image"]):
        rng = np.random.default_rng(key + [k, _AUGMENT_STREAM])
        pixels = (to_numpy(image.permute(1, 2, 0)) * 255.0).round().clip(0, 255).astype(np.uint8)
        if masks is not None and masks[k] is not None and rng.random() < occlusion:
            try:
                pixels = occlude(pixels, to_numpy(masks[k]).astype(bool), band, rng, patch=training_patch)[0]
            except RuntimeError:  # an object too small or thin for the band: left unoccluded
                pass
        if rng.random() < photometric:
            pixels = random_camera(pixels, rng)
        out.append(torch.from_numpy(np.ascontiguousarray(pixels.transpose(2, 0, 1))).float() / 255.0)
    return torch.stack(out)


@torch.no_grad()
def recalibrate_batch_norm(model: nn.Module, loader) -> None:
    """Replace every batch norm's running statistics by their average over one pass of
    ``loader`` (batches with an ``"image"``) at the trained weights ("precise BN").

    EfficientNet-Lite's batch norms keep running statistics with momentum 0.01, a memory of
    about a hundred steps: at the end of a short fine-tuning they describe earlier weights and
    the ImageNet images, so eval mode (running statistics) disagrees with train mode (batch
    statistics) and a head that separates the training images in train mode can fail on the
    same images in eval mode. The pass runs in train mode without gradients; each module's
    momentum is restored afterwards.
    """
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    momenta = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # a cumulative average over the pass
    was_training = model.training
    model.train()
    try:
        for batch in loader:
            model(batch["image"])
    finally:
        for m, mom in zip(bns, momenta):
            m.momentum = mom
        model.train(was_training)


def load_feedforward(run_dir: str | os.PathLike) -> FeedForward:
    path = Path(run_dir) / "baseline.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no baseline checkpoint here")
    payload = torch.load(path, map_location="cpu", weights_only=True)  # on the CPU; model.to(device) moves it
    if payload.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {payload.get('format_version')!r}, expected {FORMAT_VERSION}")
    c = payload["config"]
    model = FeedForward(c["task"], c["categories"], c["backbone"], AngleBins(**c["bins"]), pretrained=False)
    model.load_state_dict(payload["state_dict"])
    return model.eval()


@deterministic()
def evaluate_feedforward(model: FeedForward, data_root: str | os.PathLike, subsets: tuple[str, ...],
                         split: str = "val") -> list:
    """Per-image :class:`ntdm.evaluation.ImageScore` of a baseline (pose error or correctness),
    keyed like NTDM's by subset and image name, so the two can be compared image by image. An
    image that cannot be read scores as a failure (ntdm.evaluation.run.failure_score), as it
    does for NTDM."""
    from ntdm.camera import pose_rotation
    from ntdm.data import Pascal3DDataset
    from ntdm.evaluation.metrics import ImageScore, pose_errors
    from ntdm.evaluation.run import failure_score

    scores = []
    device = next(model.parameters()).device
    for subset in subsets:
        ds = Pascal3DDataset(data_root, split=split, subset=subset)
        for k in range(len(ds)):
            try:
                item = ds[k]
            except (OSError, ValueError):  # an unreadable image or annotation: wrong, as NTDM's failures
                scores.append(failure_score(ds, k, masks=False, pose=model.does_pose, classifies=model.does_class))
                continue
            t0 = time.perf_counter()
            pred = model.predict(item["image"][None].to(device))
            dt = time.perf_counter() - t0
            err = correct = None
            if model.does_pose:
                R = to_numpy(pose_rotation(pred["azimuth"][0], pred["elevation"][0], pred["theta"][0]).double())
                R_gt = to_numpy(pose_rotation(item["azimuth"], item["elevation"], item["theta"]).double())
                err = float(pose_errors(R[None], R_gt[None])[0])
            if model.does_class:
                correct = pred["category"][0] == item["category"]
            scores.append(ImageScore(item["name"], subset, item["category"], err, correct=correct, time_s=dt))
    return scores
