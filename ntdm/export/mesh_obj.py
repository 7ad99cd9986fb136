"""The coloured deformable mesh of the paper's figure, as a textured Wavefront .obj.

The visible (FG) and occluded (BG) object pixels are carried onto the surface by the
image-to-surface transformation (ntdm.image_to_surface) of a two-channel label image through the
fitted mesh's uv fragment; texels it does not reach are the invisible side. The texture is the
template's polar (u, v) atlas; faces that straddle the u seam get corner uvs shifted by one, so
the seam needs no split vertices.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ntdm.io import to_numpy, write_png, write_text
from ntdm.shading import polar_uv

VISIBLE_RGB = (40, 200, 60)
OCCLUDED_RGB = (230, 40, 40)
INVISIBLE_RGB = (150, 150, 150)


def surface_labels(uv: Tensor, hit: Tensor, visible: Tensor, occluded: Tensor, size: int = 128) -> np.ndarray:
    """Texture [size, size, 3] uint8: green where the surface is seen and visible, red where it is
    seen but occluded, grey where unseen. uv [H, W, 2], hit/visible/occluded [H, W] bool."""
    from ntdm.image_to_surface import image_to_surface

    labels = torch.stack([visible.float(), occluded.float()], 0)  # [2, H, W]
    surf = image_to_surface(labels, uv.float(), hit.bool(), size)
    tex = np.empty((size, size, 3), np.uint8)
    tex[:] = INVISIBLE_RGB
    feats = to_numpy(surf.features)
    seen = to_numpy(surf.mask)
    vis = seen & (feats[..., 0] >= feats[..., 1])
    tex[vis] = VISIBLE_RGB
    tex[seen & ~vis] = OCCLUDED_RGB
    return tex


def corner_uvs(template: Tensor, faces: Tensor) -> np.ndarray:
    """Per face-corner polar uv [F, 3, 2]; a face spanning the u seam has its small u's shifted by 1."""
    uv = to_numpy(polar_uv(template.double()))[to_numpy(faces)]  # [F, 3, 2]
    u = uv[..., 0]
    wraps = (u.max(1) - u.min(1)) > 0.5
    u[wraps] = np.where(u[wraps] < 0.5, u[wraps] + 1.0, u[wraps])
    return uv


def write_textured_obj(path: str | os.PathLike, verts: Tensor, faces: Tensor, template: Tensor,
                       texture_rgb: np.ndarray) -> Path:
    """Write ``path`` (.obj), its ``.mtl`` and ``_texture.png`` beside it; returns the .obj path."""
    path = Path(path)
    stem = path.with_suffix("")
    tex_path = Path(f"{stem}_texture.png")
    mtl_path = path.with_suffix(".mtl")
    write_png(tex_path, texture_rgb)
    write_text(mtl_path, f"newmtl ntdm_labels\nKa 1 1 1\nKd 1 1 1\nmap_Kd {tex_path.name}\n")
    uv = corner_uvs(template, faces).reshape(-1, 2)
    v = to_numpy(verts.double())
    f = to_numpy(faces)
    lines = [f"# ntdm fitted deformable mesh: {len(v)} vertices, {len(f)} faces",
             f"mtllib {mtl_path.name}", "usemtl ntdm_labels"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    # OBJ's t runs up the image; texture row r holds v = (r + 0.5) / q from the top, so t = 1 - v.
    lines += [f"vt {a:.6f} {1.0 - b:.6f}" for a, b in uv]
    lines += [f"f {a + 1}/{3 * k + 1} {b + 1}/{3 * k + 2} {c + 1}/{3 * k + 3}" for k, (a, b, c) in enumerate(f)]
    return write_text(path, "\n".join(lines) + "\n")
