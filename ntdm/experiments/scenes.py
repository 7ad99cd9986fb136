"""Random test scenes of the experiments: meshes, smooth textures and smooth per-pixel fields.

One generator of each kind, with the knobs the three experiments set differently (each keeps the
scenes its documented numbers were measured on, docs/silhouette-gradients.md):

- meshes (``Mesh(template, faces, verts)``, longest extent ~1, centred): ``ellipsoid``,
  ``deformed_sphere`` (style "waves": render-check; "blobs": the comparison's deformed sphere),
  ``cad_car`` (the procedural car of ntdm.data.cad);
- textures ``[bins, q, q, C]``: ``smooth_texture`` (random noise on a coarse grid, upsampled) and
  ``constant_texture``, unit features or raw values (gradcheck shifts them to ``1 + 0.5 x``);
- fields ``[*lead, H, W]``: ``smooth_noise``, the upsampled noise all of the above are made of
  (gradcheck's loss weights and feature map).

Smoothness matters: a finite difference over a fraction of a pixel measures a smoothed derivative
where the integrand wiggles at the pixel scale, so textures and weights vary over many pixels.
Every generator draws from the ``torch.Generator`` it is given, in a fixed order.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.template import icosphere


class Mesh(NamedTuple):
    template: Tensor  # [V, 3] template positions (unit sphere for spheres): polar uv, outward normals
    faces: Tensor  # [F, 3] int64
    verts: Tensor  # [V, 3] object-frame positions


def unit(x: Tensor) -> Tensor:
    """Unit length along the last dim (features)."""
    return F.normalize(x, dim=-1)


def smooth_noise(gen: torch.Generator, lead: Sequence[int], coarse: tuple[int, int], size: tuple[int, int],
                 mode: str = "bicubic") -> Tensor:
    """``[*lead, H, W]``: standard normal noise on a ``coarse`` grid upsampled to ``size`` (H, W)
    (``mode``: "bilinear" or "bicubic", align_corners False)."""
    lead = tuple(lead)
    x = torch.randn(*lead, *coarse, generator=gen)
    x = x.reshape(-1, lead[-1], *coarse) if lead else x[None, None]
    up = F.interpolate(x, size=tuple(size), mode=mode, align_corners=False)
    return up.reshape(*lead, *size)


def smooth_texture(gen: torch.Generator, bins: int, size: int, channels: int, *, coarse: int = 6,
                   mode: str = "bicubic", normalize: bool = True) -> Tensor:
    """``[bins, size, size, channels]``: a smooth random texture per view bin (``coarse`` x ``coarse``
    noise upsampled), unit features when ``normalize`` else the raw N(0, ~1) values."""
    x = smooth_noise(gen, (bins, channels), (coarse, coarse), (size, size), mode).permute(0, 2, 3, 1)
    return (unit(x) if normalize else x).contiguous()


def constant_texture(gen: torch.Generator, bins: int, size: int, channels: int, *, normalize: bool = True) -> Tensor:
    """``[bins, size, size, channels]``: one random feature everywhere (unit when ``normalize``)."""
    f = torch.randn(channels, generator=gen)
    return (unit(f) if normalize else f).expand(bins, size, size, channels).contiguous()


def ellipsoid(level: int = 3, axes: Sequence[float] = (0.55, 0.45, 0.35)) -> Mesh:
    """An icosphere of ``level`` scaled by ``axes`` (unequal axes: no symmetry hides errors)."""
    template, faces = icosphere(level)
    return Mesh(template, faces, template * torch.tensor(tuple(axes)))


def deformed_sphere(seed: int, level: int = 4, style: str = "waves") -> Mesh:
    """An icosphere with smooth random radial bumps and proportions (seeded by ``seed``).

    style "waves": ``r = 1 + sum_k a_k cos(3 d_k . x)`` over 6 random directions, amplitudes
    0.04-0.12, axes (0.55, 0.40, 0.32) jittered by +-10 % (render-check);
    "blobs": ``r = 1 + sum_k 0.25 n_k exp(-|x - c_k|^2 / 0.3)`` around 4 random centres, axes
    (0.5, 0.32, 0.26) (the backend comparison).
    """
    g = torch.Generator().manual_seed(seed)
    template, faces = icosphere(level)
    if style == "waves":
        dirs = unit(torch.randn(6, 3, generator=g))
        amp = 0.08 * torch.rand(6, generator=g) + 0.04
        radial = 1.0 + (amp * torch.cos(3.0 * template @ dirs.T)).sum(-1)
        axes = torch.tensor([0.55, 0.40, 0.32]) * (1.0 + 0.2 * (torch.rand(3, generator=g) - 0.5))
        return Mesh(template, faces, template * radial[:, None] * axes)
    if style == "blobs":
        centres = unit(torch.randn(4, 3, generator=g))
        field = sum(0.25 * torch.randn(1, generator=g) * torch.exp(-((template - c) ** 2).sum(-1) / 0.3)
                    for c in centres)
        return Mesh(template, faces, template * (1.0 + field)[:, None] * torch.tensor([0.5, 0.32, 0.26]))
    raise ValueError(f"style: expected 'waves' or 'blobs', got {style!r}")


def cad_car(seed: int) -> Mesh:
    """The procedural CAD car of ntdm.data.cad (instance 1); its template is the centred mesh."""
    from ntdm.data.cad import build_cad_model

    car = build_cad_model("car", 1, seed).mesh
    verts = torch.as_tensor(np.asarray(car.vertices), dtype=torch.float32)
    faces = torch.as_tensor(np.asarray(car.faces), dtype=torch.int64)
    return Mesh(verts - verts.mean(0), faces, verts)
