"""``ntdm gradcheck``: vertex and pose gradients of a renderer against central finite differences.

The command line of ntdm.experiments.gradcheck (the problem, the parameters and the check are
documented there): per parameter the analytic gradient and its standard error over
``--grad-seeds`` estimates, the central difference over ``--fd-seeds`` estimates at ``--fd-spp``,
and their relative error; ``--json`` writes them. ``ntdm render-check`` is the one-gradient
smoke test beside it.
"""
from __future__ import annotations

import argparse


def register(subparsers) -> None:
    from ntdm.experiments.gradcheck import PARAMS

    p = subparsers.add_parser("gradcheck", help="renderer gradients against central finite differences",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backend", default="mitsuba", choices=["mitsuba", "raster"])
    p.add_argument("--json", help="write the results here")
    p.add_argument("--params", default=",".join(PARAMS), help="comma-separated subset of " + ",".join(PARAMS))
    p.add_argument("--loss", default="features", choices=["features", "similarity"])
    p.add_argument("--constant", action="store_true", help="a constant texture instead of a textured one")
    p.add_argument("--height", type=int, default=32)
    p.add_argument("--width", type=int, default=40)
    p.add_argument("--level", type=int, default=3, help="icosphere level of the mesh")
    p.add_argument("--channels", type=int, default=8)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--sppp", type=float, default=8)
    p.add_argument("--grad-seeds", type=int, default=8)
    p.add_argument("--fd-spp", type=int, default=256)
    p.add_argument("--fd-seeds", type=int, default=2)
    p.add_argument("--step", type=float, default=2e-2)
    p.add_argument("--grad-nodes", type=int, default=1,
                   help="> 1: compare the mean gradient over [-step, step] (trapezoid, this many nodes)")
    p.add_argument("--no-silhouette", action="store_true", help="mitsuba: drop the silhouette term (sppp=0)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="torch device / Mitsuba variant (default: cuda when torch sees a GPU)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ntdm.commands import comma_list
    from ntdm.experiments.gradcheck import Problem, run
    from ntdm.io import write_json
    from ntdm.threads import set_threads

    set_threads(torch=1)
    problem = Problem(height=args.height, width=args.width, level=args.level, channels=args.channels,
                      textured=not args.constant, loss=args.loss, seed=args.seed)
    out = run(args.backend, problem, list(comma_list(args.params)), spp=args.spp,
              sppp=0 if args.no_silhouette else args.sppp, grad_seeds=args.grad_seeds, fd_spp=args.fd_spp,
              fd_seeds=args.fd_seeds, step=args.step, grad_nodes=args.grad_nodes, device=args.device)
    print(f"max rel_err {100 * out['max_rel_err']:.2f} %")
    if args.json:
        write_json(args.json, out)
    return 0
