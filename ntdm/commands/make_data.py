"""``ntdm make-data OUT``: generate the offline PASCAL3D+-style benchmark (ntdm.data.generate)."""
from __future__ import annotations

import argparse
import json

from ntdm.commands import comma_list
from ntdm.data.generate import NUISANCES, Settings, generate
from ntdm.extras import require


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size: expected HxW such as 192x256, got {text!r}") from None
    return h, w


def register(subparsers) -> None:
    d = Settings()
    p = subparsers.add_parser("make-data", help="generate the offline PASCAL3D+-style benchmark",
                              description=__doc__)
    p.add_argument("out", help="output folder (CAD/, train/, val/, test/, shift/, shiftval/, manifest.json); an existing one is resumed (same settings and code; more images may be asked)")
    p.add_argument("--categories", type=comma_list, default=d.categories, help="comma-separated PASCAL3D+ categories")
    p.add_argument("--per-category", type=int, default=d.per_category, help="training images per category")
    p.add_argument("--levels", type=comma_list, default=d.levels, help="validation occlusion levels, e.g. L0,L1,L2,L3")
    p.add_argument("--val-per-level", type=int, default=d.val_per_level,
                   help="validation images per category (each is written in every level)")
    p.add_argument("--nuisances", type=comma_list, default=d.nuisances,
                   help=f"OOD subsets among {','.join(NUISANCES)} ('' for none)")
    p.add_argument("--val-per-nuisance", type=int, default=d.val_per_nuisance)
    p.add_argument("--test-per-level", type=int, default=d.test_per_level,
                   help="held-out test images per category (each in every level): tune on val, report on test")
    p.add_argument("--test-per-nuisance", type=int, default=d.test_per_nuisance)
    p.add_argument("--shift-per-level", type=int, default=d.shift_per_level,
                   help="domain-shift images per category (each in every level; a second image pipeline): report only")
    p.add_argument("--shiftval-per-level", type=int, default=d.shiftval_per_level,
                   help="domain-shift choice images per category (each in every level), from other seeds")
    p.add_argument("--instances", type=int, default=d.instances, help="training CAD instances per subtype")
    p.add_argument("--heldout-instances", type=int, default=d.heldout_instances,
                   help="more CAD instances per subtype, kept for the OOD 'shape' subset")
    p.add_argument("--heldout-subtypes", type=int, default=d.heldout_subtypes,
                   help="subtypes kept for the OOD 'subtype' subset (the catalogue's last ones)")
    p.add_argument("--train-subtypes", type=int, default=d.train_subtypes,
                   help="use only the first N training subtypes of each category (default: all)")
    p.add_argument("--size", type=_size, default=(d.height, d.width), help="crop size HxW")
    p.add_argument("--focal", type=float, default=d.focal, help="crop focal length in pixels (viewport * focal)")
    p.add_argument("--principal-jitter", type=float, default=d.principal_jitter)
    p.add_argument("--spp", type=int, default=d.spp, help="path-tracer samples per pixel")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="delete this stage's outputs in OUT and recompute them (needed when OUT holds results of other settings, inputs or code)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    require("data", "ntdm make-data")
    settings = Settings(
        categories=args.categories, per_category=args.per_category, levels=args.levels,
        val_per_level=args.val_per_level, nuisances=args.nuisances, val_per_nuisance=args.val_per_nuisance,
        test_per_level=args.test_per_level, test_per_nuisance=args.test_per_nuisance,
        shift_per_level=args.shift_per_level, shiftval_per_level=args.shiftval_per_level, instances=args.instances,
        heldout_instances=args.heldout_instances, heldout_subtypes=args.heldout_subtypes,
        train_subtypes=args.train_subtypes, height=args.size[0], width=args.size[1], focal=args.focal, principal_jitter=args.principal_jitter, spp=args.spp, seed=args.seed,
    )
    manifest = generate(args.out, settings, workers=args.workers, progress=not args.quiet,
                        overwrite=args.overwrite)
    print(json.dumps({k: manifest[k] for k in ("renders", "skipped", "images_written", "seconds",
                                               "images_per_second", "occlusion_ratio_range")}))
    return 0
