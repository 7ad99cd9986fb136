"""Runs an example at its small size and returns the numbers it printed (tests/test_example_*.py)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, out: Path, *extra: str) -> dict:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    numbers = module.main(["--small", "--out", str(out), *extra])
    assert (out / f"{name}.png").stat().st_size > 1000
    return numbers
