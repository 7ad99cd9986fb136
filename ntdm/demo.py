"""The end-to-end demo: data -> shapes -> training -> inference (clean and occluded) -> metrics.

Every stage is the public function of its part, with CPU-sized defaults chosen so the whole run
fits in 20 minutes on a 2-core CPU (docs/demo.md gives the measured time; each default that a
measurement chose links its record in docs/decisions/). Each stage resumes by the rule of
ntdm.fingerprint: a second run with the same settings and code reuses finished stages; one whose
settings, inputs or code differ stops, naming what changed and the ``--overwrite STAGE`` that
recomputes it and the stages that read it (:data:`DEMO_STAGES`). The same stages at full size
are docs/demo.md's "Full-size recipe".
"""
from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from ntdm.settings import (
    ALL_OF,
    INT,
    NON_NEGATIVE_INT,
    NON_NEGATIVE_NUMBER,
    ONE_OF,
    OPTIONAL_POSITIVE_INT,
    POSITIVE_INT,
    POSITIVE_NUMBER,
    PROBABILITY,
    Check,
    Settings,
    setting,
)

if TYPE_CHECKING:
    from ntdm.inference.config import InferenceConfig
    from ntdm.training import TrainConfig

NAME = Check(lambda v: isinstance(v, str) and bool(v), "a non-empty str")
NAMES = Check(lambda v: isinstance(v, tuple) and all(NAME.ok(x) for x in v), "a tuple of names")
OPTIONAL_INT = Check(lambda v: v is None or INT.ok(v), "an int or None")
# 0 or None: the feature is off (prune_top: fit every category; render_threads: all cores;
# baseline_epochs: train_epochs)
OPTIONAL_NON_NEGATIVE_INT = Check(lambda v: v is None or NON_NEGATIVE_INT.ok(v), "an int >= 0 or None")


# What --compare can add, in the order it runs: the Table-3 ablations (as inference settings), the
# other rendering backend, the single-bin model (b = 1, a second training) and the feed-forward
# baselines (two more trainings)
COMPARE_ROWS = ("ablations", "backend", "single-bin", "baselines")


def check_compare_rows(rows: tuple[str, ...]) -> tuple[str, ...]:
    """``rows`` if every name is one of :data:`COMPARE_ROWS`, else a ValueError naming the others."""
    bad = [r for r in rows if r not in COMPARE_ROWS]
    if bad:
        raise ValueError(f"compare: unknown row group(s) {bad}; expected any of {COMPARE_ROWS}")
    return rows

# The feed-forward baselines: task of ntdm.baselines.FeedForward -> method name; trained under
# OUT/baselines/TASK. `--compare baselines` adds the two separate networks of the paper.
BASELINE_NAMES = {"pose": "Res-Pose", "class": "Res-Class", "pose+class": "Res-Pose+Class (one network)"}
BASELINES = (("pose", "Res-Pose"), ("class", "Res-Class"))


