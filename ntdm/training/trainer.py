"""The trainer: one optimisation step and the epoch loop (paper Sec. 3.3, CoKe's EM scheme).

One step, for a batch of images of known category, CAD index and pose:

1. ``F = backbone(images)``: unit features at stride 8;
2. the cached :class:`~ntdm.training.views.View` of each image (uv fragment, hit mask and view
   coefficients from the renderer's G-buffer of the ground-truth mesh and camera) at the
   ``fragment_stride`` (8 as the paper; 4 in the fast setting, for which the features are first
   upsampled bilinearly x2: small crops leave thin objects almost no 2x2 on-object blocks at 8);
3. surface features by ntdm.image_to_surface (the view coefficients ride along as extra channels,
   so each texel also gets its alpha);
4. the loss (ntdm.training.loss) on ``n_positive`` random visible texels, against ``n_negative``
   random texels farther than tau, ``n_class_negative`` texels of the other categories and the
   background bank (and, with ``flip_negatives``, the texel each positive's pixel sees under the
   azimuth flip of the pose); Adam step on the backbone;
5. momentum update of the textures with the batch's surface features; off-object pixels enter the
   background FIFO.

With ``TrainConfig.occlusion > 0`` the images are first covered by occluders
(ntdm.training.occlusion), and the fragments they touch leave the hit mask of steps 3-5; with
``TrainConfig.photometric > 0`` they then pass through a random camera (ntdm.training.photometric).
An image that falls back (no occluder could be placed, no visible texel) is counted
(ntdm.training.faults); after every epoch the run stops when too many did.

Before the first step :func:`initial_textures` sets the textures by an E-step of the initial
backbone; :func:`run_epochs` then runs the epochs from wherever a resumed trainer stands.

Distributed data parallel (ntdm.training.distributed; gloo on CPU, nccl on GPU): every process
takes a contiguous share of each global batch, DDP averages the gradients, the texture sums are
all-reduced and the background features all-gathered in rank order, so every process holds the
same state and the result equals single-process training up to floating-point summation order.
Each image's random choices come from a generator seeded by (seed, step, image index), which
makes runs reproducible, resumable mid-epoch, and independent of the number of processes.

Batch-norm layers are kept in eval mode (``freeze_bn``): per-process batches are small on a CPU,
and frozen statistics make DDP exactly equivalent to one process (SyncBatchNorm needs CUDA).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ntdm.features.backbone import STRIDE, make_backbone, upsample_features
from ntdm.image_to_surface import image_to_surface
from ntdm.shading import polar_uv
from ntdm.training.background import BackgroundBank
from ntdm.training.checkpoint import save_checkpoint
from ntdm.training.config import TrainConfig
from ntdm.training.distributed import Distributed, share
from ntdm.training.faults import check_faults, no_faults
from ntdm.training.loss import contrastive_loss
from ntdm.training.occlusion import occlude_training_image
from ntdm.training.photometric import randomise_training_image
from ntdm.training.sampling import random_subset, step_generator, texel_uv, uv_to_sphere
from ntdm.training.textures import NeuralTextures
from ntdm.training.views import View


def _freeze_batchnorm(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.eval()


def batches(n_items: int, batch_size: int, world: int, epoch: int, seed: int) -> list[Tensor]:
    """The epoch's batches of item indices: a seeded permutation cut into ``batch_size`` chunks; a
    last chunk smaller than the number of processes joins the one before (every process needs an
    image)."""
    perm = torch.randperm(n_items, generator=torch.Generator().manual_seed(seed * 7919 + epoch))
    chunks = list(torch.split(perm, batch_size))
    if len(chunks) > 1 and chunks[-1].numel() < world:
        chunks[-2:] = [torch.cat(chunks[-2:])]
    return chunks


def _dilate(mask: Tensor, radius: int) -> Tensor:
    """A bool mask [h, w] grown by ``radius`` pixels (square structuring element)."""
    if radius <= 0:
        return mask
    m = mask.float()[None, None]
    return F.max_pool2d(m, 2 * radius + 1, stride=1, padding=radius)[0, 0] > 0.5


class Trainer:
    """Backbone, textures, background bank, optimiser and schedule; :meth:`step` runs one batch."""

    def __init__(self, config: TrainConfig, categories: list[str], device: torch.device | str = "cpu"):
        self.config = config
        self.device = torch.device(device)
        self.ddp = Distributed()
        torch.manual_seed(config.seed)  # the backbone's random initialisation (heads, or all of it)
        self.backbone = make_backbone(config.backbone, config.feature_dim, config.pretrained).to(self.device)
        g = torch.Generator().manual_seed(config.seed + 1)
        self.textures = NeuralTextures(categories, config.n_bins, config.texture_size, config.feature_dim, g).to(self.device)
        self.background = BackgroundBank(config.background_size, config.feature_dim, g).to(self.device)
        self.optimizer = torch.optim.Adam(self.backbone.parameters(), lr=config.lr)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, gamma=config.lr_decay)
        self.model: nn.Module = self.backbone
        if self.ddp.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.model = DistributedDataParallel(self.backbone, device_ids=ids)
        q = config.texture_size
        self.texel_xyz = uv_to_sphere(texel_uv(q)).to(self.device)  # [q*q, 3], rows major
        self.epoch = 0
        self.step_in_epoch = 0
        self.global_step = 0
        self.log: list[dict] = []
        self.train_seconds = 0.0
        self.train_cpu_seconds = 0.0  # process CPU time: throughput on a machine shared with other jobs
        self.images_seen = 0
        self.faults = no_faults()  # per-sample fallbacks so far, over every process (ntdm.training.faults)
        self.textures_estimated = False

    # ---- one batch ----

    def _features(self, images: list[Tensor], views: list[View]) -> list[Tensor]:
        """Features of each image at its view's resolution, cropped to its size: list of [d, h, w].

        Images of different sizes are padded at the bottom/right (which keeps pixel (i, j) where it
        is), so the batch is one forward pass, as DDP requires. With ``fragment_stride < 8`` the
        unit features are upsampled bilinearly (:func:`upsample_features`) and no longer exactly
        unit; the surface features are normalised after the transformation.
        """
        H = max(im.shape[-2] for im in images)
        W = max(im.shape[-1] for im in images)
        batch = torch.stack([F.pad(im, (0, W - im.shape[-1], 0, H - im.shape[-2]), mode="replicate")
                             for im in images]).to(self.device)
        feats = upsample_features(self.model(batch), STRIDE // self.config.fragment_stride)
        return [f[:, : v.hit.shape[0], : v.hit.shape[1]] for f, v in zip(feats, views)]

    def _surface(self, f: Tensor, v: View):
        """Surface features of one image [d, h, w] -> (features [q, q, d], alpha [q, q, b], flip
        [q, q, 4 + b] or None, mask [q, q]): its view coefficients (and the flip channels of
        :attr:`View.flip`) ride along as channels, blended like the features."""
        d, b = f.shape[0], v.alpha.shape[-1]
        extra = [v.alpha] if v.flip is None else [v.alpha, v.flip]
        extra = torch.cat(extra, -1).permute(2, 0, 1).to(f)  # [b (+ 4 + b), h, w]
        surf = image_to_surface(torch.cat([f, extra]), v.uv.to(f), v.hit.to(self.device),
                                self.config.texture_size, self.config.max_extent)
        x = surf.features
        return x[..., :d], x[..., d: d + b], (None if v.flip is None else x[..., d + b:]), surf.mask

    def _flip_negatives(self, pos: Tensor, flip: Tensor, tex: Tensor):
        """The flip negative of each positive texel (TrainConfig.flip_negatives): pos [P] flat
        texel indices, flip [q*q, 4 + b] their surface-blended flip channels, tex [b, q*q, d] ->
        ``contrastive_loss``'s ``hard`` (alpha' [P, b], texels [P, b, d], valid [P], weight).

        A texel's flip channels are the blend of its pixels' (image_to_surface); where at least
        half of that blend hit under the flip, the sphere point is renormalised to the nearest
        texel and the view coefficients divided by the hit share."""
        cfg, q = self.config, self.config.texture_size
        fl = flip[pos]
        cover = fl[:, 3]
        uv = polar_uv(fl[:, :3])
        col = (uv[:, 0] * q).floor().clamp(0, q - 1)
        row = (uv[:, 1] * q).floor().clamp(0, q - 1)
        other = (row * q + col).long()
        far = (self.texel_xyz[pos] - self.texel_xyz[other]).norm(dim=-1) > cfg.tau
        valid = (cover >= 0.5) & far
        alpha = fl[:, 4:] / cover.clamp_min(1e-6)[:, None]
        return alpha, tex[:, other].transpose(0, 1), valid, cfg.flip_negatives

    def _background_sample(self, f: Tensor, v: View, g: torch.Generator) -> Tensor:
        """Up to ``background_per_image`` features of one image from pixels at least
        ``background_margin`` image pixels off the object -> [n, d] (detached, CPU)."""
        off = (~_dilate(v.hit, self.config.background_margin // self.config.fragment_stride)).reshape(-1)
        off = off.nonzero()[:, 0].cpu()
        pick = random_subset(off, self.config.background_per_image, g).to(self.device)
        return f.detach().reshape(f.shape[0], -1)[:, pick].T.cpu()

    def _image_loss(self, k: int, surf_f: Tensor, surf_a: Tensor, mask: Tensor, g: torch.Generator,
                    surf_flip: Tensor | None = None) -> Tensor | None:
        cfg, theta = self.config, self.textures.theta
        q = cfg.texture_size
        visible = mask.reshape(-1).nonzero()[:, 0].cpu()
        if visible.numel() == 0:
            return None
        pos = random_subset(visible, cfg.n_positive, g).to(self.device)
        f = F.normalize(surf_f.reshape(q * q, -1)[pos], dim=-1)
        a = surf_a.reshape(q * q, -1)[pos]
        tex = theta[k].reshape(cfg.n_bins, q * q, -1)  # [b, q*q, d]
        neg = torch.randint(0, q * q, (cfg.n_negative,), generator=g).to(self.device)
        far = torch.cdist(self.texel_xyz[pos], self.texel_xyz[neg]) > cfg.tau
        others = [j for j in range(theta.shape[0]) if j != k]
        cls = None
        if others and cfg.n_class_negative > 0:
            per = max(1, cfg.n_class_negative // len(others))
            cls = torch.cat([theta[j].reshape(cfg.n_bins, q * q, -1)[:, torch.randint(0, q * q, (per,), generator=g)
                                                                     .to(self.device)] for j in others], 1)
        hard = None
        if surf_flip is not None and cfg.flip_negatives > 0:
            hard = self._flip_negatives(pos, surf_flip.reshape(q * q, -1), tex)
        return contrastive_loss(f, a, tex[:, pos].transpose(0, 1), tex[:, neg], far, cls,
                                self.background.bank, cfg.temperature, hard)

    def forward(self, images: list[Tensor], views: list[View], cats: list[int], items: list[int], step: int,
                faults: dict[str, int] | None = None):
        """Loss sum, texture-update sums and background samples of this process's images, with the
        random choices of training step ``step`` -> (loss_sum, TextureUpdate, [n, d] background);
        the images that fell back are added to ``faults`` (ntdm.training.faults) where given."""
        cfg = self.config
        faults = no_faults() if faults is None else faults
        self.model.train()
        if cfg.freeze_bn:
            _freeze_batchnorm(self.model)
        if cfg.occlusion > 0:
            made = [occlude_training_image(im, v, cfg.fragment_stride, cfg.occlusion, cfg.occlusion_band, cfg.seed,
                                           step, item) for im, v, item in zip(images, views, items)]
            images, views = [m[0] for m in made], [m[1] for m in made]
            faults["occluder_failed"] += sum(m[2] is None for m in made)
        if cfg.photometric > 0:  # after the occluders: they are part of the photo the camera takes
            images = [randomise_training_image(im, cfg.photometric, cfg.seed, step, item)
                      for im, item in zip(images, items)]
        feats = self._features(images, views)
        update = self.textures.new_update()
        losses, bg = [], []
        for f, v, k, item in zip(feats, views, cats, items):
            g = step_generator(cfg.seed, step, item)
            surf_f, surf_a, surf_flip, mask = self._surface(f, v)
            loss = self._image_loss(k, surf_f, surf_a, mask, g, surf_flip)
            if loss is not None:
                losses.append(loss)
            else:
                faults["no_visible_texels"] += 1
            update.add(k, F.normalize(surf_f.detach(), dim=-1), surf_a.detach(), mask)
            bg.append(self._background_sample(f, v, g))
        # A process whose images show no visible texel still joins DDP's gradient all-reduce.
        total = torch.stack(losses).sum() if losses else feats[0].sum() * 0.0
        return total, update, torch.cat(bg)

    def step(self, images: list[Tensor], views: list[View], cats: list[int], items: list[int], batch_total: int) -> float:
        """One optimisation step on this process's share of a global batch of ``batch_total`` images.

        images [3, H, W] each; views their cached views; cats category indices; items the images'
        dataset indices (seed their random choices). Returns the global batch's mean loss.
        """
        faults = no_faults()
        total, update, bg = self.forward(images, views, cats, items, self.global_step, faults)
        self.optimizer.zero_grad(set_to_none=True)
        # DDP averages gradients over processes: scale so the result is the mean over the global batch.
        (total * (self.ddp.world / batch_total)).backward()
        self.optimizer.step()
        if self.ddp.world > 1:
            update.all_reduce()
        update.apply(self.textures.theta, self.config.momentum)
        self.push_background([bg])
        loss_sum = self.ddp.all_reduce(total.detach().reshape(1).clone())
        counts = self.ddp.all_reduce(torch.tensor([faults[k] for k in faults], dtype=torch.int64,
                                                  device=total.device))
        self.faults = {k: self.faults[k] + int(n) for k, n in zip(faults, counts)}
        self.global_step += 1
        return float(loss_sum) / batch_total + 0.0  # + 0.0: a batch without visible texels logs 0, not -0

    @torch.no_grad()
    def estimate_textures(self, images: list[Tensor], views: list[View], cats: list[int], items: list[int],
                          update) -> list[Tensor]:
        """E-step of the initial backbone on this process's share of a batch: adds the images'
        surface features to ``update`` and returns their sampled background features."""
        cfg = self.config
        self.model.eval()
        feats = self._features(images, views)
        bg = []
        for f, v, k, item in zip(feats, views, cats, items):
            surf_f, surf_a, _, mask = self._surface(f, v)
            update.add(k, F.normalize(surf_f, dim=-1), surf_a, mask)
            bg.append(self._background_sample(f, v, step_generator(cfg.seed, -1, item)))
        return bg

    def finish_estimate(self, update) -> None:
        """Set the textures to the E-step estimate (all-reduced over processes)."""
        if self.ddp.world > 1:
            update.all_reduce()
        update.assign(self.textures.theta)
        self.textures_estimated = True

    def push_background(self, local: list[Tensor]) -> None:
        """Background features of this process's images -> every process's bank, in rank order
        (the order of the global batch, as in one process)."""
        # Background samples are gathered on the CPU (_background_sample), so the empty one is too.
        local = torch.cat(local) if local else torch.zeros(0, self.config.feature_dim, device="cpu")
        for part in self.ddp.all_gather(local):
            if part.numel():
                self.background.push(part.to(self.device))

    # ---- state ----

    def state_dict(self) -> dict:
        return {
            "config": dataclasses.asdict(self.config),
            "backbone": self.backbone.state_dict(),
            "textures": self.textures.state_dict(),
            "background": self.background.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epoch": self.epoch,
            "step_in_epoch": self.step_in_epoch,
            "global_step": self.global_step,
            "log": self.log,
            "train_seconds": self.train_seconds,
            "train_cpu_seconds": self.train_cpu_seconds,
            "images_seen": self.images_seen,
            "faults": self.faults,
            "textures_estimated": self.textures_estimated,
        }

    def load_state_dict(self, state: dict) -> None:
        self.backbone.load_state_dict(state["backbone"])
        self.textures.load_state_dict(state["textures"])
        self.background.load_state_dict(state["background"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        for key in ("epoch", "step_in_epoch", "global_step", "log", "train_seconds", "train_cpu_seconds", "images_seen",
                    "faults", "textures_estimated"):
            setattr(self, key, state[key])


def initial_textures(trainer: Trainer, dataset, views: list[View], item_cat: list[int], usable: list[int],
                     progress: bool = False) -> None:
    """E-step before the first M-step: the textures become the mean surface features of the
    initial backbone (and the background bank fills), so the first positives are meaningful;
    random positives let the first gradient steps collapse all features onto one direction."""
    from tqdm import tqdm

    cfg, ddp = trainer.config, trainer.ddp
    update = trainer.textures.new_update()
    for chunk in tqdm(batches(len(usable), cfg.batch_size, ddp.world, -1, cfg.seed), desc="initial textures",
                      leave=False, disable=not progress):
        mine = share([usable[int(j)] for j in chunk], ddp)
        trainer.push_background(trainer.estimate_textures([dataset[i]["image"] for i in mine], [views[i] for i in mine],
                                                          [item_cat[i] for i in mine], mine, update))
    trainer.finish_estimate(update)


def run_epochs(trainer: Trainer, out: Path, dataset, views: list[View], item_cat: list[int], usable: list[int],
               progress: bool = False) -> None:
    """Train from the trainer's epoch and step up to ``config.epochs``: each global batch of
    :func:`batches` split over the processes (:func:`~ntdm.training.distributed.share`), one
    :meth:`Trainer.step`, a log entry; ``out/checkpoint.pt`` every ``checkpoint_every`` steps and
    after every epoch (rank 0 writes it), then the fault check (ntdm.training.faults.check_faults:
    TrainingFaultError). ``views`` and ``item_cat`` are indexed by dataset item, ``usable`` lists
    the items of a trained category; ``progress``: bars on rank 0."""
    from tqdm import tqdm

    config, ddp = trainer.config, trainer.ddp
    main = ddp.rank == 0
    bar = tqdm(total=config.epochs, initial=trainer.epoch, desc="epochs", disable=not (progress and main))
    while trainer.epoch < config.epochs:
        chunks = batches(len(usable), config.batch_size, ddp.world, trainer.epoch, config.seed)
        step_bar = tqdm(total=len(chunks), initial=trainer.step_in_epoch, desc=f"epoch {trainer.epoch}",
                        leave=False, disable=not (progress and main))
        for s in range(trainer.step_in_epoch, len(chunks)):
            idx = [usable[int(j)] for j in chunks[s]]
            mine = share(idx, ddp)
            items = [dataset[i] for i in mine]
            t, c, before = time.perf_counter(), time.process_time(), trainer.faults
            loss = trainer.step([it["image"] for it in items], [views[i] for i in mine], [item_cat[i] for i in mine],
                                mine, len(idx))
            trainer.train_seconds += time.perf_counter() - t
            trainer.train_cpu_seconds += time.process_time() - c
            trainer.images_seen += len(idx)
            trainer.step_in_epoch = s + 1
            trainer.log.append({"step": trainer.global_step, "epoch": trainer.epoch, "loss": loss,
                                "lr": trainer.optimizer.param_groups[0]["lr"],
                                "faults": {k: n - before[k] for k, n in trainer.faults.items()}})
            step_bar.update(1)
            step_bar.set_postfix(loss=f"{loss:.3f}")
            if main and config.checkpoint_every > 0 and trainer.global_step % config.checkpoint_every == 0:
                save_checkpoint(out, trainer.state_dict())
        step_bar.close()
        trainer.scheduler.step()
        trainer.epoch += 1
        trainer.step_in_epoch = 0
        if main:
            save_checkpoint(out, trainer.state_dict())
        bar.update(1)
        check_faults(trainer.faults, trainer.images_seen, config.max_fault_fraction)  # the same counts everywhere
    bar.close()
