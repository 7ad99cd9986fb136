"""Joint training of the feature extractor and the neural textures (paper Sec. 3.3, CoKe's EM scheme).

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
   background bank; Adam step on the backbone;
5. momentum update of the textures with the batch's surface features; off-object pixels enter the
   background FIFO.

Distributed data parallel (``torchrun``; gloo on CPU, nccl on GPU): every process takes a
contiguous share of each global batch, DDP averages the gradients, the texture sums are
all-reduced and the background features all-gathered in rank order, so every process holds the
same state and the result equals single-process training up to floating-point summation order.
Each image's random choices come from a generator seeded by (seed, step, image index), which
makes runs reproducible, resumable mid-epoch, and independent of the number of processes.

Batch-norm layers are kept in eval mode (``freeze_bn``): per-process batches are small on a CPU,
and frozen statistics make DDP exactly equivalent to one process (SyncBatchNorm needs CUDA).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ntdm.io import atomic_write, write_json, write_text
from ntdm.features.backbone import DEFAULT_BACKBONE, STRIDE, make_backbone, upsample_features
from ntdm.image_to_surface import MAX_EXTENT, image_to_surface
from ntdm.shading import N_BINS, TEMPERATURE
from ntdm.training.background import BackgroundBank
from ntdm.training.correspondence import correspondence_hits
from ntdm.training.loss import contrastive_loss
from ntdm.training.sampling import random_subset, step_generator, texel_uv, uv_to_sphere
from ntdm.training.textures import NeuralTextures
from ntdm.training.views import View, surface_view
from ntdm.determinism import deterministic
from ntdm.device import resolve_device

CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "log.jsonl"
METRICS_FILE = "metrics.json"


@dataclass
class TrainConfig:
    """Training settings; the defaults are the paper's where it gives them."""

    backbone: str = DEFAULT_BACKBONE
    pretrained: bool | str = True  # True: shipped ImageNet weights; a path: a torchvision checkpoint
    feature_dim: int = 128
    n_bins: int = N_BINS
    texture_size: int = 256
    view_temperature: float = TEMPERATURE
    epochs: int = 800
    batch_size: int = 8
    lr: float = 1e-4
    lr_decay: float = 0.998  # exponential decay factor per epoch
    momentum: float = 0.9  # texture momentum
    temperature: float = 0.07  # contrastive softmax temperature (NeMo)
    tau: float = 0.2  # negatives / accuracy radius, chord length on the unit template sphere
    n_positive: int = 1000
    n_negative: int = 2000
    n_class_negative: int = 500  # texels of the other categories (split evenly)
    background_size: int = 2048
    background_per_image: int = 32
    # Background features come only from pixels at least this many image pixels from the object:
    # the backbone's receptive field carries the object into the pixels around it, and a bank of
    # such features outscores the texture on the object itself (cf. NeMo's mask_remove_near).
    background_margin: int = 16
    max_extent: float = MAX_EXTENT
    fragment_stride: int = STRIDE  # uv fragment resolution; < 8 upsamples the features bilinearly first
    renderer: str = "mitsuba"  # G-buffer backend ("raster": the rasterizer)
    freeze_bn: bool = True
    checkpoint_every: int = 50  # steps; a checkpoint is also written after every epoch
    seed: int = 0

    def __post_init__(self) -> None:
        if self.fragment_stride not in (1, 2, 4, 8):
            raise ValueError(f"fragment_stride: expected 1, 2, 4 or 8 (a divisor of the backbone stride), "
                             f"got {self.fragment_stride}")

    def replace(self, **changes) -> "TrainConfig":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"TrainConfig: unknown setting(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)


# The CPU demo setting: ~2-3 minutes for ~3 categories x 20-40 images on 2 cores.
# fragment_stride 4: on small crops (16x20 feature maps) thin objects such as aeroplanes have
# almost no 2x2 on-object blocks at stride 8; a stride-4 fragment of the bilinearly upsampled
# features covers every training image.
FAST = dict(texture_size=64, epochs=6, batch_size=4, lr=3e-4, lr_decay=0.9, n_positive=300,
            n_negative=600, n_class_negative=150, background_size=512, background_per_image=16,
            fragment_stride=4)


