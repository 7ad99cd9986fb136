"""The registry of backends: names to classes, and :func:`make_renderer`."""
from __future__ import annotations

import importlib

from ntdm.renderer.contract import Renderer
from ntdm.renderer.settings import BackendSettings

# name -> backend class, or "module:Class" imported on first use (so that importing ntdm does not
# import Mitsuba).
_BACKENDS: dict[str, type | str] = {
    "mitsuba": "ntdm.mi_integrator.renderer:MitsubaRenderer",
    "raster": "ntdm.raster.renderer:RasterRenderer",
}


def backends() -> tuple[str, ...]:
    """The registered backend names."""
    return tuple(_BACKENDS)


def register_backend(name: str, backend: type | str) -> None:
    """Register a backend class (or its ``"module:Class"`` path) under ``name`` for
    :func:`make_renderer` and everything built on it (``ntdm.inference.models.Renderers``)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"backend name: expected a non-empty str, got {name!r}")
    if not (isinstance(backend, type) or (isinstance(backend, str) and backend.count(":") == 1)):
        raise ValueError(f"backend {name!r}: expected a class or a 'module:Class' path, got {backend!r}")
    _BACKENDS[name] = backend


def backend_class(backend: str) -> type:
    """The class registered as ``backend`` (importing its module on first use)."""
    if backend not in _BACKENDS:
        raise ValueError(f"unknown renderer backend {backend!r}; expected one of {sorted(_BACKENDS)}")
    target = _BACKENDS[backend]
    if isinstance(target, str):
        module, cls = target.split(":")
        target = getattr(importlib.import_module(module), cls)
    return target


def make_renderer(backend: str, height: int, width: int, settings: BackendSettings | None = None,
                  **settings_fields) -> Renderer:
    """Build a ``backend`` renderer of ``height x width`` pixels.

    Args:
        backend: a registered name (:func:`backends`: ``"mitsuba"``, ``"raster"``).
        height, width: the image size in pixels.
        settings: the backend's settings (its :class:`BackendSettings` subclass), or None for its
            defaults; ``settings_fields`` replace fields of either.

    Returns:
        The renderer (:class:`~ntdm.renderer.contract.Renderer`).
    """
    return backend_class(backend)(height, width, settings, **settings_fields)
