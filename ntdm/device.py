"""One torch device per process, and the Mitsuba variant that goes with it.

The rule (see also ntdm.variant and docs/conventions.md, "Devices"): CPU tensors render on
``llvm_ad_rgb``, CUDA tensors on ``cuda_ad_rgb``; the two never meet. Mitsuba's variant is
process-global and ntdm's integrator is defined for the variant active when it is first imported,
so one process uses one device.

- :func:`resolve_device` ``("auto" | "cpu" | "cuda" | "cuda:N" | torch.device | None)`` -> ``torch.device``;
  ``"auto"`` (and None) is cuda when torch sees a GPU, else cpu; asking for cuda without one raises
  ``ValueError``.
- :func:`available_device` ``(device)`` -> ``torch.device``, the check every ``device=`` argument of
  the public API goes through: ``ValueError`` naming the torch build when CUDA is asked for and
  torch cannot give it (instead of torch's bare ``AssertionError`` on a CPU-only build).
- :func:`add_device_argument` adds ``--device {auto,cpu,cuda}`` to an argparse parser.

A camera moves with :meth:`ntdm.camera.Camera.to`.
"""
from __future__ import annotations

import torch

DEVICE_CHOICES = ("auto", "cpu", "cuda")


def available_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device`` that torch can allocate on.

    Args:
        device: "cpu", "cuda", "cuda:N", "meta" or a torch.device.

    Returns:
        ``torch.device(device)``.

    Raises:
        ValueError: ``device`` names no device, or a CUDA device that torch cannot use (a CPU-only
            build, no GPU visible, or N beyond the GPUs it sees); the message says which.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device: expected one of {DEVICE_CHOICES} (or cuda:N), got {device!r}") from e
    if dev.type == "cuda":
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: torch sees no GPU (torch {torch.__version__}, {build}); "
                             "use --device cpu, or install a CUDA build of torch (make setup NTDM_TORCH=cuda)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: torch sees {torch.cuda.device_count()} GPU(s), "
                             f"cuda:0..cuda:{torch.cuda.device_count() - 1}")
    return dev


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """The torch device named by ``device`` ("auto"/None: cuda when torch sees a GPU, else cpu);
    cpu or cuda only (ValueError otherwise, and for a CUDA device torch cannot use)."""
    if device is None or (isinstance(device, str) and device == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = available_device(device)
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device: expected cpu or cuda, got {device!r}")
    return dev


def add_device_argument(parser, default: str = "auto") -> None:
    """``--device {auto,cpu,cuda}`` (default auto); pass the value to :func:`resolve_device`."""
    parser.add_argument("--device", default=default, choices=DEVICE_CHOICES,
                        help="torch device and Mitsuba variant (cpu: llvm_ad_rgb, cuda: cuda_ad_rgb); "
                             "auto: cuda when torch sees a GPU, else cpu. One device per process.")

