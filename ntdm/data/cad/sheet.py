"""A picture sheet of the CAD catalogue: every subtype of the chosen categories, a few instances
each, seen from the front-left (azimuth 30 degrees, elevation 20), flat-shaded.

``python -m ntdm.data.cad.sheet --out subtypes.png [--categories car aeroplane] [--instances 2]``
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from ntdm.data.cad.catalog import CATEGORIES, SUBTYPES, build_instance

ROLE_COLOURS = {"body": (0.55, 0.62, 0.78), "trim": (0.15, 0.15, 0.17), "glass": (0.35, 0.55, 0.6),
                "metal": (0.75, 0.75, 0.72)}


def _draw(ax, parts, azimuth: float, elevation: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    light = np.array([0.3, -0.6, 0.75])
    light /= np.linalg.norm(light)
    for mesh, role in parts:
        tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
        n = np.asarray(mesh.face_normals)
        shade = 0.35 + 0.65 * np.clip(n @ light, 0, 1)
        colours = np.clip(np.array(ROLE_COLOURS[role])[None] * shade[:, None], 0, 1)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none"))
    ax.set_xlim(-0.5, 0.5)
    ax.set_ylim(-0.5, 0.5)
    ax.set_zlim(-0.5, 0.5)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elevation, azim=azimuth)
    ax.set_axis_off()


def subtype_sheet(path: str | os.PathLike, categories=("car", "aeroplane"), instances: int = 2, seed: int = 0,
                  heldout_subtypes: int = 1) -> Path:
    """Write the sheet (PNG) to ``path``: one row per subtype, ``instances`` columns; held-out
    subtypes (the last ``heldout_subtypes`` of each category) are captioned so. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bad = [c for c in categories if c not in SUBTYPES]
    if bad:
        raise ValueError(f"categories: expected names from {list(CATEGORIES)}, got {bad}")
    rows = [(c, k, s) for c in categories for k, s in enumerate(SUBTYPES[c])]
    fig = plt.figure(figsize=(2.2 * instances, 1.9 * len(rows)))
    for r, (cat, k, sub) in enumerate(rows):
        held = k >= len(SUBTYPES[cat]) - heldout_subtypes
        for i in range(instances):
            ax = fig.add_subplot(len(rows), instances, r * instances + i + 1, projection="3d")
            _, parts = build_instance(cat, sub.name, i, seed)
            _draw(ax, parts, azimuth=-60.0, elevation=20.0)  # matplotlib's azimuth -60 = our front-left
            if i == 0:
                ax.set_title(f"{cat}: {sub.name}" + (" (held out)" if held else ""), fontsize=8, loc="left")
    fig.subplots_adjust(0, 0, 1, 0.97, 0.02, 0.25)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--categories", nargs="+", default=["car", "aeroplane"], choices=CATEGORIES)
    p.add_argument("--instances", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print(subtype_sheet(args.out, args.categories, args.instances, args.seed))


if __name__ == "__main__":
    main()