@dataclass(frozen=True)
class DemoSettings(Settings):
    """The demo's settings (every field checked on construction: ntdm.settings)."""

    categories: tuple[str, ...] = setting(("car", "aeroplane"), NAMES)
    # Training images per category: the number of images, not of epochs, limits the features at
    # this size, and twice as many did not pay for their time: docs/decisions/011-demo-training-images.md
    per_category: int = setting(128, POSITIVE_INT)
    levels: tuple[str, ...] = setting(("L0", "L1", "L2", "L3"), NAMES)  # clean and the three occlusion levels
    # Evaluation splits, drawn alike: settings are chosen on `val`; the demo reports `eval_split`,
    # the held-out `test` images, which chose nothing.
    val_per_level: int = setting(8, NON_NEGATIVE_INT)  # per category
    test_per_level: int = setting(16, NON_NEGATIVE_INT)  # per category
    eval_split: str = setting("test", ONE_OF(("val", "test")))
    # OOD subsets (shape, subtype, pose, texture, context, weather): Table 2 columns. "shape": held-out
    # instances of the training subtypes; "subtype": the held-out subtype (ntdm.data.cad.CadLayout).
    nuisances: tuple[str, ...] = setting(("shape", "subtype"), NAMES)
    val_per_nuisance: int = setting(8, NON_NEGATIVE_INT)  # per category (val and test alike)
    # The domain-shift split (a second image pipeline, ntdm.data.shift), reported beside the test
    # split: images per category, each in every level; 0 = none.
    shift_per_level: int = setting(16, NON_NEGATIVE_INT)
    # Crop size: with stride-8 features a 128x160 crop leaves an aeroplane a few dozen feature
    # cells, too few for its correspondences; 256x320 did not pay: docs/decisions/010-demo-crop-size.md
    height: int = setting(192, POSITIVE_INT)
    width: int = setting(240, POSITIVE_INT)
    # keeps the object at the same relative size as the generator's default
    focal: float = setting(840.0, POSITIVE_NUMBER)
    spp: int = setting(4, POSITIVE_INT)
    # CAD models (ntdm.data.cad.CadLayout): training instances per subtype, held-out instances per
    # subtype, held-out subtypes (the catalogue's last), training subtypes (None: all the others)
    instances: int = setting(2, POSITIVE_INT)
    heldout_instances: int = setting(1, NON_NEGATIVE_INT)
    heldout_subtypes: int = setting(1, NON_NEGATIVE_INT)
    train_subtypes: int | None = setting(None, OPTIONAL_POSITIVE_INT)
    # The shape fit: ShapeFitConfig.fast's level-3 template (the paper: 4) with more steps
    # (docs/decisions/028-shape-fitting-fast.md)
    shape_steps: int = setting(300, POSITIVE_INT)
    shape_level: int = setting(3, NON_NEGATIVE_INT)  # icosphere level of the template
    # More epochs raise the held-out correspondence but not the test accuracy
    # (docs/decisions/020-training-epochs-and-flip-negatives.md)
    train_epochs: int = setting(10, POSITIVE_INT)
    # backbone/texture channels (the paper: 128); the renderers' cost grows with them, and 64 did
    # not raise the pose accuracy (docs/decisions/021-demo-feature-channels.md)
    feature_dim: int = setting(32, POSITIVE_INT)
    # Occlusion augmentation of the training images (TrainConfig.occlusion: the probability per
    # image and step; 0 = the paper's unoccluded training) and the band of the silhouette's
    # covered fraction (TrainConfig.occlusion_band): heavy occlusion bought with some of the
    # clean and lightly occluded images (docs/decisions/007-occlusion-augmentation.md)
    train_occlusion: float = setting(0.25, PROBABILITY)
    train_occlusion_min: float = setting(0.1, PROBABILITY)
    train_occlusion_max: float = setting(0.4, PROBABILITY)
    # Photometric randomisation of the training images (TrainConfig.photometric): the probability
    # per image and step; 0 trains on the images as rendered.
    train_photometric: float = setting(0.0, PROBABILITY)
    # Flip negatives (TrainConfig.flip_negatives): the softmax weight of each positive's hard
    # negative under the azimuth flip of the pose; 0 trains without them (they lowered the
    # correspondence and left the flips: docs/decisions/020-training-epochs-and-flip-negatives.md).
    train_flip_negatives: float = setting(0.0, NON_NEGATIVE_NUMBER)
    # Training samples that may fall back (no occluder placed, no visible texel: ntdm.training.faults)
    # before the training stops (TrainConfig.max_fault_fraction).
    train_max_fault_fraction: float = setting(0.1, PROBABILITY)
    # The training's seed (backbone heads, textures, batches, samples); None: the demo's --seed,
    # which also seeds the data. Another value retrains on the same data: the spread of training.
    train_seed: int | None = setting(None, OPTIONAL_INT)
    # The inference fields' defaults are ntdm.inference.cpu_config's, the default of `ntdm infer`
    # too (one fast default: docs/decisions/034-one-fast-default.md), so a demo run and a user's
    # `ntdm infer` on its model infer alike.
    infer_steps: int = setting(30, NON_NEGATIVE_INT)  # docs/decisions/025-adam-steps-and-convergence-stop.md
    init_batch: int = setting(48, POSITIVE_INT)
    # The search from pre-rendered maps costs next to nothing per image, the Adam steps dominate:
    # a finer grid (24 azimuths: 15 instead of 30 degrees apart) and fitting only the category
    # with the best initial loss (docs/decisions/008-demo-search-grid-and-prune-top.md).
    n_azimuth: int = setting(24, POSITIVE_INT)
    prune_top: int | None = setting(1, OPTIONAL_NON_NEGATIVE_INT)  # 0 or None: fit every category
    # Dr.Jit threads while inferring (InferenceConfig.render_threads): one makes the Mitsuba fits,
    # hence the demo's numbers, reproducible bit for bit, at about the same time per image
    # (docs/decisions/009-one-drjit-thread-in-inference.md). 0 or None: all cores.
    render_threads: int | None = setting(1, OPTIONAL_NON_NEGATIVE_INT)
    # Processes inferring images side by side (ntdm.inference.workers), each on one torch thread
    # and render_threads Dr.Jit threads: one process keeps about one core busy (Python tracing and
    # torch bookkeeping between small renders), so on 2 cores 2 workers nearly halve inference
    # (docs/decisions/022-inference-workers.md).
    infer_workers: int = setting(2, POSITIVE_INT)
    backend: str = setting("mitsuba", NAME)
    # Feed-forward baselines trained and scored by default (ntdm.baselines tasks): one network with
    # both heads, a CPU stand-in for Res-Pose and Res-Class (`--compare baselines` trains those two).
    # Its trunk is the ImageNet classifier's (EfficientNet-Lite0 to its 1280-channel head), not
    # NTDM's feature extractor, which averaged stays at chance
    # (docs/decisions/019-joint-baseline-recipe.md).
    baselines: tuple[str, ...] = setting(("pose+class",), ALL_OF(tuple(BASELINE_NAMES)))
    # The baselines' training levers, tuned on val as NTDM's were: epochs (None: train_epochs), Adam's
    # learning rate, and NTDM's two augmentations (probabilities per image and step; the occlusion
    # band is NTDM's). The photometric randomisation was the best of them for the network on val
    # (docs/decisions/035-baseline-tuned-on-val.md), though not for NTDM (031).
    baseline_epochs: int | None = setting(None, OPTIONAL_NON_NEGATIVE_INT)
    baseline_lr: float = setting(1e-3, POSITIVE_NUMBER)
    baseline_occlusion: float = setting(0.0, PROBABILITY)
    baseline_photometric: float = setting(0.5, PROBABILITY)
    # Comparison row groups of COMPARE_ROWS to run beside NTDM (Table 3); () = none
    compare: tuple[str, ...] = setting((), ALL_OF(COMPARE_ROWS))

    def validate(self) -> None:
        self.train_config(0)  # TrainConfig checks the training knobs now, not after data and shapes
        if self.eval_split == "test" and self.test_per_level < 1 and not self.nuisances:
            raise ValueError("DemoSettings.test_per_level: expected >= 1 when eval_split is 'test'")

    def train_config(self, seed: int, **changes) -> TrainConfig:
        """The demo's training settings: the CPU preset (ntdm.training.FAST) with its epochs,
        backend, feature size, occlusion, photometric randomisation, flip negatives and fault
        bound, seeded by ``train_seed`` or else ``seed``; ``changes`` replace fields (e.g.
        ``n_bins=1`` for the single-bin row)."""
        from ntdm.training import FAST, TrainConfig

        seed = seed if self.train_seed is None else self.train_seed
        return TrainConfig(seed=seed).replace(**{
            **FAST, "epochs": self.train_epochs, "renderer": self.backend, "feature_dim": self.feature_dim,
            "occlusion": self.train_occlusion, "occlusion_band": (self.train_occlusion_min, self.train_occlusion_max),
            "photometric": self.train_photometric, "flip_negatives": self.train_flip_negatives,
            "max_fault_fraction": self.train_max_fault_fraction, **changes})

    def inference_config(self) -> "InferenceConfig":
        """The demo's inference settings: the CPU default with its steps, batch size, grid and pruning."""
        from ntdm.inference.config import cpu_config

        return cpu_config(steps=self.infer_steps, init_batch=self.init_batch, n_azimuth=self.n_azimuth,
                          prune_top=self.prune_top or None, render_threads=self.render_threads or None)

    @property
    def subsets(self) -> tuple[str, ...]:
        """The validation subsets inference runs on: the occlusion levels, then the nuisances."""
        return tuple(self.levels) + tuple(self.nuisances)


