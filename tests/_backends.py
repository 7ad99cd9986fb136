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


INPUT_H, INPUT_W = 12, 16  # the input tests' image size


def good_inputs() -> dict:
    """A valid render call's arguments at INPUT_H x INPUT_W: each input test breaks one of them."""
    import torch

    from ntdm.camera import Camera
    from ntdm.template import icosphere

    t, f = icosphere(1)
    return dict(verts=t * 0.3, faces=f, template=t, texture=torch.randn(7, 4, 4, 3),
                camera=Camera.from_pose(0.2, 0.1, 0.0, 5.0, INPUT_H, INPUT_W, focal=100.0),
                feature_map=torch.randn(3, INPUT_H, INPUT_W), background=torch.randn(3))
