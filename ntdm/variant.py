"""Choose and activate the Mitsuba variant that matches the torch device.

The rule: CPU tensors go with ``llvm_ad_rgb``, CUDA tensors with ``cuda_ad_rgb``
(:func:`variant_for_device`); they are never mixed (:func:`check_device` raises
:class:`DeviceMismatchError`). Without a request the variant follows the default device of
ntdm.device.resolve_device("auto"): ``cuda_ad_rgb`` only when torch itself sees a GPU, so that a
CPU build of torch on a GPU machine renders on ``llvm_ad_rgb`` with its CPU tensors.

Every module that renders with Mitsuba gets the module through :func:`mitsuba` so that libLLVM is
located (``ntdm._llvm``) before Dr.Jit loads, and so that the variant is chosen once per process:
Mitsuba's variant is process-global and the ntdm integrator is defined for the variant active
when it is imported, so one process uses one device. Override with the environment variable
``NTDM_VARIANT``, ``select_variant("llvm_ad_rgb")`` or ``select_variant_for_device("cuda")``
before the first render.
"""
from __future__ import annotations

import os
from types import ModuleType

from ntdm import _llvm

DEVICE_VARIANTS = {"cpu": "llvm_ad_rgb", "cuda": "cuda_ad_rgb"}


class VariantError(RuntimeError):
    """No usable Mitsuba variant (no GPU and no libLLVM >= 16, or an unknown name)."""


class DeviceMismatchError(VariantError, ValueError):
    """A tensor's device does not match the active Mitsuba variant (or another variant was asked
    for after one was activated in this process)."""


def variant_for_device(device) -> str:
    """``"llvm_ad_rgb"`` for a CPU device, ``"cuda_ad_rgb"`` for a CUDA one (str or torch.device)."""
    import torch

    kind = torch.device(device).type
    if kind not in DEVICE_VARIANTS:
        raise ValueError(f"no Mitsuba variant for device {device!r}; expected cpu or cuda")
    return DEVICE_VARIANTS[kind]


def device_for_variant(variant: str) -> str:
    """``"cpu"`` for an LLVM variant, ``"cuda"`` for a CUDA one."""
    return "cuda" if variant.startswith("cuda") else "cpu"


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


def _default_variant() -> str:
    from ntdm.device import resolve_device

    return variant_for_device(resolve_device("auto"))


def select_variant(name: str | None = None) -> str:
    """Activate ``name`` (or ``$NTDM_VARIANT``, or the default device's variant) and return it.

    Raises :class:`DeviceMismatchError` when another variant is already active in this process.
    """
    llvm_path = _llvm.configure()
    import mitsuba as mi

    requested = name or os.environ.get("NTDM_VARIANT")
    active = mi.variant()
    if active is not None:
        if requested is None or active == requested:
            return active
        raise DeviceMismatchError(f"Mitsuba variant {active!r} is already active in this process; {requested!r} "
                                  "cannot be used next to it (one process uses one device)")
    candidate = requested or _default_variant()
    if candidate.startswith("llvm") and llvm_path is None:
        raise VariantError(_llvm.too_old_message())
    if candidate not in mi.variants():
        raise VariantError(f"Mitsuba variant {candidate!r} is not built; available: {mi.variants()}")
    if not _try(mi, candidate):
        hint = " (no usable GPU for Dr.Jit: use --device cpu or NTDM_VARIANT=llvm_ad_rgb)" \
            if candidate.startswith("cuda") else ""
        raise VariantError(f"could not activate the Mitsuba variant {candidate!r}{hint}")
    return candidate


def select_variant_for_device(device) -> str:
    """Activate the variant of ``device`` (:func:`variant_for_device`) and return it."""
    return select_variant(variant_for_device(device))


def check_device(tensor, name: str = "tensor") -> None:
    """Raise :class:`DeviceMismatchError` when ``tensor`` is not on the active variant's device."""
    import mitsuba as mi

    active = mi.variant()
    if active is None:
        return
    want = device_for_variant(active)
    if tensor.device.type != want:
        raise DeviceMismatchError(f"{name} is on {tensor.device} but the Mitsuba variant of this process is "
                                  f"{active!r}, which renders {want} tensors; move the inputs to {want} "
                                  f"or run another process with --device {tensor.device.type}")


def mitsuba(name: str | None = None) -> ModuleType:
    """The ``mitsuba`` module with a variant active (see :func:`select_variant`)."""
    select_variant(name)
    import mitsuba as mi

    return mi


def use_device(name: str, backend: str):
    """Resolve a ``--device`` value (ntdm.device.resolve_device) and, for the Mitsuba backend,
    activate the variant of that device before anything imports the integrator (one device per
    process). Returns the torch.device."""
    from ntdm.device import resolve_device

    device = resolve_device(name)
    if backend == "mitsuba":
        select_variant_for_device(device)
    return device
