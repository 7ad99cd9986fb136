"""The offline PASCAL3D+-style benchmark: planning, parallel resumable generation, manifest.

``generate(out, Settings(...))`` writes::

    out/CAD/{category}/{cad_index:02d}.off               procedural CAD models (ntdm.data.cad), and
    out/CAD/{category}/subtypes.json                     each index's subtype and role
    out/train/{images,annotations,lists}/{category}/     training images (L0, training CADs)
    out/val/{images,annotations,lists}/{category}/       L0 validation images, and the OOD
                                                         subsets (lists/{category}_{nuisance}.txt)
    out/val/{...}/{category}FGL{k}_BGL{k}/               occlusion levels L1-L3
    out/test/{...}                                       a held-out test split laid out as val
                                                         (``test_per_level``, ``test_per_nuisance``)
    out/shift/{...}, out/shiftval/{...}                  the domain-shift splits, laid out as val
                                                         (``shift_per_level``, ``shiftval_per_level``)
    out/manifest.json                                    settings, counts, timing
    out/.ntdm-stage.json                                 the stage record (ntdm.fingerprint)

Evaluation splits, each from its own seeds: tune settings on ``val``, report on ``test`` (its
images chose nothing). ``shift`` and ``shiftval`` are drawn by a second, independent image
pipeline (ntdm.data.shift: its own integrator, materials, lights, backgrounds and occluders,
sharing no asset with the training pipeline of ntdm.data.synth): ``shiftval`` is for choices that
concern domain shift, ``shift`` only reports. Images are named ``{category}_{split}_{i}`` outside
``val`` so that results of two splits can never be matched to each other's annotations.

As in Occluded PASCAL3D+, levels L1-L3 of the training pipeline are the L0 validation images with
occluders pasted on, so each validation render gives one image per level; the shift pipeline
places 3D occluders in the scene and renders each level. OOD subsets (as OOD-CV): ``shape`` uses
the held-out instances of the training subtypes, ``subtype`` the held-out subtypes (both never in
shape fitting, training or L0-L3: ntdm.data.cad.CadLayout), ``pose`` elevations of 50-80 degrees
or in-plane rotations of 20-45 degrees (training: elevation -15..45, ``|theta| <= 10``), ``texture``
materials never used in training, ``context`` held-out background photos and textures,
``weather`` fog / rain / snow / low light.

Every image's randomness comes from its own generator seeded by (seed, split, category, subset,
index, seed family), so the output does not depend on the number of workers or on resuming. The
seed family (:data:`SEED_FAMILY`) moves when the data format does, so that no image of a new
format repeats a pose or look of an older split that was scored before. A job whose
annotation files all exist is skipped (files are written atomically, annotations last), so an
interrupted run resumes where it stopped. A run on an existing folder must ask for its settings
(more images, categories, levels or nuisances may be asked: :data:`GROWABLE`) and run the same
code, else it stops naming what changed (ntdm.fingerprint); ``overwrite=True`` starts afresh.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ntdm.data.cad import (
    CATEGORIES,
    ROLE_HELDOUT_INSTANCE,
    ROLE_HELDOUT_SUBTYPE,
    ROLE_TRAIN,
    CadLayout,
    build_cad_model,
    write_cad_folder,
)
from ntdm.data.dataset import EVALUATION_SPLITS, LEVELS, SHIFT_SPLITS, SPLITS, subset_folder
from ntdm.data.occluders import BANDS, occlude
from ntdm.data.ood import WEATHER
from ntdm.io import atomic_write, to_numpy, write_json, write_text

NUISANCES = ("shape", "subtype", "pose", "texture", "context", "weather")
FORMAT_VERSION = 2
SEED_FAMILY = 2  # appended to every image's seed; moves with FORMAT_VERSION (module doc)
TRAIN_ELEVATION = (-15.0, 45.0)  # degrees; the OOD "pose" subset lies outside
TRAIN_THETA = 10.0  # degrees, |theta| bound in training


@dataclass(frozen=True)
class Settings:
    """Generator settings (all written to the manifest)."""

    categories: tuple[str, ...] = ("car", "bus", "aeroplane")
    per_category: int = 30  # training images per category
    levels: tuple[str, ...] = LEVELS  # validation occlusion levels
    val_per_level: int = 8  # validation images per category (each appears in every level)
    nuisances: tuple[str, ...] = NUISANCES
    val_per_nuisance: int = 4
    test_per_level: int = 0  # held-out test images per category (each in every level), drawn as val's
    test_per_nuisance: int = 0
    shift_per_level: int = 0  # domain-shift images per category (each in every level), reported only
    shiftval_per_level: int = 0  # the domain-shift choice split, from other seeds
    # CAD models (ntdm.data.cad.CadLayout): training instances per subtype, held-out instances per
    # subtype (OOD "shape"), held-out subtypes (OOD "subtype"), the number of training subtypes
    instances: int = 2
    heldout_instances: int = 1
    heldout_subtypes: int = 1
    train_subtypes: int | None = None
    height: int = 192
    width: int = 256
    focal: float = 850.0  # focal * viewport of the crop, pixels (NeMo: 3000 for ~270x700 crops)
    principal_jitter: float = 0.0  # principal point offset from the centre, fraction of the size
    spp: int = 16
    jpeg_quality: int = 95
    seed: int = 0

    def validate(self) -> None:
        bad = [c for c in self.categories if c not in CATEGORIES]
        if bad or not self.categories:
            raise ValueError(f"categories: expected names from {list(CATEGORIES)}, got {list(self.categories)}")
        bad = [x for x in self.levels if x not in LEVELS]
        if bad:
            raise ValueError(f"levels: expected a subset of {list(LEVELS)}, got {list(self.levels)}")
        bad = [x for x in self.nuisances if x not in NUISANCES]
        if bad:
            raise ValueError(f"nuisances: expected a subset of {list(NUISANCES)}, got {list(self.nuisances)}")
        for name in ("per_category", "val_per_level", "val_per_nuisance", "test_per_level", "test_per_nuisance",
                     "shift_per_level", "shiftval_per_level"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        self.layout.validate(self.categories)
        if "shape" in self.nuisances and self.heldout_instances < 1:
            raise ValueError("heldout_instances: the 'shape' nuisance needs at least one held-out instance per subtype")
        if "subtype" in self.nuisances and self.heldout_subtypes < 1:
            raise ValueError("heldout_subtypes: the 'subtype' nuisance needs at least one held-out subtype")
        if self.height < 16 or self.width < 16 or self.focal <= 0 or self.spp < 1:
            raise ValueError(f"height/width (>= 16), focal (> 0), spp (>= 1): got {self.height}, {self.width}, "
                             f"{self.focal}, {self.spp}")

    @property
    def layout(self) -> CadLayout:
        """Which CAD instances of which subtypes the data set builds (ntdm.data.cad.CadLayout)."""
        return CadLayout(self.instances, self.heldout_instances, self.heldout_subtypes, self.train_subtypes)

    def cads(self, category: str, kind: str) -> list[int]:
        """The CAD indices a job of ``kind`` draws from: held-out instances for the OOD "shape"
        subset, held-out subtypes for "subtype", the training instances for everything else."""
        role = {"shape": ROLE_HELDOUT_INSTANCE, "subtype": ROLE_HELDOUT_SUBTYPE}.get(kind, ROLE_TRAIN)
        return self.layout.indices(category, role)


@dataclass(frozen=True)
class Job:
    """One render: a training image, a validation image (written in every level), or an OOD image."""

    split: str  # one of ntdm.data.dataset.SPLITS
    category: str
    kind: str  # "train", "val" (an image of every level, in an evaluation split) or a nuisance name
    index: int

    @property
    def name(self) -> str:
        tag = "" if self.split in ("train", "val") else f"{self.split}_"
        stem = f"{self.category}_{tag}{self.index:05d}"
        return stem if self.kind in ("train", "val") else f"{self.category}_{tag}{self.kind}_{self.index:05d}"

    def outputs(self, settings: Settings) -> list[tuple[str, str]]:
        """(folder, subset) pairs this job writes, e.g. [("car", "L0"), ("carFGL1_BGL1", "L1")]."""
        if self.kind == "train":
            return [(self.category, "L0")]
        if self.kind == "val":
            return [(subset_folder(self.category, lv), lv) for lv in settings.levels]
        return [(self.category, self.kind)]


@dataclass
class Plan:
    """Everything random about a job that is decided before rendering."""

    cad_index: int
    azimuth: float
    elevation: float
    theta: float
    principal: tuple[float, float]
    seed: int  # for the appearance and the path tracer
    extra: dict = field(default_factory=dict)


def jobs(settings: Settings) -> list[Job]:
    out = []
    for cat in settings.categories:
        out += [Job("train", cat, "train", i) for i in range(settings.per_category)]
        for split, per_level, per_nuisance in (("val", settings.val_per_level, settings.val_per_nuisance),
                                               ("test", settings.test_per_level, settings.test_per_nuisance),
                                               ("shift", settings.shift_per_level, 0),
                                               ("shiftval", settings.shiftval_per_level, 0)):
            if settings.levels:
                out += [Job(split, cat, "val", i) for i in range(per_level)]
            for n in settings.nuisances:
                out += [Job(split, cat, n, i) for i in range(per_nuisance)]
    return out


def _rng(settings: Settings, job: Job) -> np.random.Generator:
    kinds = ("train", "val") + NUISANCES
    return np.random.default_rng([settings.seed, SPLITS.index(job.split), CATEGORIES.index(job.category),
                                  kinds.index(job.kind), job.index, SEED_FAMILY])


def plan(settings: Settings, job: Job) -> Plan:
    """The job's pose, CAD instance and seeds (PASCAL3D+-like: azimuth uniform, elevation mostly
    -10..40 degrees, small theta; the "pose" nuisance goes outside that range)."""
    rng = _rng(settings, job)
    cads = settings.cads(job.category, job.kind)
    cad = int(cads[int(rng.integers(len(cads)))])
    az = float(rng.uniform(0.0, 2.0 * math.pi))
    el = float(np.clip(rng.normal(12.0, 12.0), *TRAIN_ELEVATION))
    th = float(np.clip(rng.normal(0.0, 4.0), -TRAIN_THETA, TRAIN_THETA))
    if job.kind == "pose":
        if rng.random() < 0.5:
            el = float(rng.uniform(50.0, 80.0))
        else:
            th = float(rng.choice([-1.0, 1.0]) * rng.uniform(20.0, 45.0))
    j = settings.principal_jitter
    px = settings.width / 2.0 + float(rng.uniform(-j, j)) * settings.width
    py = settings.height / 2.0 + float(rng.uniform(-j, j)) * settings.height
    extra = {"weather": str(rng.choice(WEATHER))} if job.kind == "weather" else {}
    return Plan(cad, az, math.radians(el), math.radians(th), (px, py), int(rng.integers(2 ** 31 - 1)), extra)


def _paths(out: Path, job: Job, folder: str) -> tuple[Path, Path]:
    base = out / job.split
    return base / "images" / folder / f"{job.name}.JPEG", base / "annotations" / folder / f"{job.name}.npz"


def _complete(path: Path) -> bool:
    """A cheap check that a finished output is whole: a JPEG ends with its EOI marker, an .npz has
    its zip directory. Atomic writes never leave a truncated file; a damaged disk may, and such an
    image is rendered again on resume rather than trusted."""
    if not path.is_file():
        return False
    if path.suffix == ".npz":
        return zipfile.is_zipfile(path)
    with open(path, "rb") as fh:
        if fh.read(2) != b"\xff\xd8":
            return False
        fh.seek(-2, os.SEEK_END)
        return fh.read(2) == b"\xff\xd9"


def is_done(out: Path, settings: Settings, job: Job) -> bool:
    return all(all(_complete(p) for p in _paths(out, job, folder)) for folder, _ in job.outputs(settings))


def _write_jpeg(path: Path, image: np.ndarray, quality: int) -> None:
    import cv2

    ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError(f"{path}: JPEG encoding failed")
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(buf.tobytes()))


# ---- Worker side ----

_CAD_CACHE: dict = {}  # (category, cad_index, layout, seed) -> CadModel, per worker


def _worker_init() -> None:
    """Pool worker set-up: one thread each for torch and Dr.Jit, so that workers share the cores."""
    import torch

    torch.set_num_threads(1)
    from ntdm.variant import mitsuba

    mitsuba()
    import drjit as dr

    dr.set_thread_count(1)


def _occlude_with_retries(image: np.ndarray, amodal: np.ndarray, level: str, seed: int, attempts: int = 5):
    """ntdm.data.occluders.occlude with fresh occluders when a draw misses the band (thin objects)."""
    for attempt in range(attempts):
        try:
            return occlude(image, amodal, BANDS[level], np.random.default_rng([seed, LEVELS.index(level), attempt]))
        except RuntimeError:
            if attempt == attempts - 1:
                raise


def run_job(args: tuple[str, Settings, Job]) -> dict:
    """Render one job and write its images and annotations; returns its record for the manifest."""
    from ntdm.camera import Camera
    from ntdm.data.annotations import write_annotation
    from ntdm.data.ood import apply_weather

    out, settings, job = Path(args[0]), args[1], args[2]
    p = plan(settings, job)
    record = {"name": job.name, "split": job.split, "category": job.category, "kind": job.kind,
              "cad_index": p.cad_index, "outputs": [f for f, _ in job.outputs(settings)]}
    if is_done(out, settings, job):
        record["skipped"] = True
        return record
    key = (job.category, p.cad_index, settings.layout, settings.seed)
    if key not in _CAD_CACHE:
        _CAD_CACHE[key] = build_cad_model(job.category, p.cad_index, settings.seed, settings.layout)
    model = _CAD_CACHE[key]
    rng = np.random.default_rng(p.seed)
    H, W = settings.height, settings.width
    camera = Camera.from_pose(p.azimuth, p.elevation, p.theta, 5.0, H, W, focal=settings.focal, principal=p.principal)
    subsets = [subset for _, subset in job.outputs(settings)]
    if job.split in SHIFT_SPLITS:
        from ntdm.data.shift import render_levels

        amodal, levels = render_levels(model, camera, subsets, rng, p.seed)
    else:
        amodal, levels = _training_pipeline_levels(model, camera, job, subsets, rng, settings.spp, p.seed)
    common = dict(name=job.name, category=job.category, cad_index=p.cad_index, azimuth=p.azimuth,
                  elevation=p.elevation, theta=p.theta, focal_px=settings.focal, principal=p.principal,
                  image_size=(H, W), amodal_mask=amodal)
    record["occlusion"] = {}
    nuisance = "iid" if job.kind in ("train", "val") else job.kind
    extra = {"weather": p.extra["weather"]} if job.kind == "weather" else None
    for folder, subset in job.outputs(settings):
        img, occ, ratio = levels[subset]
        if occ is not None:
            record["occlusion"][subset] = ratio
        if job.kind == "weather":
            img = apply_weather(img, p.extra["weather"], rng)
        img_path, ann_path = _paths(out, job, folder)
        _write_jpeg(img_path, img, settings.jpeg_quality)
        write_annotation(ann_path, occluder_mask=occ, nuisance=nuisance, extra=extra, **common)
    return record


def _training_pipeline_levels(model, camera, job: Job, subsets: list[str], rng: np.random.Generator, spp: int,
                              seed: int) -> tuple[np.ndarray, dict]:
    """The training pipeline (ntdm.data.synth) for one job: the amodal mask [H, W] bool and
    {subset: (image HxWx3 uint8, occluder mask or None, covered fraction)}; levels L1-L3 are the
    rendered image with 2D occluders pasted on (ntdm.data.occluders)."""
    from ntdm.data.photos import background
    from ntdm.data.synth import draw_look, synthesize

    look = draw_look(rng, novel_materials=job.kind == "texture", view_dir=to_numpy(camera.center()))
    bg = background(camera.height, camera.width, rng, heldout=job.kind == "context")
    image, amodal = synthesize(model, camera, bg, look, rng, spp, seed)
    levels = {}
    for subset in subsets:
        levels[subset] = (_occlude_with_retries(image, amodal, subset, seed) if subset in BANDS
                          else (image, None, 0.0))
    return amodal, levels


# ---- Main side ----

def _settings_json(settings: Settings) -> dict:
    return json.loads(json.dumps(asdict(settings)))


# Settings that may grow on resume: more images, categories, levels or nuisances leave every
# finished image valid (each is seeded by its own name); the lists are written anew at the end.
GROWABLE = ("per_category", "val_per_level", "val_per_nuisance", "test_per_level", "test_per_nuisance",
            "shift_per_level", "shiftval_per_level", "categories", "levels", "nuisances")
OWNED = ("CAD",) + SPLITS + ("manifest.json",)


def data_stage(out: str | os.PathLike, settings: Settings):
    """The ntdm.fingerprint stage of a data folder (``workers`` and progress are not settings)."""
    from ntdm.fingerprint import Stage

    return Stage(Path(out), "make-data", {"format_version": FORMAT_VERSION, **_settings_json(settings)},
                 growable=GROWABLE, owned=OWNED)


def write_lists(out: Path, settings: Settings, records: list[dict]) -> dict:
    """NeMo lists (``lists/{folder}/mesh{NN}.txt`` per CAD index, ``lists/{cat}_{nuisance}.txt``); returns counts."""
    by_list: dict[Path, list[str]] = {}
    evaluation = [e for e in EVALUATION_SPLITS if e == "val" or any(r["split"] == e for r in records)]
    counts: dict[str, dict[str, int]] = {split: {} for split in ["train"] + evaluation}
    with_nuisances = [e for e in evaluation if e not in SHIFT_SPLITS]
    for cat in settings.categories:
        level_folders = [subset_folder(cat, lv) for lv in settings.levels]
        n_cad = len(settings.layout.entries(cat))
        for split, folders in [("train", [cat])] + [(e, level_folders) for e in evaluation]:
            for folder in folders:
                for i in range(1, n_cad + 1):
                    by_list.setdefault(out / split / "lists" / folder / f"mesh{i:02d}.txt", [])
        for n in settings.nuisances:
            for split in with_nuisances:
                by_list.setdefault(out / split / "lists" / f"{cat}_{n}.txt", [])
    for r in sorted(records, key=lambda r: r["name"]):
        for folder in r["outputs"]:
            if r["kind"] in ("train", "val"):
                path = out / r["split"] / "lists" / folder / f"mesh{r['cad_index']:02d}.txt"
                key = folder
            else:
                path = out / r["split"] / "lists" / f"{r['category']}_{r['kind']}.txt"
                key = f"{r['category']}_{r['kind']}"
            by_list[path].append(r["name"])
            counts[r["split"]][key] = counts[r["split"]].get(key, 0) + 1
    for path, names in by_list.items():
        write_text(path, "".join(n + "\n" for n in names))
    return counts


def generate(out: str | os.PathLike, settings: Settings, workers: int = 2, progress: bool = True,
             overwrite: bool = False) -> dict:
    """Generate (or resume) the benchmark in ``out``; returns the manifest dict.

    Resuming follows ntdm.fingerprint: the settings, except those of :data:`GROWABLE`, which may
    grow, and the code version must be those of the existing folder, else StaleOutputError;
    ``overwrite`` deletes the folder's data (:data:`OWNED`) first."""
    from tqdm import tqdm

    settings.validate()
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    out = Path(out)
    stage = data_stage(out, settings)
    stage.begin(overwrite)
    write_json(out / "manifest.json", {"format_version": FORMAT_VERSION, "status": "in progress",
                                         "settings": _settings_json(settings)})
    for cat in settings.categories:
        write_cad_folder(out / "CAD", cat, settings.layout, settings.seed)
    todo = jobs(settings)
    args = [(str(out), settings, j) for j in todo]
    t0 = time.time()
    records = []
    bar = tqdm(total=len(args), desc="make-data", unit="img", disable=not progress)
    if workers == 1:  # in this process: leave its torch / Dr.Jit thread settings alone
        for a in args:
            records.append(run_job(a))
            bar.update()
    else:
        ctx = mp.get_context("spawn")  # Dr.Jit's thread pool does not survive fork
        with ctx.Pool(workers, initializer=_worker_init) as pool:
            for r in pool.imap_unordered(run_job, args, chunksize=1):
                records.append(r)
                bar.update()
    bar.close()
    elapsed = time.time() - t0
    rendered = [r for r in records if not r.get("skipped")]
    n_images = sum(len(r["outputs"]) for r in rendered)
    counts = write_lists(out, settings, records)
    occ = {lv: [r["occlusion"][lv] for r in rendered if lv in r.get("occlusion", {})] for lv in BANDS}
    manifest = {
        "format_version": FORMAT_VERSION,
        "status": "complete",
        "settings": _settings_json(settings),
        "counts": counts,
        "renders": len(rendered),
        "skipped": len(records) - len(rendered),
        "images_written": n_images,
        "seconds": round(elapsed, 2),
        "images_per_second": round(n_images / elapsed, 3) if rendered and elapsed > 0 else None,
        "workers": workers,
        "occlusion_ratio_range": {lv: [round(min(v), 4), round(max(v), 4)] for lv, v in occ.items() if v},
        "cad": {cat: {role: settings.layout.indices(cat, role)
                      for role in (ROLE_TRAIN, ROLE_HELDOUT_INSTANCE, ROLE_HELDOUT_SUBTYPE)}
                for cat in settings.categories},
        "camera": {"focal_px": settings.focal, "height": settings.height, "width": settings.width,
                   "distance": 5.0, "note": "annotation focal = 1, viewport = focal_px"},
    }
    write_json(out / "manifest.json", manifest)
    stage.complete()
    return manifest
