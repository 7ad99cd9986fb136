"""The renderer backends a test can run here, as pytest parameters: raster always, Mitsuba when
its module imports (skipped, with the reason, where it cannot)."""
from __future__ import annotations

import importlib

import pytest


def available_backends() -> list:
    out = ["raster"]
    try:
        importlib.import_module("ntdm.mi_integrator.renderer")
    except Exception as exc:  # noqa: BLE001 - the other backend may be missing or unbuildable here
        out.append(pytest.param("mitsuba", marks=pytest.mark.skip(reason=f"Mitsuba backend unavailable: {exc}")))
    else:
        out.append("mitsuba")
    return out
