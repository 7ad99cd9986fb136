#!/usr/bin/env python
"""Vertex/pose gradients of a renderer against central finite differences, per parameter.

The command line of ntdm.experiments.gradcheck (the problem, the parameters and the check are
documented there):

    python scripts/gradcheck.py --backend mitsuba --json out.json
"""
from __future__ import annotations

import argparse
import sys

import torch

from ntdm.experiments.gradcheck import PARAMS, Problem, run
from ntdm.io import write_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", default="mitsuba", choices=["mitsuba", "raster"])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--params", default=",".join(PARAMS), help="comma-separated subset of " + ",".join(PARAMS))
    ap.add_argument("--loss", default="features", choices=["features", "similarity"])
    ap.add_argument("--constant", action="store_true", help="a constant texture instead of a textured one")
    ap.add_argument("--height", type=int, default=32)
    ap.add_argument("--width", type=int, default=40)
    ap.add_argument("--level", type=int, default=3, help="icosphere level of the mesh")
    ap.add_argument("--channels", type=int, default=8)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--sppp", type=float, default=8)
    ap.add_argument("--grad-seeds", type=int, default=8)
    ap.add_argument("--fd-spp", type=int, default=256)
    ap.add_argument("--fd-seeds", type=int, default=2)
    ap.add_argument("--step", type=float, default=2e-2)
    ap.add_argument("--grad-nodes", type=int, default=1,
                    help="> 1: compare the mean gradient over [-step, step] (trapezoid, this many nodes)")
    ap.add_argument("--no-silhouette", action="store_true", help="mitsuba: drop the silhouette term (sppp=0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                    help="torch device / Mitsuba variant (default: cuda when torch sees a GPU)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    problem = Problem(height=a.height, width=a.width, level=a.level, channels=a.channels, textured=not a.constant,
                      loss=a.loss, seed=a.seed)
    params = [s for s in a.params.split(",") if s]
    out = run(a.backend, problem, params, spp=a.spp, sppp=0 if a.no_silhouette else a.sppp,
              grad_seeds=a.grad_seeds, fd_spp=a.fd_spp, fd_seeds=a.fd_seeds, step=a.step, grad_nodes=a.grad_nodes,
              device=a.device)
    print(f"max rel_err {100 * out['max_rel_err']:.2f} %")
    if a.json:
        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
