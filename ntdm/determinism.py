"""Bit-for-bit repeatable runs on the CPU.

Several torch kernels the pipeline relies on (``index_add``/``index_put`` with repeated indices,
in the image-to-surface scatter and the soft rasteriser, and their backward passes) sum in an
order that depends on thread scheduling when they run on several threads, so two runs with the
same seed drift apart from the first training steps on. torch's deterministic mode picks the
order-fixed implementations, at a small cost in time (``docs/decisions/024-deterministic-training.md``).
"""
from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def deterministic(enabled: bool = True) -> Iterator[None]:
    """Run the block with ``torch.use_deterministic_algorithms(enabled)``; the previous mode is
    restored afterwards, so a library call does not change the caller's global setting."""
    before = torch.are_deterministic_algorithms_enabled()
    before_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(enabled)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=before_warn)
