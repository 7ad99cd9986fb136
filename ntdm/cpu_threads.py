"""CPU threads of both engines, set from Python: torch's intra-op pool and Dr.Jit's.

The command line sets them with ``--threads`` and ``--render-threads``; a script does it here::

    import ntdm
    ntdm.set_threads(1)                       # torch and Dr.Jit on one thread each, from now on
    with ntdm.threads(torch=1, drjit=None):   # or only inside a block (None: leave that pool)
        ...

Why a script wants it: Dr.Jit's workers spin for a while after each kernel, and a two-thread
torch op issued meanwhile waits for its second core, so a render loop on a small CPU runs faster
with one torch thread (docs/decisions/014-torch-one-thread-in-render-loops.md); the soft raster
on a loaded machine likewise. One Dr.Jit thread makes the Mitsuba backend's gradients
reproducible bit for bit (docs/decisions/009-one-drjit-thread-in-inference.md). Dr.Jit's pool
exists only on the CPU (``llvm_ad_rgb``); setting it loads Mitsuba through :mod:`ntdm.variant`.
"""
from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import torch as _torch

from ntdm.renderer import drjit_threads, torch_threads


def _count(name: str, n: int | None) -> int | None:
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ValueError(f"{name}: expected None or an integer >= 1, got {n!r}")
    return n


def set_threads(n: int | None = None, *, torch: int | None = None, drjit: int | None = None) -> None:
    """Set the CPU threads of torch and of Dr.Jit for the rest of the process.

    Args:
        n: threads for both pools (a shorthand; ``torch`` / ``drjit`` override it).
        torch: torch's intra-op threads (``torch.set_num_threads``); None leaves them.
        drjit: Dr.Jit's CPU thread pool (``drjit.set_thread_count``); None leaves it, so Mitsuba
            is not loaded.
    """
    t, d = _resolve(n, torch, drjit)
    if t is not None:
        _torch.set_num_threads(t)
    if d is not None:
        _drjit().set_thread_count(d)


@contextmanager
def threads(n: int | None = None, *, torch: int | None = None, drjit: int | None = None) -> Iterator[None]:
    """Run a block with these CPU threads (as :func:`set_threads`), each pool restored after."""
    t, d = _resolve(n, torch, drjit)
    with ExitStack() as stack:
        stack.enter_context(torch_threads(t))
        stack.enter_context(drjit_threads(d))
        yield


def get_threads() -> dict[str, int | None]:
    """``{"torch": n, "drjit": n}``: the current pools (``drjit`` None while Mitsuba is not loaded)."""
    import sys

    dr = sys.modules.get("drjit")
    return {"torch": _torch.get_num_threads(), "drjit": dr.thread_count() if dr is not None else None}



def _resolve(n: int | None, t: int | None, d: int | None) -> tuple[int | None, int | None]:
    n = _count("n", n)
    return _count("torch", t if t is not None else n), _count("drjit", d if d is not None else n)


def _drjit():
    from ntdm.variant import mitsuba

    mitsuba()  # points Dr.Jit at a libLLVM >= 16 before its first import
    import drjit as dr

    return dr
