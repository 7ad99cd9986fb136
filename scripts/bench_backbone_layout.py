"""Training time of the backbone in channels-last against the default memory layout, on a finished demo.

    python scripts/bench_backbone_layout.py --demo runs/demo [--pairs 2] [--json out.json]

Runs, alternately for each layout (``ntdm.features.backbone.ResNetExt.channels_last``), one epoch
of the demo's NTDM training (``ntdm.training.train`` with the demo's ``TrainConfig``, epochs = 1)
and one epoch of its joint feed-forward baseline (``train_feedforward(..., "pose+class")``), on the
demo's data and shape models, into a temporary folder. Prints a table of the wall seconds per run
(NTDM: the training loop alone, without the G-buffers and the metrics; baseline: the whole call)
and the ratio channels-last / default per pair, and writes them as JSON. Run it alone on the
machine: pairs taken while other jobs run are not comparable.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"), help="a finished `ntdm demo` folder")
    ap.add_argument("--pairs", type=int, default=2, help="alternated (default, channels-last) pairs per task")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    for sub in ("data", "shapes"):
        if not (args.demo / sub).is_dir():
            raise SystemExit(f"{args.demo / sub}: missing; run `ntdm demo --out {args.demo}` first")

    from ntdm.baselines import train_feedforward
    from ntdm.demo import DemoSettings
    from ntdm.features.backbone import ClassifierTrunk, ResNetExt
    from ntdm.training import train

    s = DemoSettings()
    data, shapes = args.demo / "data", args.demo / "shapes"

    def ntdm_epoch(out: Path) -> float:
        return float(train(data, shapes, out, s.train_config(0, epochs=1), categories=list(s.categories),
                           progress=False)["train_seconds"])

    def baseline_epoch(out: Path) -> float:
        t = time.perf_counter()
        train_feedforward(data, out, "pose+class", epochs=1, categories=list(s.categories), seed=0, progress=False)
        return time.perf_counter() - t

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task, run in (("NTDM training epoch", ntdm_epoch), ("Res-Pose+Class epoch", baseline_epoch)):
            for pair in range(args.pairs):
                seconds = {}
                for channels_last in (False, True):
                    ResNetExt.channels_last = ClassifierTrunk.channels_last = channels_last
                    seconds[channels_last] = run(Path(tmp) / f"{task[:4]}_{pair}_{channels_last}")
                rows.append({"task": task, "pair": pair, "default_s": seconds[False], "channels_last_s": seconds[True],
                             "ratio": seconds[True] / seconds[False]})
                print(f"{task:22s} pair {pair}: default {seconds[False]:6.1f} s  channels-last "
                      f"{seconds[True]:6.1f} s  ratio {seconds[True] / seconds[False]:.2f}", flush=True)
    ResNetExt.channels_last = ClassifierTrunk.channels_last = True
    summary = {task: statistics.median(r["ratio"] for r in rows if r["task"] == task)
               for task in dict.fromkeys(r["task"] for r in rows)}
    print("\n| task | default s | channels-last s | ratio |\n| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['task']} (pair {r['pair']}) | {r['default_s']:.1f} | {r['channels_last_s']:.1f} | {r['ratio']:.2f} |")
    print("median ratio: " + ", ".join(f"{k} {v:.2f}" for k, v in summary.items()))
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "median_ratio": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
