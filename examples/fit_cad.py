"""Fit a deformable mesh to CAD models: a sphere template deformed into procedural cars.

    python examples/fit_cad.py [--out examples_out] [--small] [--seed 0]

Builds the first CAD models of the category "car" (``ntdm.data.cad``, the generator's procedural
cars; the ``data`` extra), fits one deformable mesh ``Gamma(z) = s * (v + Psi(v, z))`` to all of
them at once (``ntdm.geometry.fit_shape_model``; one one-hot latent ``z`` per CAD model), and
compares each fitted shape with its CAD mesh: the two-way surface (Chamfer) distance and the
Hausdorff distance over the CAD mesh's bounding-box diagonal, against the same distances of the
undeformed template (the fit must close most of that gap), and the faces that fold over.
Writes ``fit_cad.png`` (each CAD model and its fit from the side, the front and above) and
``fit_cad.json``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import figure, parser, save, seed_everything  # noqa: E402

from ntdm.extras import require  # noqa: E402
from ntdm.geometry import ShapeFitConfig, fit_shape_model  # noqa: E402
from ntdm.geometry.quality import chamfer_distance  # noqa: E402

CATEGORY = "car"


def main(argv=None) -> dict:
    args = parser(__doc__).parse_args(argv)
    require("data", "examples/fit_cad.py")  # the procedural CAD models
    from ntdm.data.cad import build_cad_model

    seed_everything(args.seed)
    n_models, config = (2, ShapeFitConfig.fast(steps=60, level=2, eval_samples=4000)) if args.small else \
        (3, ShapeFitConfig.fast())
    cads = [build_cad_model(CATEGORY, i, seed=args.seed).mesh for i in range(1, n_models + 1)]
    names = [f"{i:02d}" for i in range(1, n_models + 1)]
    model, report = fit_shape_model(cads, names, CATEGORY, config, seed=args.seed, progress=False)

    numbers: dict = {"category": CATEGORY, "steps": config.steps, "level": config.level,
                     "template_vertices": int(model.template.shape[0]), "time_s": report["time_s"], "models": []}
    print(f"fitted a level-{config.level} template ({model.template.shape[0]} vertices) to {n_models} {CATEGORY} "
          f"CAD models in {config.steps} steps ({report['time_s']:.0f} s)")
    print(f"{'model':<6} {'Chamfer, % of bbox diag':>24} {'undeformed template':>20} {'Hausdorff %':>12} "
          f"{'flipped faces':>14}")
    g = torch.Generator().manual_seed(args.seed)
    with torch.no_grad():
        start = model.template * model.scale  # Psi's last layer starts at zero: the template, scaled
        for k, (cad, row) in enumerate(zip(cads, report["meshes"])):
            cv = torch.tensor(cad.vertices, dtype=torch.float32)
            cf = torch.tensor(cad.faces, dtype=torch.int64)
            diag = float(np.linalg.norm(cad.bounds[1] - cad.bounds[0]))
            before = chamfer_distance(start, model.faces, cv, cf, config.eval_samples, g)["chamfer"] / diag
            numbers["models"].append({"name": names[k], "chamfer_rel": row["chamfer_rel"], "template_chamfer_rel": before,
                                      "hausdorff_rel": row["hausdorff_rel"], "flipped_faces": row["flipped_faces"]})
            print(f"{names[k]:<6} {100 * row['chamfer_rel']:>24.2f} {100 * before:>20.2f} "
                  f"{100 * row['hausdorff_rel']:>12.1f} {row['flipped_faces']:>14d}")

        plt = figure()
        views = (("side (y, z)", 1, 2), ("front (x, z)", 0, 2), ("above (x, y)", 0, 1))
        fig, axes = plt.subplots(n_models, 3, figsize=(11, 2.6 * n_models), squeeze=False)
        for k, cad in enumerate(cads):
            fitted = model(model.one_hot(k + 1)).numpy()
            for ax, (title, i, j) in zip(axes[k], views):
                ax.tripcolor(cad.vertices[:, i], cad.vertices[:, j], cad.faces, np.zeros(len(cad.faces)),
                             cmap="Greys", vmin=-1, vmax=1, shading="flat", alpha=0.6)
                ax.triplot(fitted[:, i], fitted[:, j], model.faces.numpy(), color="tab:blue", lw=0.2)
                ax.set_aspect("equal"), ax.set_xticks([]), ax.set_yticks([])
                ax.set_title(f"CAD {names[k]} (grey) and its fit (blue), {title}", fontsize=8)
        save(fig, args.out, "fit_cad", numbers)
    return numbers


if __name__ == "__main__":
    main()
