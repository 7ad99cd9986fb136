"""The one place that sets thread counts: torch's intra-op threads and Dr.Jit's CPU thread pool.

:class:`set_threads` sets them now and, used as a context manager, restores what they were on
exit::

    ntdm.set_threads(torch=2)                  # from now on
    with ntdm.set_threads(torch=1, drjit=1):   # inside only
        ...

Why they matter here: one Dr.Jit thread makes the Mitsuba backend's CPU gradients reproducible
bit for bit (Dr.Jit adds a gather's gradients with atomic scatter-adds, whose float order
otherwise follows the threads' timing); and on the CPU the Mitsuba backend's render loops run
torch on one thread, because Dr.Jit's workers keep spinning after each kernel and a small
multi-threaded torch op issued then waits for a core (``Renderer.loop_threads``; the numbers:
``docs/decisions/014-torch-one-thread-in-render-loops.md``). Dr.Jit is
imported only when a Dr.Jit count is given (after ntdm.variant locates libLLVM).
"""
from __future__ import annotations

import torch as _torch


def _drjit():
    from ntdm.variant import mitsuba

    mitsuba()
    import drjit as dr

    return dr


class set_threads:  # noqa: N801 - a function to the user, a class for its context-manager form
    """Set torch's intra-op threads to ``torch`` and Dr.Jit's CPU thread pool to ``drjit`` (None:
    leave that one as it is); as a context manager, restore both on exit (also after an error).

    Args:
        torch: torch intra-op threads (``torch.set_num_threads``), >= 1, or None.
        drjit: Dr.Jit's CPU threads (``drjit.set_thread_count``; the Mitsuba backend's LLVM
            variant), >= 1, or None. No effect on the CUDA variant.
    """

    def __init__(self, torch: int | None = None, drjit: int | None = None) -> None:
        for name, n in (("torch", torch), ("drjit", drjit)):
            if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
                raise ValueError(f"set_threads: {name}: expected a positive int or None, got {n!r}")
        self._torch_before = self._drjit_before = None
        if torch is not None and torch != _torch.get_num_threads():
            self._torch_before = _torch.get_num_threads()
            _torch.set_num_threads(torch)
        if drjit is not None:
            dr = _drjit()
            self._drjit_before = dr.thread_count()
            dr.set_thread_count(drjit)

    def __enter__(self) -> set_threads:
        return self

    def __exit__(self, *exc) -> None:
        if self._torch_before is not None:
            _torch.set_num_threads(self._torch_before)
        if self._drjit_before is not None:
            _drjit().set_thread_count(self._drjit_before)
