"""Atomic writes: every output goes to a temporary file in the target folder, then os.replace
(a folder of files: a temporary sibling folder, then renamed, :func:`atomic_directory`).

A crash or a kill mid-write leaves either the old file or the new one, never a truncated one, so
a resumed batch run can trust every file it finds (and a hidden temporary ``.NAME.XXXX``, which
no reader takes for an output).

Fault injection, for the kill tests: with ``NTDM_KILL_AT_WRITE=PHASE:N[:GLOB]`` in its
environment a process SIGKILLs itself at its N-th atomic replacement (1-based, counted in that
process) of a path matching GLOB (:func:`fnmatch.fnmatch` on the whole absolute path; default ``*``):
``before`` the replacement (the temporary is complete, the target is still the old file or
absent) or ``after`` it (the target is the new file). It names the path on stderr first.
Every writer of ntdm replaces through :func:`replace_atomically`, so each can be killed there.
"""
from __future__ import annotations

import fnmatch
import json
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from ntdm.io.tensors import to_list

KILL_AT_WRITE = "NTDM_KILL_AT_WRITE"
_replacements: dict[str, int] = {}  # matching replacements so far in this process, per spec


def _kill_point(phase: str, path: str | os.PathLike) -> None:
    """SIGKILL this process here if ``NTDM_KILL_AT_WRITE`` asks for it (see the module docstring)."""
    spec = os.environ.get(KILL_AT_WRITE)
    if not spec:
        return
    when, n, *glob = spec.split(":", 2)
    if when not in ("before", "after") or not n.isdigit():
        raise ValueError(f"{KILL_AT_WRITE}: expected before:N[:GLOB] or after:N[:GLOB], got {spec!r}")
    path = os.path.abspath(path)  # globs like */maps/* match however the caller named the path
    if not fnmatch.fnmatch(path, glob[0] if glob else "*"):
        return
    if phase == "before":
        _replacements[spec] = _replacements.get(spec, 0) + 1
    if when == phase and _replacements.get(spec) == int(n):
        sys.stderr.write(f"{KILL_AT_WRITE}: killed {phase} replacing {path}\n")
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGKILL)


def replace_atomically(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """``os.replace(tmp, path)``: a file or folder moves onto ``path`` in one step (the fault
    injection point of the kill tests on either side)."""
    _kill_point("before", path)
    os.replace(tmp, path)
    _kill_point("after", path)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None], suffix: str = "") -> Path:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path``; returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        replace_atomically(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_directory(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_dir)`` to fill a temporary sibling folder, then put it in place of
    ``path`` (an old folder there is removed first); returns ``path``. A kill leaves the old
    folder, no folder, or the finished one: never a half-written one under ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        write(tmp)
        if path.exists():
            shutil.rmtree(path)
        replace_atomically(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    def _write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    return atomic_write(path, _write)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(to_list(x))
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, float) and not np.isfinite(x):
        return None  # JSON has no NaN/inf; None reads back as "no value"
    if hasattr(x, "tolist"):  # torch tensors
        return _jsonable(to_list(x))
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return x


def write_json(path: str | os.PathLike, obj) -> Path:
    """JSON with numpy/torch values converted, NaN written as null, keys in insertion order."""
    return write_text(path, json.dumps(_jsonable(obj), indent=2) + "\n")


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an RGB uint8 [H, W, 3] or a gray/bool [H, W] image as PNG."""
    import cv2

    img = np.asarray(image)
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.dtype != np.uint8:
        raise ValueError(f"write_png({path}): expected uint8 or bool pixels, got {img.dtype}")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)

    def _write(tmp: str) -> None:
        if not cv2.imwrite(tmp, img):
            raise OSError(f"could not write PNG {path}")

    return atomic_write(path, _write, suffix=".png")


def read_mask_png(path: str | os.PathLike) -> np.ndarray:
    """A mask PNG written by :func:`write_png` -> bool [H, W]."""
    import cv2

    img = cv2.imread(os.fspath(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{path}: not a readable PNG mask")
    return img > 127


class CorruptFileError(ValueError):
    """A file that exists but cannot be read (truncated, half-written or not what it claims to
    be); the message names the path and what to do."""


def load_torch_file(path: str | os.PathLike, what: str, fix: str, map_location="cpu"):
    """``torch.load(path, weights_only=True)``; a truncated or corrupt file raises
    :class:`CorruptFileError` naming the path, ``what`` it should be and ``fix`` (what to do),
    instead of torch's ``PytorchStreamReader failed ...`` / ``UnpicklingError`` without the path."""
    import pickle
    import zipfile

    import torch

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError,
            KeyError, AttributeError, IndexError) as err:
        if isinstance(err, FileNotFoundError):
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CorruptFileError(f"{path}: not a readable {what} (truncated or corrupt: {first}); {fix}") from None


def load_state(module, state_dict, path, field: str, fix: str) -> None:
    """``module.load_state_dict(state_dict)``; a mismatch raises ValueError naming the file, the
    field and the missing / unexpected / mis-shaped keys (not torch's raw RuntimeError)."""
    if not isinstance(state_dict, dict):
        raise ValueError(f"{path}: field '{field}': expected a state dict, got {type(state_dict).__name__}; {fix}")
    own = module.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    shapes = [f"{k}: {tuple(getattr(v, 'shape', ()))} vs {tuple(own[k].shape)}" for k, v in state_dict.items()
              if k in own and tuple(getattr(v, "shape", ())) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        def few(keys):
            return f"{keys[:5]}{' ...' if len(keys) > 5 else ''} ({len(keys)})"

        raise ValueError(f"{path}: field '{field}' does not match the model it should load into: missing keys "
                         f"{few(missing)}, unexpected keys {few(unexpected)}, shapes (file vs model) {few(shapes)}; "
                         f"{fix}")
    module.load_state_dict(state_dict)
