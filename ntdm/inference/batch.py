"""Batch inference over a data folder: progress bar, resume (skips images whose result JSON says
``status: "ok"``, in a folder of the same settings: ntdm.export.results.result_stage), ``shard=(i, n)`` (image k goes to shard ``k mod n``), a summary at the end.

An image that cannot be read (image or annotation), whose inference raises a ValueError or a
RuntimeError, or whose result is not finite, gets a ``status: "failed"`` JSON naming the error
(ntdm.export.results.write_failure) and the run goes on with the next image; evaluation counts
it as a wrong prediction, a resumed run tries it again.
"""
from __future__ import annotations

import os
import time
import zlib
from pathlib import Path

import numpy as np
import torch

from ntdm.determinism import deterministic
from ntdm.export.results import result_done, result_path, result_stage, write_failure, write_result
from ntdm.inference.config import InferenceConfig
from ntdm.inference.pipeline import Renderers, infer_image
from ntdm.io import write_json
from ntdm.renderer import drjit_threads


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n; None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard: expected i/n with integers (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard: expected 0 <= i < n, got {text!r}")
    return i, n


def load_models(model_dir: str | os.PathLike, shapes_dir: str | os.PathLike, device: str | torch.device = "cpu"):
    """(TrainedModel, {category: DeformableMesh}) from a training run and a shapes root, on
    ``device`` (inference then runs there: see ntdm.device)."""
    from ntdm.geometry import load_shape_models
    from ntdm.training.artifacts import load_trained

    trained = load_trained(model_dir, map_location=device)
    shapes = load_shape_models(shapes_dir, map_location=device)
    for m in shapes.values():
        m.to(device).eval()
        for p in m.parameters():
            p.requires_grad_(False)  # inference optimises z and s', never the shape network
    return trained, shapes


# `ntdm infer` and `ntdm demo` exit with this status when any image failed (after the others)
EXIT_IMAGES_FAILED = 3


class NonFiniteResultError(ValueError):
    """Inference returned NaN/inf in the pose, the loss or the mesh."""


def check_finite(res) -> None:
    """Raise :class:`NonFiniteResultError` naming the fields of an ImageResult that are not finite."""
    h = res.fit.result
    values = {"R": res.R, "T": res.T, "loss": res.fit.loss, "azimuth": h.azimuth, "elevation": h.elevation,
              "theta": h.theta, "distance": h.distance, "verts": res.fit.verts}
    bad = [k for k, v in values.items() if v is not None and not torch.isfinite(torch.as_tensor(v)).all()]
    if bad:
        raise NonFiniteResultError(f"non-finite {', '.join(bad)} in the fit of category {res.category!r}")


@deterministic()
def renderers_for(trained, cfg: InferenceConfig, backend: str = "mitsuba") -> Renderers:
    """The renderers inference uses for ``trained``: ``cfg``'s renderer settings, with the
    model's view-bin temperature unless those set one."""
    settings = dict(cfg.renderer_settings)
    settings.setdefault("temperature", float(trained.temperature))
    return Renderers(backend, **settings)


def infer_dataset(data_root: str | os.PathLike, out_dir: str | os.PathLike, trained, shapes: dict,
                  cfg: InferenceConfig, backend: str = "mitsuba", subsets: tuple[str, ...] = ("L0",),
                  split: str = "val", categories: list[str] | None = None, shard: tuple[int, int] = (0, 1),
                  limit: int | None = None, seed: int = 0, export_mesh: bool = True,
                  progress: bool = True, search_dir: str | os.PathLike | None = None,
                  overwrite: bool = False) -> dict:
    """Run :func:`infer_image` on every image of ``split`` in each subset; write results under
    ``out_dir`` (see ntdm.export.results) and ``out_dir/summary[_i-of-n].json``; return the summary
    (``images_done``, ``images_skipped_existing``, ``images_failed`` and ``failed``: a list of
    ``{name, subset, error, error_type}``, ...).

    ``categories`` restricts the images (by ground truth) and the candidates considered; the
    candidates are every category the model knows unless ``categories`` is given. ``limit``
    caps the images per subset (the first ones, before sharding). ``search_dir`` keeps the
    pre-rendered search maps on disk (ntdm.inference.search_maps; e.g. ``MODEL/search_maps``),
    so later runs with the same model and settings do not render them again. ``out_dir`` resumes
    (finished images are skipped) only with the same settings, inputs and code
    (ntdm.export.results.result_stage), else StaleOutputError; ``overwrite`` deletes its results first.
    """
    from tqdm import tqdm

    from ntdm.data import Pascal3DDataset

    renderers = renderers_for(trained, cfg, backend)
    out = Path(out_dir)
    stage = result_stage(out, data_root, trained, shapes, cfg, backend, split, categories, seed, subsets)
    stage.begin(overwrite)
    done, skipped, failed, times = 0, 0, [], []
    i_shard, n_shard = shard
    t0 = time.perf_counter()
    # One Dr.Jit thread, when asked, makes the Mitsuba fits reproducible (InferenceConfig.render_threads)
    with drjit_threads(cfg.render_threads if backend == "mitsuba" else None):
        for subset in subsets:
            ds = Pascal3DDataset(data_root, split=split, categories=categories, subset=subset)
            n = len(ds) if limit is None else min(limit, len(ds))
            todo = [k for k in range(n) if k % n_shard == i_shard]
            for k in tqdm(todo, desc=f"infer {subset}", disable=not progress):
                name = ds.name(k)  # known even when the image or its annotation cannot be read
                if result_done(result_path(out, subset, name)):
                    skipped += 1
                    continue
                # One generator per image, seeded by (seed, subset, index): resumed and sharded runs
                # give the same result for an image as a single uninterrupted run.
                image_seed = zlib.crc32(f"{seed}/{subset}/{k}".encode())
                g = torch.Generator().manual_seed(image_seed)
                renderers.reseed(image_seed & 0x7FFFFFFF)  # Mitsuba's samples too
                try:
                    item = ds[k]  # OSError / ValueError: an unreadable image or annotation (the message names it)
                    res = infer_image(item["image"], item["camera"], trained, shapes, renderers, cfg,
                                      categories=categories, generator=g, search_dir=search_dir)
                    check_finite(res)
                except (OSError, ValueError, RuntimeError) as err:  # this image only: record it, go on
                    write_failure(out, name, subset, err, backend, seed)
                    failed.append({"name": name, "subset": subset, "error": str(err), "error_type": type(err).__name__})
                    continue
                img = (item["image"].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
                write_result(out, item["name"], subset, img, res, shapes[res.fit.category], backend, seed, cfg.steps,
                             export_mesh=export_mesh)
                done += 1
                times.append(res.time_s)
    summary = {
        "images_done": done, "images_skipped_existing": skipped, "images_failed": len(failed), "failed": failed,
        "mean_time_s": float(np.mean(times)) if times else None, "wall_s": time.perf_counter() - t0,
        "backend": backend, "subsets": list(subsets), "shard": f"{i_shard}/{n_shard}", "seed": seed,
        "config": cfg.to_dict(),
    }
    name = "summary.json" if n_shard == 1 else f"summary_{i_shard}-of-{n_shard}.json"
    write_json(out / name, summary)
    stage.complete()
    return summary