# Table-3 ablations as inference settings (name, InferenceConfig overrides, backend or None = default)
ABLATIONS = (
    # the paper's: only object (FG) pixels score, so no background can be covered or charged
    ("w/o BG", {"loss_mode": "fg-only", "covered_bg_cost": 0.0}, None),
    ("fix shape", {"fix_shape": True}, None),
    ("random latent init", {"latent_init": "random"}, None),
    ("average latent init", {"latent_init": "average"}, None),
)


# The demo's stages and those whose outputs each reads: overwriting a stage overwrites its readers.
# "compare" is every --compare row (the ablation and backend runs, the b = 1 model).
DEMO_STAGES = {"data": (), "shapes": ("data",), "train": ("data", "shapes"), "infer": ("data", "shapes", "train"),
               "infer_shift": ("data", "shapes", "train"), "baselines": ("data",),
               "compare": ("data", "shapes", "train")}


def overwritten_stages(names: bool | Iterable[str]) -> set[str]:
    """The stages ``overwrite`` recomputes: ``True`` = all, ``False`` = none, or the named ones and
    every stage that reads one of them (:data:`DEMO_STAGES`)."""
    if isinstance(names, bool):
        return set(DEMO_STAGES) if names else set()
    chosen = set(names)
    bad = sorted(chosen - set(DEMO_STAGES))
    if bad:
        raise ValueError(f"overwrite: unknown stage(s) {bad}; expected any of {list(DEMO_STAGES)}")
    grew = True
    while grew:
        more = {s for s, reads in DEMO_STAGES.items() if chosen & set(reads)} - chosen
        chosen |= more
        grew = bool(more)
    return chosen


