"""Wall time of ``ntdm --help`` and ``ntdm COMMAND --help``: the median of 5 fresh processes each.

    python scripts/bench_cli.py [--repeats 5] [--json cli_help.json]

Each command is timed first with an empty help cache (its parser built, which imports what the
parser's defaults come from) and then ``--repeats`` times with the cache filled (what a user sees
from the second call on). Prints a table and writes the rows as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def wall(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from ntdm.cli import COMMANDS

    ntdm = [sys.executable, "-m", "ntdm.cli"]
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NTDM_CACHE_DIR": cache, "COLUMNS": "100"}
        for name in [None, *COMMANDS]:
            cmd = ntdm + ([name] if name else []) + ["--help"]
            cold = wall(cmd, env)
            times = [wall(cmd, env) for _ in range(args.repeats)]
            rows.append({"command": "ntdm " + (f"{name} " if name else "") + "--help", "first_s": round(cold, 3),
                         "median_s": round(statistics.median(times), 3), "times_s": [round(t, 3) for t in times]})
    print(f"| command | first call (empty cache) s | median of {args.repeats} s |\n|---|---|---|")
    for r in rows:
        print(f"| `{r['command']}` | {r['first_s']:.2f} | {r['median_s']:.2f} |")
    if args.json:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        args.json.write_text(json.dumps({"rows": rows, "repeats": args.repeats, "python": sys.version.split()[0],
                                         "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                                         "load_1min": load, "date": time.strftime("%Y-%m-%d")}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
