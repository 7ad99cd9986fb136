"""Several training processes (``torchrun``): the process group, rank helpers and reductions.

Every process takes a contiguous share of each global batch (:func:`share`); the texture sums
are all-reduced and the background features all-gathered in rank order (:class:`Distributed`),
so every process holds the same state. Without ``torchrun`` all of this is one process and the
reductions are the identity.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import Tensor


class Distributed:
    """rank / world size of the process group (a single process when torchrun is not used)."""

    def __init__(self):
        import torch.distributed as dist

        self.dist = dist
        self.active = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.active else 0
        self.world = dist.get_world_size() if self.active else 1

    def all_reduce(self, t: Tensor) -> Tensor:
        if self.active:
            self.dist.all_reduce(t)
        return t

    def all_gather(self, obj) -> list:
        if not self.active:
            return [obj]
        out = [None] * self.world
        self.dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.active:
            self.dist.barrier()


@contextmanager
def process_group(device: torch.device) -> Iterator[torch.device]:
    """Under ``torchrun`` (``WORLD_SIZE`` > 1) with no process group yet: start one for the block
    (nccl on CUDA, each process on the GPU of its ``LOCAL_RANK``; gloo on CPU) and destroy it
    after, also after an error, so that no process exits with the group's threads still running
    (gloo's then abort the interpreter's exit: "terminate called without an active exception").
    A group the caller started is left to the caller. Yields the device this process trains on
    (``device`` unless that is CUDA under torchrun)."""
    started = False
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not torch.distributed.is_initialized():
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
        started = True
    try:
        yield device
    finally:
        if started and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def share(idx: list[int], ddp: Distributed) -> list[int]:
    """This process's contiguous share of a global batch."""
    return [idx[int(j)] for j in torch.tensor_split(torch.arange(len(idx)), ddp.world)[ddp.rank]]
