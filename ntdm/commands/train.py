"""``ntdm train --data DIR --shapes MODEL --out RUN``: train the feature extractor and neural textures.

Writes RUN/model.pt (ntdm.training.artifacts), RUN/metrics.json (correspondence_acc, chance_acc,
images_per_s, ...), RUN/log.jsonl (one loss per step) and RUN/checkpoint.pt (periodic; an
interrupted run started again with the same --out, settings, inputs and code resumes, a finished
one is kept; more --epochs may be asked; anything else stops naming what changed, and --overwrite
trains afresh). Several processes:
``torchrun --nproc_per_node 2 -m ntdm.cli train ...`` (gloo on CPU, nccl on GPU;
docs/training-distributed.md).

Exit status 0 when the run finished; 3 when it stopped because more samples fell back than
--max-fault-fraction allows (ntdm.training.faults: occluders that could not be placed, images
with no visible texel; the counts are in log.jsonl, the checkpoint is kept); 2 for bad input.
"""
from __future__ import annotations

import argparse
import json
import sys

from ntdm.commands import comma_list
from ntdm.device import add_device_argument
from ntdm.features.backbone import BACKBONES
from ntdm.renderer import backends
from ntdm.threads import set_threads
from ntdm.training import FAST, TrainConfig, train


def _band(text: str) -> tuple[float, float]:
    parts = comma_list(text)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two fractions), got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two fractions), got {text!r}") from None


def register(subparsers) -> None:
    d = TrainConfig()
    p = subparsers.add_parser("train", help="train the feature extractor and the neural textures",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="data root in NeMo layout (train/ and val/, e.g. from `ntdm make-data`)")
    p.add_argument("--shapes", required=True, help="shape models root ({category}/model.pt, from the shapes step)")
    p.add_argument("--out", required=True, help="run folder (model.pt, metrics.json, log.jsonl, checkpoint.pt)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--fast", action="store_true",
                   help=f"CPU demo setting, a few minutes for ~3 categories x 20-40 images: {FAST}")
    p.add_argument("--categories", type=comma_list, default=None,
                   help="comma-separated categories (default: all in --data)")
    p.add_argument("--backbone", choices=BACKBONES, default=d.backbone)
    p.add_argument("--weights", default=None,
                   help="torchvision ResNet checkpoint for resnet18/resnet50 (effnet_lite0 loads its shipped weights)")
    p.add_argument("--no-pretrained", action="store_true", help="random initialisation of the backbone")
    p.add_argument("--renderer", choices=backends(), default=d.renderer,
                   help=f"G-buffer backend (default {d.renderer}; raster: the pure-PyTorch rasterizer)")
    for name, typ in (("epochs", int), ("batch_size", int), ("lr", float), ("lr_decay", float),
                      ("texture_size", int), ("n_bins", int), ("feature_dim", int), ("tau", float),
                      ("n_positive", int), ("n_negative", int), ("n_class_negative", int),
                      ("background_size", int), ("checkpoint_every", int), ("temperature", float),
                      ("momentum", float), ("fragment_stride", int), ("occlusion", float), ("photometric", float),
                      ("flip_negatives", float), ("max_fault_fraction", float)):
        p.add_argument("--" + name.replace("_", "-"), type=typ, default=None,
                       help=f"default {getattr(d, name)} ({FAST[name]} with --fast)" if name in FAST
                       else f"default {getattr(d, name)}")
    p.add_argument("--occlusion-band", type=_band, default=None, metavar="LO,HI",
                   help=f"covered fraction of the silhouette with --occlusion, default {','.join(map(str, d.occlusion_band))}")
    add_device_argument(p)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--overwrite", action="store_true", help="delete this stage's outputs in RUN and recompute them (needed when RUN holds results of other settings, inputs or code)")
    p.set_defaults(func=main)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    cfg = TrainConfig(seed=args.seed)
    if args.fast:
        cfg = cfg.replace(**FAST)
    changes = {k: v for k, v in vars(args).items() if k in TrainConfig.__dataclass_fields__ and v is not None
               and k != "seed"}
    if args.no_pretrained and args.weights:
        raise ValueError("--weights and --no-pretrained exclude each other")
    changes["pretrained"] = args.weights or not args.no_pretrained
    if changes["pretrained"] is True and args.backbone != "effnet_lite0":
        raise ValueError(f"--backbone {args.backbone}: no ImageNet weights ship for it; pass --weights PATH "
                         "(a torchvision checkpoint) or --no-pretrained")
    return cfg.replace(**changes)


# `ntdm train` exits with this status when the run stopped on its fault bound (ntdm.training.faults)
EXIT_TOO_MANY_FAULTS = 3


def main(args: argparse.Namespace) -> int:
    from ntdm.training.faults import TrainingFaultError

    if args.threads:
        set_threads(torch=args.threads)
    try:
        metrics = train(args.data, args.shapes, args.out, config_from_args(args), categories=args.categories,
                        progress=not args.quiet, device=args.device, overwrite=args.overwrite)
    except TrainingFaultError as err:
        print(f"ntdm train: stopped: {type(err).__name__}: {err}", file=sys.stderr)
        return EXIT_TOO_MANY_FAULTS
    if metrics:
        print(json.dumps({k: metrics[k] for k in ("correspondence_acc", "chance_acc", "images_per_s", "images_per_cpu_s",
                                                  "heldout_pixels", "epochs", "final_loss")}))
    return 0
