"""The categories that have one design so far (tv monitor), each with random proportions per instance.
"""
from __future__ import annotations

import numpy as np

from ntdm.data.cad.primitives import Part, box


def tvmonitor(rng: np.random.Generator) -> list[Part]:
    Wd = 1.0
    Hs = Wd * rng.uniform(0.55, 0.8)
    T = rng.uniform(0.04, 0.12)
    neck_h = rng.uniform(0.08, 0.2)
    parts = [(box([Wd, T, Hs], [0, 0, neck_h + Hs / 2]), "body"),
             (box([Wd * 0.92, 0.01, Hs * 0.88], [0, -T / 2 - 0.004, neck_h + Hs / 2]), "glass")]
    if rng.random() < 0.6:
        parts.append((box([Wd * 0.5, T * 1.2, Hs * 0.6], [0, T * 0.5, neck_h + Hs / 2]), "body"))
    parts.append((box([0.06, 0.04, neck_h + 0.01], [0, T * 0.3, neck_h / 2]), "metal"))
    parts.append((box([Wd * rng.uniform(0.3, 0.5), 0.25, 0.02], [0, 0.0, 0.01]), "metal"))
    return parts
