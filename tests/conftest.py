"""Test-session set-up shared by every test module.

`make test` runs the suite on pytest-xdist workers (one per core). Each worker then gets one torch
thread and one Dr.Jit thread: two workers with a full thread pool each would oversubscribe the
cores, and both OpenMP's and Dr.Jit's pools spin while they wait, which made renders tens of times
slower when processes contended. A plain `pytest` run (no workers) keeps the default pools.
Tests that need a particular thread count (tests/test_determinism.py) still set it themselves.

Every test starts from random states seeded by its own node id (:func:`seeded`): an input drawn
with ``torch.rand``, ``np.random`` or ``random`` without a generator of its own is the same in
every run, on every machine, whichever tests ran before it in the process.
"""
import os
import random
import zlib

import numpy as np
import pytest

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


@pytest.fixture(autouse=True)
def seeded(request):
    """Seed torch, numpy's global generator and ``random`` from the test's node id (crc32)."""
    import torch

    seed = zlib.crc32(request.node.nodeid.encode())
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)
    return seed