class _Distributed:
    """rank / world size of the process group (a single process when torchrun is not used)."""

    def __init__(self):
        import torch.distributed as dist

        self.dist = dist
        self.active = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.active else 0
        self.world = dist.get_world_size() if self.active else 1

    def all_reduce(self, t: Tensor) -> Tensor:
        if self.active:
            self.dist.all_reduce(t)
        return t

    def all_gather(self, obj) -> list:
        if not self.active:
            return [obj]
        out = [None] * self.world
        self.dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.active:
            self.dist.barrier()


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
        self.ddp = _Distributed()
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
        """Surface features of one image [d, h, w]; its view coefficients ride along as channels."""
        alpha = v.alpha.permute(2, 0, 1).to(f)  # [b, h, w]
        return image_to_surface(torch.cat([f, alpha]), v.uv.to(f), v.hit.to(self.device),
                                self.config.texture_size, self.config.max_extent)

    def _background_sample(self, f: Tensor, v: View, g: torch.Generator) -> Tensor:
        """Up to ``background_per_image`` features of one image from pixels at least
        ``background_margin`` image pixels off the object -> [n, d] (detached, CPU)."""
        off = (~_dilate(v.hit, self.config.background_margin // self.config.fragment_stride)).reshape(-1)
        off = off.nonzero()[:, 0].cpu()
        pick = random_subset(off, self.config.background_per_image, g).to(self.device)
        return f.detach().reshape(f.shape[0], -1)[:, pick].T.cpu()

    def _image_loss(self, k: int, surf_f: Tensor, surf_a: Tensor, mask: Tensor, g: torch.Generator) -> Tensor | None:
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
        return contrastive_loss(f, a, tex[:, pos].transpose(0, 1), tex[:, neg], far, cls,
                                self.background.bank, cfg.temperature)

    def forward(self, images: list[Tensor], views: list[View], cats: list[int], items: list[int], step: int):
        """Loss sum, texture-update sums and background samples of this process's images, with the
        random choices of training step ``step`` -> (loss_sum, TextureUpdate, [n, d] background)."""
        cfg = self.config
        self.model.train()
        if cfg.freeze_bn:
            _freeze_batchnorm(self.model)
        feats = self._features(images, views)
        update = self.textures.new_update()
        losses, bg = [], []
        for f, v, k, item in zip(feats, views, cats, items):
            g = step_generator(cfg.seed, step, item)
            surf = self._surface(f, v)
            surf_f, surf_a = surf.features[..., : cfg.feature_dim], surf.features[..., cfg.feature_dim:]
            loss = self._image_loss(k, surf_f, surf_a, surf.mask, g)
            if loss is not None:
                losses.append(loss)
            update.add(k, F.normalize(surf_f.detach(), dim=-1), surf_a.detach(), surf.mask)
            bg.append(self._background_sample(f, v, g))
        # A process whose images show no visible texel still joins DDP's gradient all-reduce.
        total = torch.stack(losses).sum() if losses else feats[0].sum() * 0.0
        return total, update, torch.cat(bg)

    def step(self, images: list[Tensor], views: list[View], cats: list[int], items: list[int], batch_total: int) -> float:
        """One optimisation step on this process's share of a global batch of ``batch_total`` images.

        images [3, H, W] each; views their cached views; cats category indices; items the images'
        dataset indices (seed their random choices). Returns the global batch's mean loss.
        """
        total, update, bg = self.forward(images, views, cats, items, self.global_step)
        self.optimizer.zero_grad(set_to_none=True)
        # DDP averages gradients over processes: scale so the result is the mean over the global batch.
        (total * (self.ddp.world / batch_total)).backward()
        self.optimizer.step()
        if self.ddp.world > 1:
            update.all_reduce()
        update.apply(self.textures.theta, self.config.momentum)
        self.push_background([bg])
        loss_sum = self.ddp.all_reduce(total.detach().reshape(1).clone())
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
            surf = self._surface(f, v)
            update.add(k, F.normalize(surf.features[..., : cfg.feature_dim], dim=-1),
                       surf.features[..., cfg.feature_dim:], surf.mask)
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
        local = torch.cat(local) if local else torch.zeros(0, self.config.feature_dim)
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
            "textures_estimated": self.textures_estimated,
        }

    def load_state_dict(self, state: dict) -> None:
        self.backbone.load_state_dict(state["backbone"])
        self.textures.load_state_dict(state["textures"])
        self.background.load_state_dict(state["background"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        for key in ("epoch", "step_in_epoch", "global_step", "log", "train_seconds", "train_cpu_seconds", "images_seen",
                    "textures_estimated"):
            setattr(self, key, state[key])


# ---- the whole run ----

def _categories(train_set, shapes: dict, requested: list[str] | None) -> list[str]:
    cats = sorted({train_set[i]["category"] for i in range(len(train_set))}) if requested is None else list(requested)
    missing = [c for c in cats if c not in shapes]
    if missing:
        raise ValueError(f"shapes: no deformable mesh for categories {missing}; the shape models cover {sorted(shapes)}")
    return cats


def prepare_views(dataset, shapes: dict, backend: str, config: TrainConfig, progress: bool = False,
                  stride: int | None = None, device: torch.device | str = "cpu") -> list[View]:
    """The cached :class:`View` of every item of ``dataset`` at ``stride`` (default the config's
    fragment stride), from the ground-truth mesh and pose, rendered on ``device`` (the views
    live there)."""
    stride = stride or config.fragment_stride
    from tqdm import tqdm

    from ntdm.renderer import make_renderer

    renderers: dict[tuple[int, int], object] = {}
    views = []
    for i in tqdm(range(len(dataset)), desc="G-buffers", disable=not progress, leave=False):
        item = dataset[i]
        n_cad = shapes[item["category"]].latent_dim
        if not 1 <= int(item["cad_index"]) <= n_cad:
            where = dataset.annotation_path(i) if hasattr(dataset, "annotation_path") else f"item {i}"
            raise ValueError(f"{where}: field 'cad_index': expected 1..{n_cad} (the CAD models of the "
                             f"'{item['category']}' shape model), got {item['cad_index']}")
        cam = item["camera"].scaled(1.0 / stride)
        key = (cam.height, cam.width)
        if key not in renderers:
            renderers[key] = make_renderer(backend, cam.height, cam.width)
        views.append(surface_view(renderers[key], shapes[item["category"]], item["cad_index"], cam,
                                  config.n_bins, config.view_temperature, device=device))
    return views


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
    ok = torch.cat(all_ok) if all_ok else torch.zeros(0)
    chance = torch.cat(all_chance) if all_chance else torch.zeros(0)
    out.update(correspondence_acc=float(ok.mean()) if ok.numel() else math.nan,
               chance_acc=float(chance.mean()) if chance.numel() else math.nan, pixels=int(ok.numel()))
    return out


def _share(idx: list[int], ddp: _Distributed) -> list[int]:
    """This process's contiguous share of a global batch."""
    return [idx[int(j)] for j in torch.tensor_split(torch.arange(len(idx)), ddp.world)[ddp.rank]]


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
        mine = _share([usable[int(j)] for j in chunk], ddp)
        trainer.push_background(trainer.estimate_textures([dataset[i]["image"] for i in mine], [views[i] for i in mine],
                                                          [item_cat[i] for i in mine], mine, update))
    trainer.finish_estimate(update)


def _save_checkpoint(out: Path, trainer: Trainer) -> None:
    atomic_write(out / CHECKPOINT_FILE, lambda tmp: torch.save(trainer.state_dict(), tmp))
    write_text(out / LOG_FILE, "".join(json.dumps(e) + "\n" for e in trainer.log))


def _resume(out: Path, trainer: Trainer) -> bool:
    """Load ``out/checkpoint.pt`` into ``trainer`` if there is one. Whether it may be resumed
    (settings, inputs and code) the run's stage record has decided before (ntdm.fingerprint)."""
    path = out / CHECKPOINT_FILE
    if not path.is_file():
        return False
    try:  # a damaged checkpoint (atomic writes never leave a half-written one) is named, not unpickled raw
        state = torch.load(path, map_location=trainer.device, weights_only=False)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError) as err:
        raise ValueError(f"{path}: not a readable training checkpoint (truncated or corrupt: "
                         f"{str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__}); "
                         f"delete it to train afresh") from None
    trainer.load_state_dict(state)
    return True


def _dataset_identity(ds) -> str:
    """Content identity of a data set: the identity of its folder and the items it lists for a
    Pascal3DDataset (ntdm.fingerprint.folder_identity), the items themselves for a sequence of
    item dicts."""
    from ntdm.fingerprint import digest, folder_identity

    if hasattr(ds, "root") and hasattr(ds, "items"):
        return digest([folder_identity(ds.root), ds.split, ds.subset, ds.items])
    return digest([ds[i] for i in range(len(ds))])


def train_stage(out: Path, config: TrainConfig, categories: list[str], train_set, val_set, shape_models: dict,
                device: torch.device):
    """The ntdm.fingerprint stage of a training run: every setting but ``checkpoint_every`` (a
    resumed run is the uninterrupted one), ``epochs`` growable, the device type; inputs: both
    splits, the shape models and a weights file."""
    from ntdm.fingerprint import Stage, digest, files_digest
    from ntdm.training.artifacts import MODEL_FILE

    settings = {k: v for k, v in dataclasses.asdict(config).items() if k != "checkpoint_every"}
    inputs = {"train images": _dataset_identity(train_set), "val images": _dataset_identity(val_set),
              "shapes": digest({c: shape_models[c] for c in categories})}
    if isinstance(config.pretrained, str):  # a path: its content counts, not its name
        settings["pretrained"] = "weights file"
        inputs["weights"] = files_digest([config.pretrained])
    settings.update(categories=list(categories), device=device.type)
    return Stage(out, "train", settings, inputs, growable=("epochs",),
                 owned=(MODEL_FILE, METRICS_FILE, LOG_FILE, CHECKPOINT_FILE))


def _finished_metrics(out: Path) -> dict | None:
    """metrics.json of a finished run if it and model.pt read back, else None (then the run is
    resumed from its checkpoint, which writes them again)."""
    from ntdm.training.artifacts import load_trained

    try:
        metrics = json.loads((out / METRICS_FILE).read_text())
        load_trained(out)
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return metrics if isinstance(metrics, dict) else None


@deterministic()
def train(data: str | os.PathLike, shapes: str | os.PathLike, out: str | os.PathLike, config: TrainConfig,
          categories: list[str] | None = None, progress: bool = True, device: str | None = None,
          train_set=None, val_set=None, shape_models: dict | None = None, overwrite: bool = False) -> dict:
    """Train on ``data`` (NeMo layout, split "train"; "val" is held out for the metrics) with the
    shape models under ``shapes``; write ``out/model.pt``, ``out/metrics.json``, ``out/log.jsonl``
    and periodic ``out/checkpoint.pt``. Returns the metrics.

    Resuming follows ntdm.fingerprint (:func:`train_stage`): a run folder of the same settings
    (more ``epochs`` may be asked), inputs and code resumes from its checkpoint, or is returned
    as it is when it had finished; anything else raises StaleOutputError; ``overwrite`` deletes
    the run's files first.

    ``train_set``/``val_set``/``shape_models`` may be passed instead of being read from ``data`` /
    ``shapes`` (sequences of items in the ntdm.data format and a {category: DeformableMesh}).
    Under ``torchrun`` the process group is initialised here (gloo on CPU, nccl on CUDA).
    """
    from tqdm import tqdm

    from ntdm.training.artifacts import save_trained

    dev = resolve_device(device)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not torch.distributed.is_initialized():
        if dev.type == "cuda":
            dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(dev)
        torch.distributed.init_process_group("nccl" if dev.type == "cuda" else "gloo")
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
    ddp = _Distributed()
    if config.batch_size < ddp.world:
        raise ValueError(f"batch_size {config.batch_size} is smaller than the {ddp.world} processes")
    main = ddp.rank == 0
    stage = train_stage(out, config, cats, train_set, val_set, shape_models, dev)
    finished = None
    if main:  # one process applies the rule (and deletes on overwrite) before any reads the checkpoint
        before = stage.begin(overwrite)
        if before is not None and before["status"] == "complete" and before["settings"] == stage.settings:
            finished = _finished_metrics(out)
    if ddp.all_gather(finished is not None)[0]:
        if main:
            stage.complete()
        return finished or {}
    trainer = Trainer(config, cats, dev)
    resumed = _resume(out, trainer)
    ddp.barrier()

    t0 = time.perf_counter()
    views = prepare_views(train_set, shape_models, config.renderer, config, progress and main, device=dev)
    prepare_seconds = time.perf_counter() - t0
    cat_index = {c: k for k, c in enumerate(cats)}
    item_cat = [cat_index.get(train_set[i]["category"], -1) for i in range(len(train_set))]
    usable = [i for i, k in enumerate(item_cat) if k >= 0]

    if not trainer.textures_estimated:
        initial_textures(trainer, train_set, views, item_cat, usable, progress and main)

    bar = tqdm(total=config.epochs, initial=trainer.epoch, desc="epochs", disable=not (progress and main))
    while trainer.epoch < config.epochs:
        chunks = batches(len(usable), config.batch_size, ddp.world, trainer.epoch, config.seed)
        step_bar = tqdm(total=len(chunks), initial=trainer.step_in_epoch, desc=f"epoch {trainer.epoch}",
                        leave=False, disable=not (progress and main))
        for s in range(trainer.step_in_epoch, len(chunks)):
            idx = [usable[int(j)] for j in chunks[s]]
            mine = _share(idx, ddp)
            items = [train_set[i] for i in mine]
            t, c = time.perf_counter(), time.process_time()
            loss = trainer.step([it["image"] for it in items], [views[i] for i in mine], [item_cat[i] for i in mine],
                                mine, len(idx))
            trainer.train_seconds += time.perf_counter() - t
            trainer.train_cpu_seconds += time.process_time() - c
            trainer.images_seen += len(idx)
            trainer.step_in_epoch = s + 1
            trainer.log.append({"step": trainer.global_step, "epoch": trainer.epoch, "loss": loss,
                                "lr": trainer.optimizer.param_groups[0]["lr"]})
            step_bar.update(1)
            step_bar.set_postfix(loss=f"{loss:.3f}")
            if main and config.checkpoint_every > 0 and trainer.global_step % config.checkpoint_every == 0:
                _save_checkpoint(out, trainer)
        step_bar.close()
        trainer.scheduler.step()
        trainer.epoch += 1
        trainer.step_in_epoch = 0
        if main:
            _save_checkpoint(out, trainer)
        bar.update(1)
    bar.close()

    metrics: dict = {}
    if main:
        save_trained(out, trainer.backbone, trainer.textures.as_dict(), trainer.background.bank,
                     config.view_temperature, STRIDE, dataclasses.asdict(config))
        # Held-out pixels are those of the stride-8 feature map, the resolution inference works at.
        val_views = prepare_views(val_set, shape_models, config.renderer, config, progress, stride=STRIDE, device=dev)
        corr = evaluate_correspondence(trainer.backbone, trainer.textures, val_set, val_views, config.tau, dev)
        epoch_loss: dict[int, list[float]] = {}
        for e in trainer.log:
            epoch_loss.setdefault(e["epoch"], []).append(e["loss"])
        metrics = {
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
            "train_images": len(usable),
            "val_images": len(val_set),
            "epochs": trainer.epoch,
            "steps": trainer.global_step,
            "processes": ddp.world,
            "train_seconds": trainer.train_seconds,
            "gbuffer_seconds": prepare_seconds,
            "final_loss": trainer.log[-1]["loss"] if trainer.log else math.nan,
            "epoch_loss": {str(k): sum(v) / len(v) for k, v in sorted(epoch_loss.items())},
            "resumed": resumed,
        }
        write_json(out / METRICS_FILE, metrics)
        stage.complete()
    ddp.barrier()
    return metrics
