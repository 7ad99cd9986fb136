"""``ntdm render-check``: render a deformed sphere's neural features and check one gradient.

The command line of ntdm.experiments.render_check: a smooth random unit-feature texture on a
randomly deformed 2562-vertex sphere (7 view bins) rendered with the Mitsuba backend, the autograd
dL/dscale of ``L = sum(w * features) + sum(mask)`` against a central finite difference, and
``features.png``, ``mask.png``, ``gradient.png``, ``summary.json`` in ``--out``.
"""
from __future__ import annotations

import argparse
import os


def _run(args: argparse.Namespace) -> int:
    from ntdm.experiments.render_check import render_check
    from ntdm.threads import set_threads

    set_threads(torch=max(1, min(2, os.cpu_count() or 1)))
    s = render_check(args.out, seed=args.seed, height=args.height, width=args.width, channels=args.channels,
                     spp=args.spp, sppp=args.sppp)
    d = s["dL_dscale"]
    print(f"rendered a {s['vertices']}-vertex deformed sphere, {s['channels']} feature channels x 7 view bins, "
          f"{s['image'][0]}x{s['image'][1]} px, {s['spp']} interior + {s['sppp']} silhouette spp "
          f"(forward+backward {s['render_fwd_bwd_s']} s, coverage {s['coverage_pixels']:.1f} px)")
    print(f"gradient check dL/dscale: autograd {d['grad']:.6g}, central FD {d['fd']:.6g} "
          f"(h={s['step']}, {s['fd_spp']} spp), relative error {100 * d['rel_err']:.2f} %")
    print(f"wrote {', '.join(s['files'])} and summary.json to {args.out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("render-check", help="render a deformed sphere's features and check one gradient",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height", type=int, default=80)
    p.add_argument("--width", type=int, default=100)
    p.add_argument("--channels", type=int, default=16)
    p.add_argument("--spp", type=int, default=16, help="interior samples per pixel")
    p.add_argument("--sppp", type=float, default=8, help="silhouette samples per pixel (fractions allowed)")
    p.set_defaults(func=_run)
