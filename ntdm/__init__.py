"""ntdm: Neural Textured Deformable Meshes (Wang, Ma, Yuille, Kortylewski, WACV 2024).

Importing ntdm loads nothing heavy: the names below are imported on first use (``ntdm.Camera``
imports torch, ``ntdm.make_renderer`` the renderer contract), so that ``ntdm --help`` stays quick.
Mitsuba and Dr.Jit load only with a rendering module, through :mod:`ntdm.variant`, which first
points Dr.Jit at a libLLVM >= 16. :func:`set_threads` sets torch's and Dr.Jit's thread counts
(:mod:`ntdm.threads`).
"""
from __future__ import annotations

import importlib

__all__ = ["Camera", "make_renderer", "pose_rotation", "rotation_error", "set_threads"]
__version__ = "0.4.0"

_LAZY = {"Camera": "ntdm.camera", "pose_rotation": "ntdm.camera", "rotation_error": "ntdm.camera",
         "make_renderer": "ntdm.renderer", "set_threads": "ntdm.threads"}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ntdm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_LAZY))