@contextlib.contextmanager
def _stage(name: str) -> Iterator[None]:
    """A stale output of demo stage ``name`` is reported with the demo's flag, ``--overwrite name``."""
    from ntdm.fingerprint import StaleOutputError

    try:
        yield
    except StaleOutputError as err:
        if err.remedy is not None:
            raise
        raise StaleOutputError(err.folder, err.stage, err.changes, flag=f"--overwrite {name}", remedy=(
            f"pass --overwrite {name} to recompute this stage and the demo stages that read it (--overwrite alone: "
            "every stage), or choose another output folder")) from None


def finished_demo_settings(demo: str | os.PathLike) -> tuple[DemoSettings, dict]:
    """The :class:`DemoSettings` a finished ``ntdm demo`` folder ran with, and its whole
    ``settings.json`` (runs, split, seed), for scripts that work on such a folder. Raises
    FileNotFoundError naming what is missing when the folder holds no finished run."""
    import json

    demo = Path(demo)
    path = demo / "settings.json"
    if not (demo / "train" / "model.pt").is_file() or not path.is_file():
        raise FileNotFoundError(f"{demo}: expected a finished demo run (train/model.pt and settings.json)")
    recorded = json.loads(path.read_text())
    saved = dict(recorded.get("demo", {}))
    if isinstance(saved.get("compare"), bool):  # runs before the row groups: --compare was all or nothing
        saved["compare"] = COMPARE_ROWS if saved["compare"] else ()
    return DemoSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}), recorded


