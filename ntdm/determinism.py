"""Bit-for-bit repeatable runs on the CPU.

Several torch kernels the pipeline relies on (``index_add``/``index_put`` with repeated indices,
in the image-to-surface scatter and the soft rasteriser, and their backward passes) sum in an
order that depends on thread scheduling when they run on several threads, so two runs with the
same seed drift apart from the first training steps on. torch's deterministic mode picks the
order-fixed implementations, at a small cost in time (``docs/decisions/024-deterministic-training.md``).
"""
from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

import torch


def _set_mode(enabled: bool, warn_only: bool = False) -> None:
    """``torch.use_deterministic_algorithms(enabled, warn_only=...)`` without importing
    torch._inductor: torch's function imports it (a second of every fresh process's first
    inference or training: docs/decisions/036-fresh-process-start-up.md) only to copy the flag
    into inductor's config, which matters to compiled graphs; the flag is copied there when
    inductor is already imported, and torch's own function runs where its private setter is
    missing."""
    setter = getattr(torch._C, "_set_deterministic_algorithms", None)
    if setter is None:
        torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
        return
    if "torch._inductor.config" in sys.modules:
        sys.modules["torch._inductor.config"].deterministic = enabled
    setter(enabled, warn_only=warn_only)


@contextlib.contextmanager
def deterministic(enabled: bool = True) -> Iterator[None]:
    """Run the block with torch's deterministic algorithms on (``enabled``) or off, as
    ``torch.use_deterministic_algorithms`` sets them; the previous mode is restored afterwards, so
    a library call does not change the caller's global setting."""
    before = torch.are_deterministic_algorithms_enabled()
    before_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    _set_mode(enabled)
    try:
        yield
    finally:
        _set_mode(before, warn_only=before_warn)
