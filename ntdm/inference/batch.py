"""Batch inference over a data folder: progress bar, resume (skips images whose result JSON says
``status: "ok"``, in a folder of the same settings: ntdm.export.results.result_stage), ``shard=(i, n)`` (image k goes to shard ``k mod n``), a summary at the end.

An image that cannot be read (image or annotation), whose inference or result writing raises
an exception (any ``Exception``: its type is recorded), or whose result is not finite, gets a
``status: "failed"`` JSON naming the error and its type (ntdm.export.results.write_failure) and
the run goes on with the next image; evaluation counts it as a wrong prediction, a resumed run
tries it again. KeyboardInterrupt and SystemExit still end the run.
"""
from __future__ import annotations

import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ntdm.export.results import result_done, result_path, result_stage, write_failure, write_result
from ntdm.inference.config import InferenceConfig
from ntdm.inference.models import Renderers, renderers_for
from ntdm.inference.pipeline import infer_image, prepare_search_maps
from ntdm.inference.workers import run_parallel
from ntdm.io import to_numpy, write_json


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


def infer_dataset(data_root: str | os.PathLike, out_dir: str | os.PathLike, trained, shapes: dict,
                  cfg: InferenceConfig, backend: str = "mitsuba", subsets: tuple[str, ...] = ("L0",),
                  split: str = "val", categories: list[str] | None = None, shard: tuple[int, int] = (0, 1),
                  limit: int | None = None, seed: int = 0, export_mesh: bool = True,
                  progress: bool = True, search_dir: str | os.PathLike | None = None,
                  overwrite: bool = False, workers: int = 1,
                  model_dirs: tuple[str | os.PathLike, str | os.PathLike] | None = None) -> dict:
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

    ``workers`` > 1 infers the images in that many processes (ntdm.inference.workers), which load
    the models from ``model_dirs`` = (training run folder, shapes root), the folders ``trained``
    and ``shapes`` were loaded from. Every image's result is the one a single process gives with
    the same torch thread count: each image is seeded by its own index, and every image of a
    parallel run, the first included, runs on ``workers_torch_threads(workers)`` torch threads.
    """
    if workers < 1:
        raise ValueError(f"infer_dataset: workers: expected >= 1, got {workers}")
    if workers > 1 and model_dirs is None:
        raise ValueError("infer_dataset: workers > 1 needs model_dirs=(training run folder, shapes root), "
                         "from which the worker processes load the models")
    renderers = renderers_for(trained, cfg, backend)
    out = Path(out_dir)
    stage = result_stage(out, data_root, trained, shapes, cfg, backend, split, categories, seed, subsets)
    stage.begin(overwrite)
    i_shard, n_shard = shard
    t0 = time.perf_counter()
    job = ImageJob(data_root, out, cfg, backend, split, categories, seed, export_mesh, search_dir)
    items = job.items(subsets, limit, shard)
    # One Dr.Jit thread, when asked, makes the Mitsuba fits reproducible (InferenceConfig.render_threads)
    with renderers.render_threads(cfg.render_threads):
        if workers > 1:
            records = run_parallel(job, items, trained, shapes, renderers, workers, model_dirs, progress)
        else:
            records = [job.run(item, trained, shapes, renderers) for item in _progress(items, progress)]
    done = [r for r in records if r["status"] == "ok"]
    failed = [{k: r[k] for k in ("name", "subset", "error", "error_type")} for r in records if r["status"] == "failed"]
    summary = {
        "images_done": len(done), "images_skipped_existing": sum(r["status"] == "skipped" for r in records),
        "images_failed": len(failed), "failed": failed,
        "mean_time_s": float(np.mean([r["time_s"] for r in done])) if done else None,
        "wall_s": time.perf_counter() - t0,
        "backend": backend, "subsets": list(subsets), "shard": f"{i_shard}/{n_shard}", "seed": seed,
        "workers": workers, "config": cfg.to_dict(),
    }
    name = "summary.json" if n_shard == 1 else f"summary_{i_shard}-of-{n_shard}.json"
    write_json(out / name, summary)
    stage.complete()
    return summary


def _progress(items: list, progress: bool):
    from tqdm import tqdm

    return tqdm(items, desc="infer", disable=not progress)


@dataclass
class ImageJob:
    """What inferring one image of a run needs besides the models and renderers (picklable:
    worker processes get the same job)."""

    data_root: str | os.PathLike
    out: Path
    cfg: InferenceConfig
    backend: str
    split: str
    categories: list[str] | None
    seed: int
    export_mesh: bool
    search_dir: str | os.PathLike | None
    _datasets: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_datasets": {}}  # a worker opens its own data sets

    def dataset(self, subset: str):
        from ntdm.data import Pascal3DDataset

        if subset not in self._datasets:
            self._datasets[subset] = Pascal3DDataset(self.data_root, split=self.split, categories=self.categories,
                                                     subset=subset)
        return self._datasets[subset]

    def items(self, subsets: tuple[str, ...], limit: int | None = None,
              shard: tuple[int, int] = (0, 1)) -> list[tuple[str, int]]:
        """The (subset, index) of every image a run covers, in order: the first ``limit`` of each
        subset, then those of the shard (index k goes to shard ``k mod n``)."""
        i_shard, n_shard = shard
        items = []
        for subset in subsets:
            n = len(self.dataset(subset))
            n = n if limit is None else min(limit, n)
            items += [(subset, k) for k in range(n) if k % n_shard == i_shard]
        return items

    def done(self, item: tuple[str, int]) -> bool:
        """Whether image ``item`` = (subset, index) has a finished result (ntdm.export.results.result_done)."""
        subset, k = item
        # the data set's name is known even when the image or its annotation cannot be read
        return result_done(result_path(self.out, subset, self.dataset(subset).name(k)))

    def record(self, item: tuple[str, int], status: str, **fields) -> dict:
        """The record of image ``item`` that :meth:`run` returns: {"status", "name", "subset",
        "time_s", "error", "error_type"}, those not in ``fields`` None."""
        subset, k = item
        return {"status": status, "name": self.dataset(subset).name(k), "subset": subset, "time_s": None,
                "error": None, "error_type": None, **fields}

    def prepare_maps(self, item: tuple[str, int], trained, shapes: dict, renderers: Renderers,
                     categories: list[str] | None = None, render: bool = True) -> list[str]:
        """The categories (of ``categories``, default the run's) whose search maps image ``item``
        would render, rendered now with ``render`` (ntdm.inference.pipeline.prepare_search_maps);
        [] when its image cannot be read or its maps cannot be prepared (a bad category, a bad
        image size): its own inference then meets the same error and records it as its failure."""
        subset, k = item
        try:
            data = self.dataset(subset)[k]
            return prepare_search_maps(data["image"], data["camera"], trained, shapes, renderers, self.cfg,
                                       categories=categories or self.categories, search_dir=self.search_dir,
                                       render=render)
        except (OSError, ValueError):
            return []

    def run(self, item: tuple[str, int], trained, shapes: dict, renderers: Renderers) -> dict:
        """Infer image ``item`` = (subset, index) unless its result is done; write its result (or
        its failure) and return {"status": "ok" | "failed" | "skipped", "name", "subset",
        "time_s", "error", "error_type"}."""
        if self.done(item):
            return self.record(item, "skipped")
        subset, k = item
        ds = self.dataset(subset)
        # One generator per image, seeded by (seed, subset, index): resumed, sharded and parallel
        # runs give the same result for an image as a single uninterrupted run.
        image_seed = zlib.crc32(f"{self.seed}/{subset}/{k}".encode())
        g = torch.Generator().manual_seed(image_seed)
        renderers.reseed(image_seed & 0x7FFFFFFF)  # Mitsuba's samples too
        try:
            data = ds[k]  # OSError / ValueError: an unreadable image or annotation (the message names it)
            res = infer_image(data["image"], data["camera"], trained, shapes, renderers, self.cfg,
                              categories=self.categories, generator=g, search_dir=self.search_dir)
            check_finite(res)
            # Writing the results is part of the image: an exporter error (e.g. a tensor on the
            # wrong device) fails this image, not the run. write_result writes the JSON last, so
            # the failure JSON below replaces no finished result.
            img = (to_numpy(data["image"].permute(1, 2, 0)) * 255 + 0.5).astype(np.uint8)
            write_result(self.out, data["name"], subset, img, res, shapes[res.fit.category], self.backend,
                         self.seed, self.cfg.steps, export_mesh=self.export_mesh)
        except Exception as err:  # this image only, whatever the type: record it with its type, go on
            write_failure(self.out, ds.name(k), subset, err, self.backend, self.seed)
            return self.record(item, "failed", error=str(err), error_type=type(err).__name__)
        return self.record(item, "ok", time_s=res.time_s)
