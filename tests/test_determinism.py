"""Same seed, same result: training (and the torch deterministic mode it runs under) on two threads.

With several intra-op threads, torch's ``index_add`` / indexing backward sum repeated indices in
a scheduling-dependent order, so without deterministic mode two identical training runs differ
after a few steps (measured: losses from step 3 on, backbone weights by 3e-3 after two epochs).
The runs here use two threads on purpose (the rest of the suite uses one).
"""
import torch
from test_training_loop import config, scene

from ntdm.determinism import deterministic
from ntdm.training import train


def _train_twice(tmp_path, threads: int):
    tr, va, shapes = scene()
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        states = []
        for run in ("a", "b"):
            train(None, None, tmp_path / run, config(epochs=2), train_set=tr, val_set=va, shape_models=shapes,
                  progress=False)
            states.append(torch.load(tmp_path / run / "checkpoint.pt", weights_only=False))
    finally:
        torch.set_num_threads(before)
    return states


def test_two_training_runs_on_two_threads_are_bit_identical(tmp_path):
    a, b = _train_twice(tmp_path, threads=2)
    assert [e["loss"] for e in a["log"]] == [e["loss"] for e in b["log"]]
    for k in a["backbone"]:
        assert torch.equal(a["backbone"][k], b["backbone"][k]), k
    assert torch.equal(a["textures"]["theta"], b["textures"]["theta"])
    assert torch.equal(a["background"]["bank"], b["background"]["bank"])


def test_deterministic_restores_the_callers_mode():
    assert not torch.are_deterministic_algorithms_enabled()
    with deterministic():
        assert torch.are_deterministic_algorithms_enabled()
    assert not torch.are_deterministic_algorithms_enabled()


def test_deterministic_restores_warn_only_and_an_enabled_mode():
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        with deterministic(False):
            assert not torch.are_deterministic_algorithms_enabled()
        assert torch.are_deterministic_algorithms_enabled() and torch.is_deterministic_algorithms_warn_only_enabled()
        with deterministic():
            assert not torch.is_deterministic_algorithms_warn_only_enabled()  # errors, not warnings, inside
        assert torch.is_deterministic_algorithms_warn_only_enabled()
    finally:
        torch.use_deterministic_algorithms(False)


def test_deterministic_sets_the_mode_without_importing_inductor():
    # torch's own setter imports torch._inductor (decision 036: 1.2 s of a fresh process); ours must not, and
    # must still set the C-level flag the kernels read (are_deterministic_algorithms_enabled).
    import subprocess
    import sys

    code = ("import sys, torch\nfrom ntdm.determinism import deterministic\nwith deterministic():\n"
            "    print(torch.are_deterministic_algorithms_enabled())\n"
            "print(torch.are_deterministic_algorithms_enabled(), 'torch._inductor' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "False", "False"]
