"""Recover a translation, and a scale, from a target silhouette with each backend.

    python examples/silhouette_fit.py [--out examples_out] [--small] [--seed 0]

The target is the exact silhouette (the hard raster box-filtering 16 x 16 samples per pixel) of a
unit sphere moved by ``T_TRUE`` and, in a second problem, scaled by ``S_TRUE``. Starting from the
sphere at the origin with scale 1, Adam minimises the silhouette IoU loss
``1 - sum(m t) / sum(m + t - m t)`` of each backend's rendered coverage ``m`` over the
translation (the scale known) or over the log scale (the translation known). Only the outline
carries a gradient, so each fit converges to what its backend's silhouette gradient points at:
the Mitsuba backend's is unbiased; the soft raster's blurred outline is wider than the object, so
it settles where its blurred mask matches the target, farther away or smaller.

A sphere's outline cannot tell its depth from its scale (both change only the outline's radius),
so the two are recovered in separate problems. Writes ``silhouette_fit.png`` (the errors per
step, and the final outlines) and ``silhouette_fit.json``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import figure, parser, save, seed_everything  # noqa: E402

from ntdm import Camera, make_renderer  # noqa: E402
from ntdm.template import icosphere  # noqa: E402

T_TRUE = (0.12, -0.08, 0.14)  # object units; |T_TRUE| = 0.20
S_TRUE = 1.15


def iou_loss(mask, target):
    inter = (mask * target).sum()
    return 1.0 - inter / (mask.sum() + target.sum() - inter)


def fit(renderer, verts, faces, texture, camera, target, what: str, steps: int, lr: float):
    """Adam on the translation (``what="translation"``) or the log scale; returns the parameter per step."""
    t = torch.zeros(3, requires_grad=True)
    log_s = torch.zeros((), requires_grad=True)
    params = [t] if what == "translation" else [log_s]
    opt = torch.optim.Adam(params, lr=lr)
    history = []
    with renderer.loop_threads():
        for _ in range(steps):
            v = (verts * log_s.exp() + t) if what == "translation" else (verts * log_s.exp() + torch.tensor(T_TRUE))
            mask = renderer.render(v, faces, verts, texture, camera).mask
            loss = iou_loss(mask, target)
            opt.zero_grad()
            loss.backward()
            opt.step()
            history.append((t.detach().clone() if what == "translation" else log_s.detach().exp().clone(), float(loss.detach())))
    return history


def main(argv=None) -> dict:
    args = parser(__doc__).parse_args(argv)
    seed_everything(args.seed)
    H, W, level, steps = (32, 40, 2, 25) if args.small else (64, 80, 3, 40)
    verts, faces = icosphere(level)
    texture = torch.ones(7, 4, 4, 1)
    camera = Camera.framing(1.3, H, W, fill=0.6, azimuth=0.4, elevation=0.3)  # room for the moved sphere
    exact = make_renderer("raster", H, W, soft=False, supersample=16)
    t_true = torch.tensor(T_TRUE)
    view_axis = camera.center() / camera.center().norm()  # from the object towards the camera
    targets = {"translation": exact.render(verts + t_true, faces, verts, texture, camera).mask,
               "scale": exact.render(verts * S_TRUE + t_true, faces, verts, texture, camera).mask}
    numbers: dict = {"image": [H, W], "vertices": int(verts.shape[0]), "steps": steps, "t_true": list(T_TRUE),
                     "s_true": S_TRUE, "fits": {}}
    curves = {}
    print(f"{verts.shape[0]}-vertex sphere at {H}x{W}, target moved by {T_TRUE} (|t| = {float(t_true.norm()):.3f}) "
          f"or scaled by {S_TRUE}; {steps} Adam steps")
    print(f"{'backend':<8} {'translation error':>18} {'of which along the view axis':>29} {'scale':>8} {'scale error':>12}")
    for backend in ("mitsuba", "raster"):
        renderer = make_renderer(backend, H, W, **({"seed": args.seed} if backend == "mitsuba" else {}))
        th = fit(renderer, verts, faces, texture, camera, targets["translation"], "translation", steps, lr=0.02)
        sh = fit(renderer, verts, faces, texture, camera, targets["scale"], "scale", steps, lr=0.02)
        t_err = [float((t - t_true).norm()) for t, _ in th]
        s_err = [float(s - S_TRUE) for s, _ in sh]
        along = float((th[-1][0] - t_true) @ view_axis)  # positive: nearer the camera than the target
        curves[backend] = (t_err, s_err)
        numbers["fits"][backend] = {"translation": th[-1][0].tolist(), "translation_error": t_err[-1],
                                    "translation_error_start": float(t_true.norm()),
                                    "translation_error_along_view": along, "scale": float(sh[-1][0]),
                                    "scale_error": s_err[-1], "loss_translation": th[-1][1], "loss_scale": sh[-1][1]}
        print(f"{backend:<8} {float(t_true.norm()):>7.3f} -> {t_err[-1]:<8.3f} {along:>+29.3f} {float(sh[-1][0]):>8.3f} "
              f"{s_err[-1]:>+12.3f}")

    plt = figure()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for backend, (t_err, s_err) in curves.items():
        axes[0].plot(t_err, label=backend)
        axes[1].plot(s_err, label=backend)
    axes[0].set(title="translation error |t - t_true|", xlabel="Adam step", yscale="log")
    axes[1].set(title="scale error s - s_true", xlabel="Adam step")
    axes[1].axhline(0, color="k", lw=0.5)
    for ax in axes[:2]:
        ax.legend()
    axes[2].imshow(targets["translation"].numpy(), cmap="Greys", alpha=0.3)
    for backend, colour in (("mitsuba", "tab:blue"), ("raster", "tab:orange")):
        t_fit = torch.tensor(numbers["fits"][backend]["translation"])
        m = exact.render(verts + t_fit, faces, verts, texture, camera).mask
        axes[2].contour(m.numpy(), levels=[0.5], colors=colour)
    axes[2].set_title("target (grey); fitted outlines: Mitsuba blue, raster orange", fontsize=9)
    save(fig, args.out, "silhouette_fit", numbers)
    return numbers


if __name__ == "__main__":
    main()
