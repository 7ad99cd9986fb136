"""Test-session set-up shared by every test module.

`make test` runs the suite on pytest-xdist workers (one per core). Each worker then gets one torch
thread and one Dr.Jit thread: two workers with a full thread pool each would oversubscribe the
cores, and both OpenMP's and Dr.Jit's pools spin while they wait, which made renders tens of times
slower when processes contended. A plain `pytest` run (no workers) keeps the default pools.
Tests that need a particular thread count (tests/test_determinism.py) still set it themselves.
"""
import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Inherited by the CLI subprocesses that tests start: OpenMP reads it at start-up.
    os.environ["OMP_NUM_THREADS"] = "1"
    import drjit as dr
    import torch

    torch.set_num_threads(1)
    dr.set_thread_count(1)

# The files that take most of the suite's time (about 40-60 s each here, a third of the total),
# scheduled first: the workers take whole files in collection order, and a slow file collected
# last would leave one worker running it alone at the end.
SLOW_FIRST = ("test_demo.py", "test_demo_compare.py", "test_cli_end_to_end.py", "test_search_maps.py",
              "test_inference.py", "test_training_loop.py")


def pytest_collection_modifyitems(config, items) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its order
