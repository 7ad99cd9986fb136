"""Inference on one image through the Python API, with its overlay.

    python examples/infer_one_image.py [--run runs/demo] [--split test] [--subset L3] [--index 0]
                                       [--out examples_out] [--small] [--seed 0]

The steps of ``ntdm infer`` for a single image: load the trained model and the shape models
(``ntdm.inference.load_models``), read one image and its camera from the data set
(``ntdm.data.Pascal3DDataset``: the camera's principal point, focal length and size; its pose is
what inference finds), run render-and-compare (``ntdm.inference.infer_image`` with the CPU
defaults of ``ntdm.inference.cpu_config``), and draw the result (``ntdm.export.overlay_image``:
green the visible part, red the occluded part, yellow the amodal outline, the object's axes at
the fitted pose). Prints the prediction against the annotation: class, pose error
``||logm(R_pred^T R_gt)||_F / sqrt(2)`` (between 0 and 180 degrees) and the amodal mask's IoU.

Without ``--run`` it trains a tiny model first (``examples/_tiny_run.py``), whose predictions are
those of a barely trained model. Writes ``infer_one_image.png`` and ``infer_one_image.json``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import figure, parser, save, seed_everything  # noqa: E402
from _tiny_run import add_run_argument, trained_run  # noqa: E402

from ntdm.camera import pose_rotation, rotation_error  # noqa: E402
from ntdm.data import Pascal3DDataset  # noqa: E402
from ntdm.export.overlay import overlay_image  # noqa: E402
from ntdm.inference import cpu_config, infer_image, load_models  # noqa: E402
from ntdm.inference.batch import renderers_for  # noqa: E402


def main(argv=None) -> dict:
    p = parser(__doc__)
    add_run_argument(p)
    p.add_argument("--split", default="test", choices=("val", "test"))
    p.add_argument("--subset", default="L0", help="L0..L3 (occlusion level) or an OOD nuisance")
    p.add_argument("--index", type=int, default=0, help="which image of the subset")
    args = p.parse_args(argv)
    seed_everything(args.seed)
    run = trained_run(args)
    trained, shapes = load_models(run / "train", run / "shapes")
    item = Pascal3DDataset(run / "data", split=args.split, subset=args.subset)[args.index]
    # --small: a coarse search grid (8 azimuths x 2 elevations), one category fitted, 8 steps
    cfg = cpu_config(steps=8, n_azimuth=8, n_elevation=2, n_theta=1, prune_top=1) if args.small else cpu_config()
    renderers = renderers_for(trained, cfg, "mitsuba")
    res = infer_image(item["image"], item["camera"], trained, shapes, renderers, cfg,
                      generator=torch.Generator().manual_seed(args.seed))

    R_gt = pose_rotation(item["azimuth"], item["elevation"], item["theta"])
    err = math.degrees(float(rotation_error(res.R, R_gt)))
    numbers = {"run": str(run), "image": item["name"], "split": args.split, "subset": args.subset,
               "true_category": item["category"], "category": res.category, "pose_error_deg": err,
               "loss": float(res.fit.loss), "time_s": res.time_s,
               "steps_used": {c: f.steps for c, f in res.fits.items()}}
    if item["amodal_mask"] is not None:
        gt, pred = item["amodal_mask"], res.amodal_mask
        numbers["amodal_iou"] = float((gt & pred).sum() / (gt | pred).sum().clamp_min(1))
    h = res.fit.result
    print(f"{item['name']} ({args.split}, {args.subset}): class {item['category']} -> {res.category}; "
          f"pose (azimuth, elevation, theta) true ({item['azimuth']:.2f}, {item['elevation']:.2f}, {item['theta']:.2f}) "
          f"fitted ({float(h.azimuth):.2f}, {float(h.elevation):.2f}, {float(h.theta):.2f}) rad: error {err:.1f} deg; "
          + (f"amodal IoU {numbers['amodal_iou']:.3f}; " if "amodal_iou" in numbers else "")
          + f"loss {numbers['loss']:.4f}, {res.time_s:.1f} s")

    image = (item["image"].permute(1, 2, 0).numpy() * 255).round().astype("uint8")
    over = overlay_image(image, res.visible_mask.numpy(), res.occlusion_mask.numpy(), res.amodal_mask.numpy(),
                         res.camera)
    plt = figure()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
    axes[0].imshow(image)
    axes[0].set_title(f"{item['name']} ({item['category']})", fontsize=9)
    axes[1].imshow(over)
    axes[1].set_title(f"-> {res.category}, pose error {err:.1f} deg", fontsize=9)
    for ax in axes:
        ax.set_xticks([]), ax.set_yticks([])
    save(fig, args.out, "infer_one_image", numbers)
    return numbers


if __name__ == "__main__":
    main()
