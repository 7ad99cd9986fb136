"""Synthetic scenes for the inference tests: a known shape model, texture and pose -> features.

``EllipsoidShapes`` follows the DeformableMesh contract (ntdm.geometry) with a closed form: the
template sphere stretched per axis by ``s * (1 + A z) * s'``, so the tests need no fitted model.
The target feature map is the renderer's own rendering of the textured mesh at the true pose,
with background pixels drawn near entries of a background bank, and optionally an occluder box
of random unit features.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ntdm.camera import Camera
from ntdm.template import icosphere


class EllipsoidShapes(nn.Module):
    """A DeformableMesh stand-in: verts = template * base * (1 + A z) * s'; one-hot z per subtype."""

    def __init__(self, category: str, base: tuple[float, float, float], subtypes: Tensor, level: int = 2):
        super().__init__()
        v, f = icosphere(level)
        self.register_buffer("template", v)
        self.register_buffer("faces", f)
        self.register_buffer("base", torch.tensor(base))
        self.register_buffer("A", subtypes.float())  # [K, 3] per-axis stretch of each subtype
        self.category = category
        self.cad_names = [f"{i + 1:02d}" for i in range(subtypes.shape[0])]
        self.latent_dim = subtypes.shape[0]

    def forward(self, z: Tensor, instance_scale: Tensor | None = None) -> Tensor:
        axis = self.base * (1.0 + z @ self.A)  # [3] or [B, 3]
        if instance_scale is not None:
            axis = axis * instance_scale
        return self.template * axis.unsqueeze(-2)

    def one_hot(self, cad_index: int) -> Tensor:
        z = torch.zeros(self.latent_dim)
        z[cad_index - 1] = 1.0
        return z

    def subtype_latents(self) -> Tensor:
        return torch.eye(self.latent_dim)  # one CAD model per subtype

    def average_latent(self) -> Tensor:
        return torch.full((self.latent_dim,), 1.0 / self.latent_dim)


class FixedFeatures(nn.Module):
    """A backbone stand-in returning a prepared feature map (the test controls the features)."""

    def __init__(self, fmap: Tensor):
        super().__init__()
        self.fmap = fmap

    def forward(self, image: Tensor) -> Tensor:
        return self.fmap[None].expand(image.shape[0], -1, -1, -1)


def smooth_texture(C: int, q: int = 32, bins: int = 7, seed: int = 0) -> Tensor:
    """Unit-norm texture [bins, q, q, C] varying smoothly over the surface."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(1, C, 6, 12, generator=g).expand(bins, C, 6, 12)
    tex = F.interpolate(base, size=(q, q), mode="bicubic", align_corners=False)
    return F.normalize(tex, dim=1).permute(0, 2, 3, 1).contiguous()


@dataclass
class Scene:
    feature_map: Tensor  # [C, h, w] unit features
    bank: Tensor  # [K, C] unit background bank
    camera: Camera  # true camera at feature resolution
    amodal: Tensor  # [h, w] bool true projected object (pixel centres)
    occluder: Tensor  # [h, w] bool occluder box


def make_scene(renderer, shapes: EllipsoidShapes, texture: Tensor, camera: Camera, z: Tensor,
               occluder_frac: float = 0.0, seed: int = 0) -> Scene:
    """Render the target features at ``camera``; background near a 4-entry bank; an occluder box
    covering about ``occluder_frac`` of the object's bounding box."""
    g = torch.Generator().manual_seed(seed)
    C = texture.shape[-1]
    verts = shapes(z)
    with torch.no_grad():
        out = renderer.render(verts, shapes.faces, shapes.template, texture, camera, background=torch.zeros(C))
        gb = renderer.gbuffer(verts, shapes.faces, shapes.template, camera)
    h, w = camera.height, camera.width
    bank = F.normalize(torch.randn(4, C, generator=g), dim=1)
    pick = torch.randint(0, 4, (h, w), generator=g)
    bg = F.normalize(bank[pick].permute(2, 0, 1) + 0.3 * torch.randn(C, h, w, generator=g), dim=0)
    m = out.mask[None]
    fmap = F.normalize(m * F.normalize(out.features, dim=0) + (1 - m) * bg, dim=0)
    occ = torch.zeros(h, w, dtype=torch.bool)
    if occluder_frac > 0:
        rows, cols = gb.hit.nonzero(as_tuple=True)
        r0, r1, c0, c1 = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1
        cw = max(1, round((c1 - c0) * occluder_frac))
        occ[r0:r1, c0:c0 + cw] = True  # a vertical band over the left part of the object
        fmap[:, occ] = F.normalize(torch.randn(C, int(occ.sum()), generator=g), dim=0)
    return Scene(fmap, bank, camera, gb.hit.bool(), occ)


def pose_error(cfit, camera: Camera) -> float:
    from ntdm.camera import pose_rotation, rotation_error

    h = cfit.result
    return float(rotation_error(pose_rotation(h.azimuth, h.elevation, h.theta).double(), camera.rotation().double()))
