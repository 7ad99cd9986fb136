"""``ntdm demo``: the whole pipeline on a small generated benchmark (see ntdm.evaluation.demo)."""
from __future__ import annotations

import argparse
from dataclasses import fields, replace


def register(subparsers) -> None:
    from ntdm.evaluation.demo import DemoSettings

    p = subparsers.add_parser("demo", help="make data, fit shapes, train, infer, evaluate (about 15 min on CPU)",
                              description=__doc__)
    p.add_argument("--out", default="runs/demo", help="output folder (resumed when it exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    for f in fields(DemoSettings):
        if f.type in ("int", "float", "str"):
            p.add_argument("--" + f.name.replace("_", "-"), type={"int": int, "float": float, "str": str}[f.type],
                           default=None, help=f"default {f.default}")
        elif f.type == "tuple[str, ...]":
            p.add_argument("--" + f.name.replace("_", "-"), type=_names, default=None,
                           help=f"comma-separated, default {','.join(f.default) or 'none'}")
    p.add_argument("--compare", action="store_true",
                   help="also the feed-forward baselines, the Table-3 ablations and the other backend")
    p.set_defaults(func=main)


def _names(text: str) -> tuple[str, ...]:
    return tuple(x for x in text.split(",") if x)


def main(args: argparse.Namespace) -> int:
    import torch

    from ntdm.evaluation.demo import DemoSettings, run_demo
    from ntdm.evaluation.tables import occlusion_table

    torch.set_num_threads(max(1, torch.get_num_threads()))
    changes = {f.name: getattr(args, f.name) for f in fields(DemoSettings) if getattr(args, f.name, None) is not None}
    changes["compare"] = bool(args.compare)
    res = run_demo(args.out, args.seed, replace(DemoSettings(), **changes), progress=not args.quiet)
    print(occlusion_table(res["metrics"]))
    print("stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in res["times_s"].items()))
    for k, v in res["paths"].items():
        print(f"{k:>8}: {v}")
    return 0
