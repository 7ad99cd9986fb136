"""What every example shares: its command line (--out, --small, --seed), seeding, and saving a figure."""
from __future__ import annotations

import argparse
import json
import random
from pathlib import Path


def parser(doc: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("examples_out"), help="folder for the figure and the JSON")
    p.add_argument("--small", action="store_true", help="the smoke test's size: smaller images, fewer steps")
    p.add_argument("--seed", type=int, default=0)
    return p


def seed_everything(seed: int) -> None:
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def figure():
    """matplotlib's pyplot on the file-only backend (the `plots` extra)."""
    from ntdm.extras import require

    require("plots", "the examples' figures")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, out: Path, name: str, numbers: dict) -> Path:
    """Write ``out/name.png`` (the figure) and ``out/name.json`` (the numbers the example printed)."""
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{name}.png"
    fig.savefig(png, dpi=100, bbox_inches="tight")
    (out / f"{name}.json").write_text(json.dumps(numbers, indent=1) + "\n")
    print(f"wrote {png} and {name}.json")
    return png
