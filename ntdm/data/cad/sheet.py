"""A picture sheet of the CAD catalogue: one row per category, one column per subtype, one instance
each, seen from the front-left (azimuth 30 degrees, elevation 20) through the PASCAL3D+ camera
(ntdm.camera) and drawn by the project's z-buffer (ntdm.raster.rasterize), flat-shaded by material
role; held-out subtypes are framed and captioned in red.

``python -m ntdm.data.cad.sheet --out subtypes.png [--categories car aeroplane] [--instance 0]``
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np

from ntdm.data.cad.catalog import CATEGORIES, SUBTYPES, build_instance
from ntdm.data.cad.primitives import Part
from ntdm.io import to_numpy

ROLE_COLOURS = {"body": (0.55, 0.62, 0.78), "trim": (0.18, 0.18, 0.2), "glass": (0.35, 0.58, 0.62),
                "metal": (0.78, 0.78, 0.74)}
HELD_OUT_COLOUR = "#c0392b"


def render_parts(parts: list[Part], size: int = 160, azimuth: float = 30.0, elevation: float = 20.0,
                 supersample: int = 3) -> np.ndarray:
    """Flat-shaded picture [size, size, 3] uint8 (white background) of normalised parts (centred,
    longest extent 1) seen from ``azimuth``, ``elevation`` (degrees, PASCAL3D+ convention)."""
    import torch

    from ntdm.camera import Camera
    from ntdm.raster.rasterize import rasterize

    verts, faces, colours, base = [], [], [], 0
    for mesh, role in parts:
        verts.append(np.asarray(mesh.vertices))
        faces.append(np.asarray(mesh.faces) + base)
        base += len(mesh.vertices)
        colours.append(np.broadcast_to(ROLE_COLOURS[role], (len(mesh.faces), 3)))
    v, f, colour = np.concatenate(verts), np.concatenate(faces), np.concatenate(colours)
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    a, e = math.radians(azimuth), math.radians(elevation)
    towards_camera = np.array([math.cos(e) * math.sin(a), -math.cos(e) * math.cos(a), math.sin(e)])
    light = towards_camera + np.array([-0.4, 0.0, 0.8])  # a key light above the camera, to its left
    light /= np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.clip(normal @ light, 0.0, 1.0)
    face_rgb = np.clip(colour * shade[:, None], 0.0, 1.0)

    n = size * supersample
    distance = 4.0
    # A unit-wide object spans 0.68 of the picture: a 1 x 1 footprint seen at 30 degrees (1.37 wide) still fits.
    cam = Camera.from_pose(a, e, 0.0, distance, n, n, focal=0.68 * n * distance)
    pix, depth = cam.project(torch.as_tensor(v, dtype=torch.float64))
    frags = rasterize(pix[None].float(), depth[None].float(), torch.as_tensor(f, dtype=torch.int64), n, n)
    face = to_numpy(frags.face[0])
    img = np.ones((n, n, 3))
    img[face >= 0] = face_rgb[face[face >= 0]]
    img = img.reshape(size, supersample, size, supersample, 3).mean((1, 3))  # box-filter antialiasing
    return (img * 255 + 0.5).astype(np.uint8)


def subtype_sheet(path: str | os.PathLike, categories=CATEGORIES, instance: int = 0, seed: int = 0,
                  heldout_subtypes: int = 1, cell: int = 150) -> Path:
    """Write the sheet (PNG, 256 colours) to ``path``: a row per category, a column per subtype
    (``instance`` of each, ``cell`` pixels square); the last ``heldout_subtypes`` subtypes of each
    category are framed and captioned "held out". Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    bad = [c for c in categories if c not in SUBTYPES]
    if bad:
        raise ValueError(f"categories: expected names from {list(CATEGORIES)}, got {bad}")
    cols = max(len(SUBTYPES[c]) for c in categories)
    dpi = 100
    label_w = 0.9  # inches for the row labels
    w_in, h_in = cell / dpi, cell / dpi + 0.22  # a caption under each picture
    fig = plt.figure(figsize=(label_w + cols * w_in, len(categories) * h_in + 0.08), dpi=dpi)  # room for the last captions
    W, H = fig.get_size_inches()
    for r, cat in enumerate(categories):
        top = 1 - r * h_in / H
        fig.text(0.08 / W, top - (cell / dpi / 2) / H, cat, fontsize=9, weight="bold", va="center", ha="left")
        n = len(SUBTYPES[cat])
        for k, sub in enumerate(SUBTYPES[cat]):
            held = k >= n - heldout_subtypes
            ax = fig.add_axes(((label_w + k * w_in) / W, top - (cell / dpi) / H, (cell / dpi) / W, (cell / dpi) / H))
            _, parts = build_instance(cat, sub.name, instance, seed)
            ax.imshow(render_parts(parts, size=cell), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(held)
                spine.set_color(HELD_OUT_COLOUR)
                spine.set_linewidth(1.5)
            ax.set_xlabel(sub.name.replace("_", " ") + (" (held out)" if held else ""), fontsize=7, labelpad=1,
                          color=HELD_OUT_COLOUR if held else "black")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".rgb.png")
    fig.savefig(tmp, dpi=dpi, facecolor="white")
    plt.close(fig)
    # Flat shading on white has few distinct colours: a 256-colour palette keeps the file small.
    Image.open(tmp).convert("RGB").quantize(256, dither=Image.Dither.NONE).save(path, optimize=True)
    tmp.unlink()
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=CATEGORIES)
    p.add_argument("--instance", type=int, default=0, help="which instance of each subtype (0-based)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell", type=int, default=150, help="pixels per picture")
    args = p.parse_args(argv)
    print(subtype_sheet(args.out, args.categories, args.instance, args.seed, cell=args.cell))


if __name__ == "__main__":
    main()
