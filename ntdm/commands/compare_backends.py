"""``ntdm compare-backends``: forward agreement, gradient fidelity and speed of the two renderers.

Writes OUT/comparison.json, OUT/comparison.md and plots (ntdm.experiments.compare_backends); finished
scenes are kept in OUT/scenes and reused when the command is run again with the same settings and
code; other settings stop naming what changed, and --overwrite recomputes.
"""
from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (resumed when it exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--poses", type=int, default=None, help="poses per mesh (default 2)")
    p.add_argument("--mitsuba-fd-spp", type=int, default=None, help="spp of the Mitsuba FD reference (default 256)")
    p.add_argument("--mitsuba-estimates", type=int, default=None, help="Mitsuba gradient estimates averaged (default 4)")
    p.add_argument("--shifts", type=int, default=None, help="sub-pixel shifts in the sigma sweep (default 4)")
    p.add_argument("--speed-reps", type=int, default=None, help="timed repetitions per backend (default 7)")
    p.add_argument("--raster", default="{}", help='raster settings as JSON, e.g. \'{"sigma": 0.5}\'')
    p.add_argument("--mitsuba", default="{}", help='mitsuba settings as JSON, e.g. \'{"spp": 16}\'')
    p.add_argument("--settings", default="{}",
                   help='any other CompareSettings fields as JSON (image size, channels, sigmas, ...), e.g. '
                        '\'{"height": 24, "width": 30, "sigmas": [0.2, 1.0]}\'')
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--overwrite", action="store_true", help="delete this stage's outputs in OUT and recompute them (needed when OUT holds results of other settings, inputs or code)")


def register(subparsers) -> None:
    p = subparsers.add_parser("compare-backends", help="compare the Mitsuba and raster backends",
                              description=__doc__)
    add_arguments(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from dataclasses import fields, replace

    from ntdm.experiments.compare_backends import CompareSettings, compare_backends
    from ntdm.experiments.report import markdown_report
    from ntdm.threads import set_threads

    set_threads(torch=max(1, args.threads))
    try:
        raster, mitsuba, other = json.loads(args.raster), json.loads(args.mitsuba), json.loads(args.settings)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--raster/--mitsuba/--settings: expected a JSON object of settings ({exc})") from None
    if not all(isinstance(x, dict) for x in (raster, mitsuba, other)):
        raise ValueError("--raster/--mitsuba/--settings: expected a JSON object of settings, e.g. '{\"sigma\": 0.5}'")
    known = {f.name for f in fields(CompareSettings)} - {"raster", "mitsuba"}
    unknown = sorted(set(other) - known)
    if unknown:
        raise ValueError(f"--settings: unknown CompareSettings field(s) {unknown}; expected any of {sorted(known)}")
    if "sigmas" in other:
        other["sigmas"] = tuple(other["sigmas"])
    changes = {k: v for k, v in (("poses", args.poses), ("mitsuba_fd_spp", args.mitsuba_fd_spp),
                                 ("mitsuba_estimates", args.mitsuba_estimates), ("shifts", args.shifts),
                                 ("speed_reps", args.speed_reps)) if v is not None}
    st = replace(CompareSettings(), raster=raster, mitsuba=mitsuba, **{**other, **changes})
    report = compare_backends(args.out, args.seed, st, progress=not args.quiet, overwrite=args.overwrite)
    print(markdown_report(report))
    return 0
