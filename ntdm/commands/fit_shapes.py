"""``ntdm fit-shapes CAD_DIR --out MODEL``: learn deformable meshes from CAD models (ntdm.geometry).

CAD_DIR is one category folder (``CAD/car/01.off, 02.off, ...``) or a root with one folder per
category. MODEL receives ``{category}/model.pt + config.json``, ``{category}/fitted/NAME.obj``,
``{category}/report.json`` and ``report.json`` (Chamfer distance relative to each CAD mesh's
bounding-box diagonal, flipped/collapsed faces, time). Re-running with the same settings, CAD
files and code resumes: finished categories are kept, an interrupted one continues from its
checkpoint; anything else stops naming what changed, and --overwrite refits.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import fields

from ntdm.geometry.fitting import ShapeFitConfig, fit_shapes


def register(subparsers) -> None:
    p = subparsers.add_parser("fit-shapes", help="fit deformable meshes to CAD models", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cad_dir", metavar="CAD_DIR", help="category folder of meshes, or a root of category folders")
    p.add_argument("--out", required=True, metavar="MODEL", help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true",
                   help="the demo setting (ShapeFitConfig.fast: level-3 template, 150 steps, narrower MLP); "
                        "explicit options override it")
    for f in fields(ShapeFitConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=None,
                       help=f"default {f.default} ({ShapeFitConfig.fast().__dict__[f.name]} with --fast)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="delete this stage's outputs in MODEL and recompute them (needed when MODEL holds results of other settings, inputs or code)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    overrides = {f.name: getattr(args, f.name) for f in fields(ShapeFitConfig) if getattr(args, f.name) is not None}
    config = ShapeFitConfig.fast(**overrides) if args.fast else ShapeFitConfig(**overrides)
    report = fit_shapes(args.cad_dir, args.out, config, seed=args.seed, progress=not args.quiet,
                        overwrite=args.overwrite)
    print(json.dumps({"time_s": round(report["time_s"], 2),
                      "meshes": [{k: m[k] for k in ("category", "name", "chamfer_rel", "flipped_faces")}
                                 for m in report["meshes"]]}, indent=1))
    return 0
