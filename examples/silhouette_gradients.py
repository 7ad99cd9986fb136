"""Silhouette gradients of a mesh: the Mitsuba backend and the soft raster against a finite difference.

    python examples/silhouette_gradients.py [--out examples_out] [--small] [--seed 0]

A unit sphere (an icosphere) framed to fill half of a 64x80 image, and a target silhouette: the
same sphere moved by (0.1, 0, 0.1) object units. The loss is the silhouette IoU loss

    L = 1 - sum(m t) / sum(m + t - m t)

of the rendered coverage ``m`` against the target's ``t``. Only pixels at the outline change
when the mesh moves, so every derivative of L is silhouette term. Compared:

- along a rigid motion: dL/dt_x and dL/dt_z of a translation t of the whole mesh;
- per vertex: dL/dv of every vertex, its component along the vertex normal, and the cosine
  between the two backends' [V, 3] gradients;
- a finite difference (central, the outline moved by +-1/8 px) of L with the exact coverage
  (the hard raster box-filtering 16 x 16 samples per pixel) as the reference, for the two
  translations and for the vertex with the largest gradient along its normal. The step is small
  because L has a kink there: a rim vertex moved inwards leaves the outline within a fraction of
  a pixel, so a wider difference averages two different slopes.

The Mitsuba gradient is the mean of several estimates (new samples each), reported with its
standard error. Writes ``silhouette_gradients.png`` (the per-vertex normal gradients of both
backends drawn at the vertices' image positions, and the rigid-motion derivatives) and
``silhouette_gradients.json``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import figure, parser, save, seed_everything  # noqa: E402

from ntdm import Camera, make_renderer  # noqa: E402
from ntdm.shading import vertex_normals  # noqa: E402
from ntdm.template import icosphere  # noqa: E402

SHIFT = (0.1, 0.0, 0.1)  # the target's translation, object units (x right-ish, z up)


def iou_loss(mask, target):
    inter = (mask * target).sum()
    return 1.0 - inter / (mask.sum() + target.sum() - inter)


def main(argv=None) -> dict:
    args = parser(__doc__).parse_args(argv)
    seed_everything(args.seed)
    H, W, level, estimates = (32, 40, 2, 4) if args.small else (64, 80, 3, 16)
    verts, faces = icosphere(level)
    texture = torch.ones(7, 4, 4, 1)  # the mask does not depend on the texture
    camera = Camera.framing(1.0, H, W, fill=0.5, azimuth=0.4, elevation=0.3)
    exact = make_renderer("raster", H, W, soft=False, supersample=16)  # box-filtered coverage, the FD reference
    backends = {"mitsuba": make_renderer("mitsuba", H, W, seed=args.seed),  # spp 4, sppp 0.5 (defaults)
                "raster": make_renderer("raster", H, W)}  # soft silhouette, sigma 0.2 (defaults)
    target = exact.render(verts + torch.tensor(SHIFT), faces, verts, texture, camera).mask

    def loss_of(renderer, v):
        return iou_loss(renderer.render(v, faces, verts, texture, camera).mask, target)

    def gradients(renderer):
        t = torch.zeros(3, requires_grad=True)
        v = verts.clone().requires_grad_(True)
        loss = loss_of(renderer, v + t)
        gt, gv = torch.autograd.grad(loss, (t, v))
        return gt, gv

    # ---- gradients: a mean of estimates for Mitsuba, one (deterministic) for the raster ----
    runs = [gradients(backends["mitsuba"]) for _ in range(estimates)]
    gt_m = torch.stack([g for g, _ in runs])
    gv_m = torch.stack([g for _, g in runs])
    gt_r, gv_r = gradients(backends["raster"])
    normals = vertex_normals(verts[None], faces)[0]
    gn_m, gn_r = (gv_m.mean(0) * normals).sum(-1), (gv_r * normals).sum(-1)
    k = int(gn_m.abs().argmax())  # the vertex with the largest normal gradient

    # ---- finite differences of the exact coverage: the outline moves by +-1/8 px ----
    px_unit = float(camera.distance) / camera.focal  # object units per pixel at the sphere's depth
    h = px_unit / 8

    def fd(direction: torch.Tensor) -> float:
        return float(loss_of(exact, verts + h * direction) - loss_of(exact, verts - h * direction)) / (2 * h)

    def fd_vertex(i: int) -> float:
        d = torch.zeros_like(verts)
        d[i] = normals[i]
        return fd(d)

    rows = {
        "dL/dt_x": (fd(torch.tensor([1.0, 0, 0]).expand_as(verts)), gt_m[:, 0], float(gt_r[0])),
        "dL/dt_z": (fd(torch.tensor([0, 0, 1.0]).expand_as(verts)), gt_m[:, 2], float(gt_r[2])),
        f"dL/dn, vertex {k}": (fd_vertex(k), (gv_m[:, k] * normals[k]).sum(-1), float(gn_r[k])),
    }
    numbers = {"image": [H, W], "vertices": int(verts.shape[0]), "estimates": estimates, "fd_step": h,
               "focal": camera.focal, "rows": {}}
    print(f"{verts.shape[0]}-vertex sphere at {H}x{W} (focal {camera.focal:.1f} px), IoU loss against the "
          f"sphere moved by {SHIFT}; Mitsuba: mean of {estimates} estimates +- standard error")
    print(f"{'derivative':<18} {'FD (exact coverage)':>20} {'Mitsuba':>22} {'err':>7} {'soft raster':>12} {'err':>7}")
    for name, (ref, est, ras) in rows.items():
        mean, se = float(est.mean()), float(est.std() / math.sqrt(len(est))) if len(est) > 1 else 0.0
        err_m, err_r = (mean - ref) / abs(ref), (ras - ref) / abs(ref)
        numbers["rows"][name] = {"fd": ref, "mitsuba": mean, "mitsuba_se": se, "mitsuba_rel_err": err_m,
                                 "raster": ras, "raster_rel_err": err_r}
        print(f"{name:<18} {ref:>20.5f} {mean:>13.5f} +- {se:.5f} {100 * err_m:>+6.1f}% {ras:>12.5f} "
              f"{100 * err_r:>+6.1f}%")
    cos = float(torch.nn.functional.cosine_similarity(gv_m.mean(0).flatten(), gv_r.flatten(), dim=0))
    numbers["per_vertex_cosine"] = cos
    numbers["vertex_sign_agreement"] = float(((gn_m * gn_r) > 0).float()[gn_m.abs() > 0.1 * gn_m.abs().max()].mean())
    print(f"per-vertex gradients [V, 3], cosine Mitsuba vs soft raster: {cos:.3f}; same sign along the normal on "
          f"{100 * numbers['vertex_sign_agreement']:.0f} % of the vertices with a gradient above 10 % of the largest")

    # ---- figure: per-vertex normal gradients at the vertices' image positions ----
    plt = figure()
    px, depth = camera.project(verts)
    front = (normals * (camera.center() - verts)).sum(-1) > -0.3  # the visible half and the rim
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), gridspec_kw={"width_ratios": [1, 1, 1.2]})
    cx, cy = camera.principal.tolist()
    r = 0.7 * min(H, W) / 2  # the outline's radius is fill * min(H, W) / 2 = 0.5 * ...: a margin around it
    lim = float(max(gn_m.abs().max(), gn_r.abs().max()))
    for ax, (name, g) in zip(axes[:2], (("Mitsuba (projective sampling)", gn_m), ("soft raster (sigma 0.2)", gn_r))):
        ax.imshow(target.numpy(), cmap="Greys", alpha=0.25, extent=(0, W, H, 0))
        sc = ax.scatter(px[front, 0], px[front, 1], c=g[front], cmap="coolwarm", vmin=-lim, vmax=lim, s=14)
        ax.set_title(f"{name}\ndL/dn per vertex (grey: the target)", fontsize=10)
        ax.set_xlim(cx - r, cx + r), ax.set_ylim(cy + r, cy - r), ax.set_aspect("equal")
    fig.colorbar(sc, ax=axes[:2], shrink=0.8)
    names = list(rows)
    x = torch.arange(len(names)).float()
    for off, key, label in ((-0.25, "fd", "FD (exact coverage)"), (0.0, "mitsuba", "Mitsuba"),
                            (0.25, "raster", "soft raster")):
        vals = [numbers["rows"][n][key] / abs(numbers["rows"][n]["fd"]) for n in names]
        err = [numbers["rows"][n]["mitsuba_se"] / abs(numbers["rows"][n]["fd"]) if key == "mitsuba" else 0
               for n in names]
        axes[2].bar(x + off, vals, 0.25, yerr=err, label=label)
    axes[2].set_xticks(x, names, fontsize=8)
    axes[2].set_title("derivatives / |FD| (Mitsuba: +- 1 standard error)", fontsize=10)
    axes[2].axhline(0, color="k", lw=0.5)
    axes[2].legend(fontsize=8)
    save(fig, args.out, "silhouette_gradients", numbers)
    return numbers


if __name__ == "__main__":
    main()
