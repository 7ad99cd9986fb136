"""Batching helpers of the backends: a call's batch size, its elements, and their outputs joined."""
from __future__ import annotations

import torch
from torch import Tensor

from ntdm.camera import Camera


def batch_size(verts: Tensor, camera: Camera) -> int | None:
    """B when verts [B, V, 3] or the camera (batch shape [B]) are batched, None for a single render."""
    sizes = set()
    if verts.dim() == 3:
        sizes.add(verts.shape[0])
    if len(camera.batch_shape) == 1:
        sizes.add(camera.batch_shape[0])
    if len(sizes) > 1:
        sizes.discard(1)  # a batch of 1 broadcasts against any B
    if len(sizes) > 1:
        raise ValueError(f"verts batch {verts.shape[0]} and camera batch {tuple(camera.batch_shape)} differ")
    return sizes.pop() if sizes else None


def split_batch(verts: Tensor, camera: Camera, batch: int | None) -> list[tuple[Tensor, Camera]]:
    """The (verts [V, 3], camera of batch shape []) of each element of a call of ``batch`` elements
    (:func:`batch_size`; None: the one unbatched element); a batch of 1 broadcasts."""
    items = []
    for i in range(batch or 1):
        v = verts[i if verts.shape[0] > 1 else 0] if verts.dim() == 3 else verts
        cam = camera.index(i if camera.batch_shape[0] > 1 else 0) if len(camera.batch_shape) == 1 else camera
        items.append((v, cam))
    return items


def join_batch(outputs: list, batch: int | None):
    """One output (a NamedTuple) of per-element outputs: fields stacked along a new leading batch
    dimension, or the lone element's output when ``batch`` is None."""
    if batch is None:
        return outputs[0]
    return type(outputs[0])(*(None if x[0] is None else torch.stack(x) for x in zip(*outputs)))


def unbatch(batch: int | None, out):
    """The inverse of a leading batch of one for an unbatched call (``batch`` None)."""
    return out if batch is not None else type(out)(*(None if t is None else t[0] for t in out))