def run_demo(out: str | os.PathLike, seed: int = 0, settings: DemoSettings | None = None,
             progress: bool = True, device: str = "auto", overwrite: bool | Iterable[str] = False) -> dict:
    """Run every stage into ``out`` (data/, shapes/, train/, infer/, metrics.json, tables.md);
    returns {"metrics": ..., "paths": ..., "times_s": ..., "failed": {method: images it failed
    on}} (only methods with failures; a failed image counts as wrong in the metrics and is tried
    again by the next run). Training and inference run on ``device`` (ntdm.device; the
    baselines and data generation on the CPU). ``overwrite``: True, or the names of
    :data:`DEMO_STAGES` to recompute (with the stages reading them)."""
    from ntdm.data.generate import Settings, generate
    from ntdm.evaluation.run import evaluate_runs, failed_images
    from ntdm.geometry import ShapeFitConfig, fit_shapes
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.models import load_models
    from ntdm.training import train
    from ntdm.variant import use_device

    s = settings or DemoSettings()
    redo = overwritten_stages(overwrite)
    dev = use_device(device, s.backend)
    out = Path(out)
    torch.manual_seed(seed)
    times = {}

    t = time.perf_counter()
    data = out / "data"
    with _stage("data"):
        generate(data, Settings(categories=s.categories, per_category=s.per_category, levels=s.levels,
                            val_per_level=s.val_per_level, nuisances=s.nuisances,
                            val_per_nuisance=s.val_per_nuisance if s.nuisances else 0,
                            test_per_level=s.test_per_level,
                            test_per_nuisance=s.val_per_nuisance if s.nuisances else 0,
                            shift_per_level=s.shift_per_level, instances=s.instances,
                            heldout_instances=s.heldout_instances, heldout_subtypes=s.heldout_subtypes,
                            train_subtypes=s.train_subtypes, height=s.height, width=s.width,
                            focal=s.focal, spp=s.spp, seed=seed), workers=2, progress=progress,
                 overwrite="data" in redo)
    times["data"] = time.perf_counter() - t

    t = time.perf_counter()
    shapes_dir = out / "shapes"
    with _stage("shapes"):
        fit_shapes(data / "CAD", shapes_dir, ShapeFitConfig.fast(steps=s.shape_steps, level=s.shape_level), seed=seed,
                   progress=progress, overwrite="shapes" in redo)
    times["shapes"] = time.perf_counter() - t

    t = time.perf_counter()
    train_dir = out / "train"
    with _stage("train"):
        train(data, shapes_dir, train_dir, s.train_config(seed), categories=list(s.categories), progress=progress,
              device=dev, overwrite="train" in redo)
    times["train"] = time.perf_counter() - t

    t = time.perf_counter()
    trained, shapes = load_models(train_dir, shapes_dir, dev)
    infer_dir = out / "infer"
    icfg = s.inference_config()
    with _stage("infer"):
        infer_dataset(data, infer_dir, trained, shapes, icfg, backend=s.backend, subsets=s.subsets,
                      split=s.eval_split, seed=seed, progress=progress, search_dir=train_dir / "search_maps",
                      overwrite="infer" in redo, workers=s.infer_workers, model_dirs=(train_dir, shapes_dir))
    times["infer"] = time.perf_counter() - t

    shift_dir = out / "infer_shift"
    if s.shift_per_level:
        t = time.perf_counter()
        with _stage("infer_shift"):
            infer_dataset(data, shift_dir, trained, shapes, icfg, backend=s.backend, subsets=tuple(s.levels),
                          split="shift", seed=seed, progress=progress, search_dir=train_dir / "search_maps",
                          overwrite="infer_shift" in redo, workers=s.infer_workers, model_dirs=(train_dir, shapes_dir))
        times["infer_shift"] = time.perf_counter() - t

    runs = {f"NTDM ({s.backend})": infer_dir}
    t = time.perf_counter()
    tasks = tuple(s.baselines) + (tuple(task for task, _ in BASELINES) if "baselines" in s.compare else ())
    with _stage("baselines"):
        extra, extra_shift = _baselines(out, data, s, tuple(dict.fromkeys(tasks)), seed, progress,
                                        "baselines" in redo)
    times["baselines"] = time.perf_counter() - t
    if s.compare:
        t = time.perf_counter()
        with _stage("compare"):
            runs.update(_comparison_runs(out, data, trained, shapes, icfg, s, seed, progress, "compare" in redo,
                                         (train_dir, shapes_dir)))
            if "single-bin" in s.compare:
                runs["single bin (b = 1)"] = _single_bin_run(out, data, shapes_dir, shapes, icfg, s, seed, progress,
                                                             "compare" in redo)
        times["compare"] = time.perf_counter() - t

    t = time.perf_counter()
    metrics = evaluate_runs(runs, data, out, split=s.eval_split, settings={"seed": seed, "demo": vars(s)},
                            extra=extra, seed=seed)
    paths = {"data": data, "shapes": shapes_dir, "train": train_dir, "infer": infer_dir,
             "metrics": out / "metrics.json", "tables": out / "tables.md",
             "plot": out / "accuracy_vs_occlusion.png"}
    result = {"metrics": metrics, "paths": paths, "times_s": times, "failed": failed_images(metrics)}
    if s.shift_per_level:
        shift = evaluate_runs({f"NTDM ({s.backend})": shift_dir}, data, out / "shift", split="shift",
                              settings={"seed": seed, "demo": vars(s)}, extra=extra_shift, seed=seed)
        result["metrics_shift"] = shift
        paths.update(infer_shift=shift_dir, metrics_shift=out / "shift" / "metrics.json",
                     tables_shift=out / "shift" / "tables.md")
        for method, n in failed_images(shift).items():
            result["failed"][method] = result["failed"].get(method, 0) + n
    times["evaluate"] = time.perf_counter() - t
    return result


