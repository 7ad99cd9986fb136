"""Choose and activate the Mitsuba variant: ``cuda_ad_rgb`` with a GPU, else ``llvm_ad_rgb``.

Every module that renders with Mitsuba gets the module through :func:`mitsuba` so that libLLVM is
located (``ntdm._llvm``) before Dr.Jit loads, and so that the variant is chosen once per process.
Override with the environment variable ``NTDM_VARIANT`` or ``select_variant("llvm_ad_rgb")``.
"""
from __future__ import annotations

import os
from types import ModuleType

from ntdm import _llvm

PREFERRED = ("cuda_ad_rgb", "llvm_ad_rgb")


class VariantError(RuntimeError):
    """No usable Mitsuba variant (no GPU and no libLLVM >= 16, or an unknown name)."""


def _try(mi: ModuleType, name: str) -> bool:
    try:
        mi.set_variant(name)
    except (ImportError, AttributeError, RuntimeError, ValueError):
        return False
    if name.startswith("cuda"):
        # set_variant succeeds on machines without a GPU; the first kernel launch does not.
        try:
            import drjit as dr

            dr.eval(dr.cuda.Float(1.0) + 1.0)
        except Exception:  # noqa: BLE001 - any failure means "no usable GPU"
            return False
    return True


def select_variant(name: str | None = None) -> str:
    """Activate ``name`` (or ``$NTDM_VARIANT``, or the best available) and return it."""
    llvm_path = _llvm.configure()
    import mitsuba as mi

    requested = name or os.environ.get("NTDM_VARIANT")
    if mi.variant() is not None and (requested is None or mi.variant() == requested):
        return mi.variant()
    order = (requested,) if requested else PREFERRED
    for candidate in order:
        if candidate.startswith("llvm") and llvm_path is None:
            continue
        if _try(mi, candidate):
            return candidate
    if requested and requested not in mi.variants():
        raise VariantError(f"Mitsuba variant {requested!r} is not built; available: {mi.variants()}")
    if llvm_path is None:
        raise VariantError(_llvm.too_old_message())
    raise VariantError(f"could not activate any Mitsuba variant of {order}")


def mitsuba(name: str | None = None) -> ModuleType:
    """The ``mitsuba`` module with a variant active (see :func:`select_variant`)."""
    select_variant(name)
    import mitsuba as mi

    return mi
