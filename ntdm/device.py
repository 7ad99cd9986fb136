"""One torch device per process, and the Mitsuba variant that goes with it.

The rule (see also ntdm.variant): CPU tensors render on ``llvm_ad_rgb``, CUDA tensors on
``cuda_ad_rgb``; the two never meet. Mitsuba's variant is process-global and ntdm's integrator is
defined for the variant active when it is first imported, so one process uses one device.

- :func:`resolve_device` ``("auto" | "cpu" | "cuda" | "cuda:N" | torch.device | None)`` -> ``torch.device``;
  ``"auto"`` (and None) is cuda when torch sees a GPU, else cpu; asking for cuda without one raises
  ``ValueError``.
- :func:`add_device_argument` adds ``--device {auto,cpu,cuda}`` to an argparse parser.
- :func:`camera_to` moves an ``ntdm.camera.Camera``'s tensors to a device.
"""
from __future__ import annotations

from dataclasses import fields, replace

import torch

DEVICE_CHOICES = ("auto", "cpu", "cuda")


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """The torch device named by ``device`` ("auto"/None: cuda when torch sees a GPU, else cpu)."""
    if device is None or (isinstance(device, str) and device == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device: expected one of {DEVICE_CHOICES} (or cuda:N), got {device!r}") from e
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device: expected cpu or cuda, got {device!r}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        raise ValueError(f"device {device!r}: torch sees no GPU (torch {torch.__version__}, {build}); "
                         "use --device cpu, or install a CUDA build of torch (README, 'Install')")
    return dev


def add_device_argument(parser, default: str = "auto") -> None:
    """``--device {auto,cpu,cuda}`` (default auto); pass the value to :func:`resolve_device`."""
    parser.add_argument("--device", default=default, choices=DEVICE_CHOICES,
                        help="torch device and Mitsuba variant (cpu: llvm_ad_rgb, cuda: cuda_ad_rgb); "
                             "auto: cuda when torch sees a GPU, else cpu. One device per process.")


def camera_to(camera, device: str | torch.device):
    """The camera with every tensor field on ``device`` (the same object when already there)."""
    dev = torch.device(device)
    moved = {f.name: getattr(camera, f.name).to(dev) for f in fields(camera)
             if isinstance(getattr(camera, f.name), torch.Tensor) and getattr(camera, f.name).device != dev}
    return replace(camera, **moved) if moved else camera
