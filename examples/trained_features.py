"""Render a trained category's neural features, and the view-bin coefficients that blend them.

    python examples/trained_features.py [--run runs/demo] [--out examples_out] [--small] [--seed 0]

Loads a trained model (``ntdm.training.load_trained``) and the category's deformable mesh
(``ntdm.geometry.load_shape_models``), takes the average shape, and renders at a few azimuths,
with the Mitsuba backend:

- the rendered features ``F' = sum_b alpha_b Theta_b(uv)`` (shown by their first three principal
  components as RGB), whose norm is at most 1 because each texel is a unit vector and the
  coefficients of a pixel are a convex combination;
- the per-pixel view coefficients ``alpha_b = softmax_b(T dot(d, R_b n))`` of the ``b`` view bins
  (``ntdm.shading.view_coefficients`` on the G-buffer's normals and the rays to the camera),
  which sum to 1: each bin's texture dominates the views it was learned from.

Without ``--run`` it trains a tiny model first (``examples/_tiny_run.py``). Writes
``trained_features.png`` and ``trained_features.json``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import figure, parser, save, seed_everything  # noqa: E402
from _tiny_run import add_run_argument, trained_run  # noqa: E402

from ntdm import Camera, make_renderer  # noqa: E402
from ntdm.geometry import load_shape_models  # noqa: E402
from ntdm.shading import bin_rotations, view_coefficients  # noqa: E402
from ntdm.training import load_trained  # noqa: E402


def pca_rgb(features: torch.Tensor, hit: torch.Tensor) -> torch.Tensor:
    """[C, H, W] features -> [H, W, 3] in [0, 1]: the first three principal components on the object."""
    x = features.permute(1, 2, 0)[hit]  # [N, C]
    x = x - x.mean(0)
    _, _, v = torch.linalg.svd(x, full_matrices=False)
    pcs = x @ v[:3].T
    pcs = (pcs - pcs.min(0).values) / (pcs.max(0).values - pcs.min(0).values).clamp_min(1e-8)
    rgb = torch.ones(*hit.shape, 3)
    rgb[hit] = pcs
    return rgb


def main(argv=None) -> dict:
    p = parser(__doc__)
    add_run_argument(p)
    p.add_argument("--category", default=None, help="default: the model's first category")
    args = p.parse_args(argv)
    seed_everything(args.seed)
    run = trained_run(args)
    trained = load_trained(run / "train")
    shapes = load_shape_models(run / "shapes")
    category = args.category or trained.categories[0]
    model, texture = shapes[category], trained.textures[category]  # texture [b, q, q, d]
    H, W = (48, 60) if args.small else (120, 150)
    azimuths = (0.6, 2.2) if args.small else (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
    with torch.no_grad():
        verts = model(model.average_latent())
        renderer = make_renderer("mitsuba", H, W, temperature=float(trained.temperature), seed=args.seed,
                                 vary_seed=False)
        rotations = bin_rotations(texture.shape[0])
        rows = []
        for a in azimuths:
            camera = Camera.framing(verts, H, W, fill=0.8, azimuth=a, elevation=0.25)
            out = renderer.render(verts, model.faces, model.template, texture, camera)
            gb = renderer.gbuffer(verts, model.faces, model.template, camera)
            to_camera = -camera.ray_directions()  # unit, from the surface towards the camera (object frame)
            alpha = view_coefficients(gb.normal, to_camera, rotations, float(trained.temperature))  # [H, W, b]
            rows.append((a, out, gb, alpha))

    numbers: dict = {"run": str(run), "category": category, "bins": int(texture.shape[0]),
                     "texel_size": int(texture.shape[1]), "channels": int(texture.shape[-1]),
                     "temperature": float(trained.temperature), "views": []}
    print(f"{category}: texture [b={texture.shape[0]}, q={texture.shape[1]}, q, d={texture.shape[-1]}], "
          f"temperature {float(trained.temperature):g}, {verts.shape[0]} vertices; per view, the mean coefficient "
          f"of each bin over the object's pixels")
    for a, out, gb, alpha in rows:
        hit = gb.hit
        norms = out.features.norm(dim=0)[hit]
        mean_alpha = alpha[hit].mean(0)
        view = {"azimuth": a, "pixels": int(hit.sum()), "max_feature_norm": float(norms.max()),
                "max_alpha_sum_error": float((alpha[hit].sum(-1) - 1).abs().max()),
                "mean_alpha": mean_alpha.tolist(), "dominant_bin": int(mean_alpha.argmax())}
        numbers["views"].append(view)
        print(f"azimuth {math.degrees(a):5.0f} deg: {view['pixels']:5d} px, max |F'| {view['max_feature_norm']:.3f}, "
              f"max |sum_b alpha_b - 1| {view['max_alpha_sum_error']:.1e}, mean alpha_b "
              + " ".join(f"{x:.2f}" for x in mean_alpha.tolist()) + f" (bin {view['dominant_bin']} dominates)")

    plt = figure()
    b = texture.shape[0]
    fig, axes = plt.subplots(len(rows), b + 1, figsize=(1.9 * (b + 1), 1.7 * len(rows)), squeeze=False)
    for r, (a, out, gb, alpha) in enumerate(rows):
        axes[r, 0].imshow(pca_rgb(out.features, gb.hit).numpy())
        axes[r, 0].set_title(f"features, az {math.degrees(a):.0f}", fontsize=8)
        for k in range(b):
            axes[r, k + 1].imshow(torch.where(gb.hit, alpha[..., k], torch.nan).numpy(), vmin=0, vmax=1,
                                  cmap="viridis")
            axes[r, k + 1].set_title(f"alpha_{k}", fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([]), ax.set_yticks([])
    save(fig, args.out, "trained_features", numbers)
    return numbers


if __name__ == "__main__":
    main()