def _single_bin_run(out: Path, data: Path, shapes_dir: Path, shapes: dict, icfg, s: DemoSettings, seed: int,
                    progress: bool, overwrite: bool) -> Path:
    """Table 3's "single bin" row: a model trained with one texture per category (b = 1)."""
    from ntdm.training import train
    from ntdm.training.artifacts import load_trained

    train_dir = out / "train_b1"
    train(data, shapes_dir, train_dir, s.train_config(seed, n_bins=1), categories=list(s.categories),
          progress=progress, overwrite=overwrite)
    return _ablation_run(out / "infer_ablations" / "single_bin", data, load_trained(train_dir), shapes, icfg,
                         s.backend, s, seed, progress, overwrite, (train_dir, shapes_dir))


def _comparison_runs(out: Path, data: Path, trained, shapes: dict, icfg, s: DemoSettings, seed: int,
                     progress: bool, overwrite: bool, model_dirs: tuple[Path, Path]) -> dict[str, Path]:
    """Inference with every ablation of :data:`ABLATIONS` and with the other backend, as far as
    ``s.compare`` asks for them; ``model_dirs``: the folders of ``trained`` and ``shapes``."""
    from dataclasses import replace

    other = "mitsuba" if s.backend == "raster" else "raster"
    variants = [(n, o, b) for n, o, b in ABLATIONS] if "ablations" in s.compare else []
    if "backend" in s.compare:
        variants.append((f"NTDM ({other})", {}, other))
    return {name: _ablation_run(out / "infer_ablations" / name.replace(" ", "_").replace("/", ""), data, trained,
                                shapes, replace(icfg, **overrides), backend or s.backend, s, seed, progress,
                                overwrite, model_dirs)
            for name, overrides, backend in variants}


def _ablation_run(d: Path, data: Path, trained, shapes: dict, icfg, backend: str, s: DemoSettings, seed: int,
                  progress: bool, overwrite: bool, model_dirs: tuple[Path, Path]) -> Path:
    """Inference of one comparison row on the demo's subsets into ``d`` (no meshes), in
    ``s.infer_workers`` processes that load the models from ``model_dirs``; returns ``d``."""
    from ntdm.inference.batch import infer_dataset

    infer_dataset(data, d, trained, shapes, icfg, backend=backend, subsets=s.subsets, split=s.eval_split,
                  seed=seed, export_mesh=False, progress=progress, overwrite=overwrite, workers=s.infer_workers,
                  model_dirs=model_dirs)
    return d


def _baselines(out: Path, data: Path, s: DemoSettings, tasks: tuple[str, ...], seed: int,
               progress: bool, overwrite: bool) -> tuple[dict[str, list], dict[str, list]]:
    """The feed-forward baselines of ``tasks`` (ImageNet classifiers with task heads,
    ntdm.baselines) trained for NTDM's epochs: ``{method: per-image ImageScores}`` on the subsets
    of the evaluation split, and on the levels of the shift split (empty without one); per image,
    so that evaluation pairs them with NTDM's image by image."""
    from ntdm.baselines import evaluate_feedforward, train_feedforward

    extra, shift = {}, {}
    for task in tasks:
        model = train_feedforward(data, out / "baselines" / task, task, epochs=s.baseline_epochs or s.train_epochs,
                                  lr=s.baseline_lr, categories=list(s.categories), seed=seed, progress=progress,
                                  overwrite=overwrite, occlusion=s.baseline_occlusion,
                                  occlusion_band=(s.train_occlusion_min, s.train_occlusion_max),
                                  photometric=s.baseline_photometric)
        extra[BASELINE_NAMES[task]] = evaluate_feedforward(model, data, s.subsets, split=s.eval_split)
        if s.shift_per_level:
            shift[BASELINE_NAMES[task]] = evaluate_feedforward(model, data, tuple(s.levels), split="shift")
    return extra, shift
