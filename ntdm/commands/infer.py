"""``ntdm infer``: render-and-compare inference over a data folder (see ntdm.inference.batch).

Exit status 0 when every image has a result; 3 when any image failed (its SUBSET/NAME.json says
``status: "failed"`` with the error; the other images are finished and summary.json written;
a rerun on the same --out tries the failed images again); 2 for bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from ntdm.commands import comma_list
from ntdm.device import add_device_argument
from ntdm.inference.config import (
    CLASSIFY_MODES,
    CLUTTER_MODES,
    LATENT_INITS,
    LOSS_MODES,
    SEARCH_MODES,
    InferenceConfig,
    cpu_config,
)
from ntdm.inference.workers import MAX_DEFAULT_WORKERS, default_workers
from ntdm.renderer import backends
from ntdm.threads import set_threads
from ntdm.variant import use_device


def _grid(text: str) -> tuple[int, int, int]:
    try:
        a, e, t = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--grid: expected AxExT such as 12x4x3, got {text!r}") from None
    return a, e, t


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return n


def add_inference_args(p: argparse.ArgumentParser) -> None:
    """The inference settings, shared by ``ntdm infer`` and ``ntdm demo``."""
    p.add_argument("--backend", choices=backends(), default="mitsuba",
                   help="renderer backend (default mitsuba; raster is the comparison)")
    p.add_argument("--paper", action="store_true", help="the paper's settings (300 steps) instead of the CPU default")
    p.add_argument("--steps", type=int, default=None, help="Adam steps (CPU default 30, paper 300)")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--init-batch", type=int, default=None, help="hypotheses per batched render of the search")
    p.add_argument("--latent-init", choices=LATENT_INITS, default=None)
    p.add_argument("--random-pool", type=int, default=None, metavar="N",
                   help="--latent-init random: each image's latents are one of N seeded draws, whose "
                        "search maps are rendered once (default 8; 0: a fresh draw per image, searched directly)")
    p.add_argument("--loss-mode", choices=LOSS_MODES, default=None,
                   help="per-pixel rule: 'max' FG/BG (paper Eq. 6, default); 'fg-only' the paper's w/o-BG ablation "
                        "(only object pixels score, f.F'); 'plain' every object pixel FG, clutter kept off the object")
    p.add_argument("--classify", choices=CLASSIFY_MODES, default=None,
                   help="the reported class: 'shared-pose' (CPU default) every class's mesh scored under the best "
                        "fit's camera (the paper's rule); 'separate' (--paper's default) the class whose own fit ends "
                        "lowest; both are in the result JSON")
    p.add_argument("--clutter", choices=CLUTTER_MODES, default=None, help="background score: bank mean (default) or best entry")
    p.add_argument("--feature-stride", type=int, choices=(2, 4, 8), default=None,
                   help="compare features at this stride (upsampled from the backbone's 8)")
    p.add_argument("--fix-shape", action="store_true", help="the fix-shape ablation (average latent)")
    p.add_argument("--latent-simplex", action=argparse.BooleanOptionalAction, default=None,
                   help="keep the shape latent a convex combination of the training CADs' latents (projected "
                        "after every step) instead of letting it extrapolate past them (default off: the paper)")
    p.add_argument("--optimize-principal", action="store_true")
    p.add_argument("--starts", type=int, default=None,
                   help="optimise from the N best initial poses at least 45 degrees apart (default 1)")
    p.add_argument("--flip-start", action=argparse.BooleanOptionalAction, default=None,
                   help="also fit each start's azimuth mirror (a + pi), chosen when its final loss is lower by "
                        "more than --flip-margin (twice the fits; against the search's front/back confusions; "
                        "CPU default on, --paper off)")
    p.add_argument("--flip-margin", type=float, default=None, metavar="L",
                   help="with --flip-start: a flip's fit wins only when its final loss is lower by more than L "
                        "(reconstruction loss; CPU default 0.003, --paper 0: the lower loss wins)")
    p.add_argument("--prune-top", type=int, default=None, metavar="N",
                   help="fit only the N categories with the best initial loss (CPU default 1; 0: every category, "
                        "as --paper)")
    p.add_argument("--coverage-cost", action=argparse.BooleanOptionalAction, default=None,
                   help="compare categories by their losses plus the chance gain of the pixels they cover "
                        "(ntdm.inference.coverage; the fits are unchanged; CPU default on, --paper off)")
    p.add_argument("--grid", type=_grid, default=None, metavar="AxExT",
                   help="initial pose grid: azimuths x elevations x in-plane rotations (CPU default 24x4x3, --paper "
                        "12x4x3)")
    p.add_argument("--search", choices=SEARCH_MODES, default=None,
                   help="initial search from pre-rendered maps (cached, default) or by rendering every hypothesis "
                        "for every image (direct, the reference)")
    p.add_argument("--search-dtype", choices=("float16", "float32"), default=None, help="storage of the search maps")
    p.add_argument("--search-rerank", type=int, default=None, metavar="N",
                   help="render the N best hypotheses of the cached search again as the direct search does and "
                        "rank them by those losses (default 4; 0 = the maps alone)")
    p.add_argument("--size-prior", type=float, default=None,
                   help="weight of the prior log(d/5)^2 + mean(log s'^2) against swelling fits "
                        "(CPU default 0.2, --paper 0)")
    p.add_argument("--covered-bg-cost", type=float, default=None, metavar="M",
                   help="what a pixel of the projected object costs when the background explains it better "
                        "(the 'max' rule's BG pixels score c - M; CPU default 0.3, --paper 0: Eq. 6)")
    p.add_argument("--class-bg-cost", type=float, default=None, metavar="M",
                   help="the covered-background cost under which categories are compared (the pruning after the "
                        "search, the coverage cost, the shared-pose rule); the fits keep --covered-bg-cost's "
                        "(default: the same as --covered-bg-cost)")
    p.add_argument("--converge-window", type=int, default=None,
                   help="convergence stop: window of steps (0 = always run --steps)")
    p.add_argument("--converge-tol", type=float, default=None,
                   help="convergence stop: the least improvement of the window's mean loss")
    p.add_argument("--render-threads", type=int, default=None, metavar="N",
                   help="Dr.Jit CPU threads while inferring with the Mitsuba backend (default 1, which makes the "
                        "results reproducible bit for bit; 0: all cores, whose atomic adds vary in the last bits)")


def config_from_args(args: argparse.Namespace) -> InferenceConfig:
    base = InferenceConfig() if args.paper else cpu_config()
    changes = {k: getattr(args, k) for k in ("steps", "lr", "init_batch", "latent_init", "loss_mode", "clutter",
                                             "classify", "prune_top", "feature_stride", "starts", "flip_margin",
                                             "search", "search_dtype", "search_rerank",
                                             "converge_window", "converge_tol", "size_prior", "covered_bg_cost",
                                             "class_bg_cost", "random_pool", "render_threads")
               if getattr(args, k) is not None}
    if args.render_threads == 0:
        changes["render_threads"] = None  # all cores
    if args.prune_top == 0:
        changes["prune_top"] = None  # every category
    if changes.get("loss_mode", "max") != "max" and "covered_bg_cost" not in changes:
        changes["covered_bg_cost"] = 0.0  # the default's cost exists only under Eq. 6's FG/BG rule
    if args.grid is not None:
        changes.update(zip(("n_azimuth", "n_elevation", "n_theta"), args.grid))
    if args.fix_shape:
        changes["fix_shape"] = True
    if args.latent_simplex is not None:
        changes["latent_simplex"] = bool(args.latent_simplex)
    if args.flip_start is not None:
        changes["flip_start"] = bool(args.flip_start)
    if args.coverage_cost is not None:
        changes["coverage_cost"] = bool(args.coverage_cost)
    if args.optimize_principal:
        changes["optimize_principal"] = True
    return InferenceConfig.from_dict({**base.to_dict(), **changes})


def register(subparsers) -> None:
    p = subparsers.add_parser("infer", help="pose, shape, masks and class of every image of a data folder",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="data root in NeMo layout (from `ntdm make-data`)")
    p.add_argument("--model", required=True, help="training run folder holding model.pt")
    p.add_argument("--shapes", required=True, help="shape models root ({category}/model.pt)")
    p.add_argument("--out", required=True, help="result folder (SUBSET/NAME.json + PNGs + .obj); resumed with the same settings, "
                                                    "inputs and code (else see --overwrite)")
    p.add_argument("--split", default="val",
                   help="data split: val, test, shift, shiftval (tune settings on val and shiftval, report on test "
                        "and shift)")
    p.add_argument("--subsets", type=comma_list, default=("L0",), help="comma-separated: L0,L1,L2,L3 or nuisance names")
    p.add_argument("--categories", type=comma_list, default=None)
    p.add_argument("--limit", type=int, default=None, help="at most N images per subset")
    p.add_argument("--shard", default=None, help="i/n: process every n-th image starting at i")
    p.add_argument("--no-mesh", action="store_true", help="skip the coloured .obj export")
    p.add_argument("--search-maps", default=None,
                   help="folder of the pre-rendered search maps (default MODEL/search_maps; reused across runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--workers", type=_positive, default=None,
                   help="processes inferring images side by side (default: one per core, at most "
                        f"{MAX_DEFAULT_WORKERS}, on the CPU; 1 on a GPU); each runs on threads/N torch threads, and "
                        "an image's result is the one a single process gives on as many")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--overwrite", action="store_true", help="delete this stage's outputs in OUT and recompute them (needed when OUT holds results of other settings, inputs or code)")
    add_device_argument(p)
    add_inference_args(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.inference.batch import EXIT_IMAGES_FAILED, infer_dataset, parse_shard
    from ntdm.inference.models import load_models

    if args.threads:
        set_threads(torch=args.threads)
    torch.manual_seed(args.seed)
    device = use_device(args.device, args.backend)
    workers = default_workers(device) if args.workers is None else args.workers
    trained, shapes = load_models(args.model, args.shapes, device)
    summary = infer_dataset(args.data, args.out, trained, shapes, config_from_args(args), backend=args.backend,
                            subsets=tuple(args.subsets), split=args.split, categories=args.categories,
                            shard=parse_shard(args.shard), limit=args.limit, seed=args.seed,
                            export_mesh=not args.no_mesh, progress=not args.quiet,
                            search_dir=args.search_maps or Path(args.model) / "search_maps",
                            overwrite=args.overwrite, workers=workers, model_dirs=(args.model, args.shapes))
    print(json.dumps({k: summary[k] for k in ("images_done", "images_skipped_existing", "images_failed",
                                              "mean_time_s", "wall_s")}))
    if summary["failed"]:
        for f in summary["failed"]:
            print(f"failed: {f['subset']}/{f['name']}: {f['error_type']}: {f['error']}", file=sys.stderr)
        print(f"{len(summary['failed'])} image(s) failed (status \"failed\" in their JSON, counted as wrong by "
              f"`ntdm evaluate`; a rerun tries them again); see {args.out}/summary*.json", file=sys.stderr)
        return EXIT_IMAGES_FAILED
    return 0
