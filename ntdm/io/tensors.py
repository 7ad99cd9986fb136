"""Leaving torch: the one way a tensor becomes a numpy array or Python values.

Every tensor that goes to numpy, OpenCV, trimesh, JSON or a file goes through :func:`to_numpy`
or :func:`to_list`, which detach it and move it to the CPU first: ``Tensor.numpy()`` refuses a
CUDA tensor (TypeError) and a tensor that requires grad (RuntimeError), so a direct call works on
the CPU and breaks the first time the same code runs on a GPU. Both also take numpy arrays and
Python numbers unchanged, so a caller need not know which one it holds.
``tests/test_device_guard.py`` fails on a ``.numpy()`` or ``.tolist()`` anywhere else in the
package (docs/conventions.md, "Devices").
"""
from __future__ import annotations

import numpy as np
import torch

# numpy has no bfloat16: such tensors leave as float32 (exact: bfloat16 is a truncated float32)
_NO_NUMPY_DTYPE = {torch.bfloat16: torch.float32}


def to_numpy(x) -> np.ndarray:
    """``x`` as a numpy array on the CPU: a tensor is detached and copied off its device (no copy
    for a CPU tensor that needs none); a numpy array or a Python value goes through ``np.asarray``.

    Args:
        x: a torch tensor (any device, with or without grad), a numpy array, or anything
            ``np.asarray`` takes.

    Returns:
        An ndarray of ``x``'s shape and dtype (bfloat16 becomes float32). For a CPU tensor it may
        share memory with ``x``: copy it before writing to it.
    """
    if isinstance(x, torch.Tensor):
        t = x.detach()
        if t.dtype in _NO_NUMPY_DTYPE:
            t = t.to(_NO_NUMPY_DTYPE[t.dtype])
        return t.cpu().numpy()
    return np.asarray(x)


def to_list(x) -> list | float | int | bool:
    """``x`` as nested Python lists of Python numbers (a number for a 0-d input), e.g. for JSON
    or an error message. One device-to-host copy for the whole tensor, not one per element.

    Args:
        x: as :func:`to_numpy`.

    Returns:
        ``to_numpy(x).tolist()``.
    """
    return to_numpy(x).tolist()
