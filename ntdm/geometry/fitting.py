"""Fitting a category's deformable mesh to its CAD models (the paper's Sec. 3.1).

For CAD models ``Lambda_1..n`` with one-hot latents ``z_k``, minimise over ``Psi`` and ``s``

    mean_k  d(Gamma(z_k), Lambda_k) / diag_k  +  w_n * NC(Gamma(z_k))  +  w_l * Lap(Gamma(z_k)) / diag_k

(the paper's sum over k, divided by n so that the weights do not depend on the number of models)

with ``d(A, B) = mean_{v in A} min_{f in B} d(v, f) + mean_{p in B} min_{f in A} d(p, f)``, exact
point-to-triangle distances (ntdm.geometry.distance) in both directions. The CAD side's points
are ``n_points`` area-uniform surface samples plus (up to ``n_points / 4`` of) its own vertices:
the samples stand in where the vertices are sparse (a box has 8), the vertices keep corners.
Distances are divided by the CAD mesh's bounding-box diagonal ``diag_k`` so that every CAD model
and every category weighs the same. ``NC`` is the normal consistency and ``Lap`` the uniform
Laplacian smoothing of the deformed template (ntdm.geometry.regularizers).

The minimum over faces is searched exactly (KD tree + bound, ntdm.geometry.distance) every
``refresh_every`` steps; in between, each point keeps its nearest face and its distance to that
face stays exact and differentiable (an upper bound of the minimum that the next search
tightens). ``refresh_every = 1`` is the exact objective at every step.

Flipped and collapsed faces (ntdm.geometry.quality) are counted for every fitted mesh and
reported; the Chamfer distance of the report is measured on fresh surface samples of both meshes,
relative to the CAD mesh's bounding-box diagonal.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm import tqdm

from ntdm.determinism import deterministic
from ntdm.geometry.deformable import DeformableMesh
from ntdm.geometry.distance import TriangleIndex, point_triangle_sqdist
from ntdm.geometry.quality import (
    centroid_facing_faces,
    chamfer_distance,
    collapsed_faces,
    flipped_faces,
    sample_surface,
)
from ntdm.geometry.regularizers import laplacian_smoothing, normal_consistency
from ntdm.geometry.topology import MeshTopology
from ntdm.io import (
    SUBTYPES_FILE,
    atomic_write,
    find_cad_categories,
    load_mesh,
    load_torch_file,
    read_cad_subtypes,
    save_mesh,
    to_numpy,
    write_json,
)
from ntdm.settings import NON_NEGATIVE_INT, NON_NEGATIVE_NUMBER, POSITIVE_INT, POSITIVE_NUMBER, Settings, setting

CHECKPOINT_FILE = "checkpoint.pt"
REPORT_FILE = "report.json"
SEARCH_EDGE_DIVISOR = 40  # CAD triangles longer than diag / 40 are split for the nearest-face search


@dataclass
class ShapeFitConfig(Settings):
    """Settings of the CAD fit of a category's deformable mesh (every field checked on
    construction: ntdm.settings). ``ShapeFitConfig.fast()`` is the demo setting."""

    steps: int = setting(1000, POSITIVE_INT)  # Adam steps over all CAD models of the category jointly
    lr: float = setting(5e-3, POSITIVE_NUMBER)  # Adam learning rate; cosine-decayed to lr_final_frac * lr
    lr_final_frac: float = setting(0.05, POSITIVE_NUMBER)
    n_points: int = setting(4096, POSITIVE_INT)  # CAD surface samples per model (the CAD -> template direction)
    # Normal consistency weight (0.01 left fold-overs at a car's wheels)
    w_normal: float = setting(0.1, NON_NEGATIVE_NUMBER)
    # Laplacian smoothing weight (relative to diag_k, like the distances)
    w_laplacian: float = setting(0.5, NON_NEGATIVE_NUMBER)
    level: int = setting(4, NON_NEGATIVE_INT)  # icosphere level of the template (4: 2562 vertices, 5120 faces)
    n_freqs: int = setting(4, NON_NEGATIVE_INT)  # positional encoding frequencies of Psi
    hidden: int = setting(128, POSITIVE_INT)  # width of Psi
    layers: int = setting(3, POSITIVE_INT)  # hidden layers of Psi
    eval_samples: int = setting(20000, POSITIVE_INT)  # surface samples per mesh for the reported Chamfer distance
    checkpoint_every: int = setting(100, POSITIVE_INT)  # steps between resumable checkpoints
    refresh_every: int = setting(2, POSITIVE_INT)  # steps between exact nearest-face searches (module doc)

    @classmethod
    def fast(cls, **overrides) -> ShapeFitConfig:
        """The demo setting: a level-3 template (642 vertices), 150 steps, a narrower Psi, fewer
        samples; a fraction of the default's time for a coarser fit
        (``docs/decisions/028-shape-fitting-fast.md``)."""
        return cls(**{"steps": 150, "level": 3, "lr": 1e-2, "n_points": 2048, "hidden": 64,
                      "eval_samples": 3000, "refresh_every": 8, **overrides})


@dataclass
class CadTarget:
    """One CAD mesh prepared for fitting: its triangles and its point samples (float32 tensors)."""

    name: str
    verts: torch.Tensor  # [Vc, 3]
    faces: torch.Tensor  # [Fc, 3] int64
    points: torch.Tensor  # [P, 3] surface samples + vertices
    diag: float  # bounding-box diagonal
    index: TriangleIndex  # nearest-face search over the same surface, its large faces split

    @classmethod
    def from_mesh(cls, name: str, mesh: trimesh.Trimesh, n_points: int, generator: torch.Generator) -> "CadTarget":
        verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
        faces = torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int64)
        diag = float((verts.max(0).values - verts.min(0).values).norm())
        if not diag > 0:
            raise ValueError(f"CAD mesh '{name}': degenerate (zero bounding-box diagonal)")
        samples = sample_surface(verts, faces, n_points, generator)
        n_v = min(verts.shape[0], n_points // 4)
        corners = verts[torch.randperm(verts.shape[0], generator=generator)[:n_v]]
        # Splitting long triangles leaves the surface (and so every distance) unchanged but keeps
        # the KD-tree bound of the nearest-face search tight.
        sv, sf = trimesh.remesh.subdivide_to_size(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                                 max_edge=diag / SEARCH_EDGE_DIVISOR, max_iter=12)
        index = TriangleIndex(torch.as_tensor(sv, dtype=torch.float32), torch.as_tensor(sf, dtype=torch.int64))
        return cls(name, verts, faces, torch.cat([samples, corners]), diag, index)


def fit_shape_model(meshes: list[trimesh.Trimesh], names: list[str], category: str, config: ShapeFitConfig,
                 seed: int = 0, checkpoint: str | Path | None = None,
                 progress: bool = True, subtypes: list[tuple[str, list[int]]] | None = None,
                 ) -> tuple[DeformableMesh, dict]:
    """Fit one deformable mesh to a category's CAD meshes (one-hot latent k <-> meshes[k]);
    ``subtypes`` groups the meshes into CAD subtypes ([(name, [1-based mesh indices])], default
    one per mesh), which the model keeps for inference's start latents.

    Returns the model and its report ``{"category", "meshes": [{"name", "chamfer_rel", ...}],
    "time_s", "steps"}``. With ``checkpoint``, state is saved there every
    ``config.checkpoint_every`` steps and resumed from; a checkpoint of other settings, seed or
    meshes raises ntdm.fingerprint.StaleOutputError (delete it to start afresh).
    """
    if len(meshes) != len(names) or not meshes:
        raise ValueError(f"fit_shape_model: expected one name per mesh and >= 1 mesh, got {len(meshes)} meshes, "
                         f"{len(names)} names")
    t0, cpu0 = time.perf_counter(), time.process_time()
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    targets = [CadTarget.from_mesh(n, m, config.n_points, generator) for n, m in zip(names, meshes)]
    init_scale = _mean_half_extent(targets)
    model = DeformableMesh(len(targets), category, names, config.level, config.n_freqs, config.hidden,
                           config.layers, init_scale, subtypes)
    topology = MeshTopology.from_faces(model.faces, model.template.shape[0])
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, config.steps,
                                                          eta_min=config.lr * config.lr_final_frac)
    identity = {"config": _result_settings(config), "seed": seed, "names": names, "category": category}
    start, elapsed = _resume(checkpoint, identity, model, optimizer, schedule)

    bar = tqdm(range(start, config.steps), desc=f"fit {category}", disable=not progress,
               initial=start, total=config.steps)
    nearest = NearestFaceCache()
    due = False  # a checkpoint is due (checkpoint_every steps have passed)
    for step in bar:
        optimizer.zero_grad(set_to_none=True)
        nearest.stale = step % config.refresh_every == 0 or step == start  # resumed runs search first
        loss, parts = fitting_loss(model, targets, topology, config, nearest)
        loss.backward()
        optimizer.step()
        schedule.step()
        bar.set_postfix(dist=f"{parts['distance']:.4f}", lap=f"{parts['laplacian']:.4f}")
        done = step + 1
        due = due or done % config.checkpoint_every == 0
        # A checkpoint waits for a step after which the nearest faces are searched anew: the cache
        # is not saved, so resuming anywhere else would search where the uninterrupted run did not
        # and the two would differ (issue 17's kill tests). At most refresh_every - 1 steps late.
        if checkpoint is not None and ((due and done % config.refresh_every == 0) or done == config.steps):
            _save_checkpoint(checkpoint, identity, done, elapsed + time.perf_counter() - t0,
                             model, optimizer, schedule)
            due = False
    model.eval()
    report = {"category": category, "meshes": evaluate_fit(model, targets, config.eval_samples, seed),
              "time_s": elapsed + time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0,
              "steps": config.steps}
    return model, report


class NearestFaceCache:
    """Nearest face of every point set of the fit, searched anew while ``stale`` is set."""

    def __init__(self):
        self.stale = True
        self._faces: dict[tuple[int, str], torch.Tensor] = {}

    def mean_distance(self, key: tuple[int, str], points: torch.Tensor, triangles: torch.Tensor,
                      index: TriangleIndex | None = None) -> torch.Tensor:
        """Mean exact distance of points [P, 3] to their nearest of triangles [F, 3, 3] -> [].

        ``index`` is a prepared search over the same triangles (a fixed CAD mesh); without it one
        is built from the (moving) triangles when the cache is stale.
        """
        if self.stale or key not in self._faces:
            index = index or TriangleIndex.from_triangles(triangles.detach())
            self._faces[key] = index.nearest(points.detach())
        d2 = point_triangle_sqdist(points, triangles[self._faces[key]])
        return (d2 + 1e-12).sqrt().mean()  # eps: sqrt has an infinite slope at 0


def fitting_loss(model: DeformableMesh, targets: list[CadTarget], topology: MeshTopology,
                 config: ShapeFitConfig,
                 nearest: NearestFaceCache | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The objective of the module doc, averaged over the CAD models -> (loss [], parts)."""
    nearest = nearest or NearestFaceCache()
    verts_all = model(torch.eye(len(targets)))  # [K, V, 3]
    dist = lap = nc = 0.0
    for k, (verts, t) in enumerate(zip(verts_all, targets)):
        d_fwd = nearest.mean_distance((k, "template"), verts, t.index.tri, t.index)  # template -> CAD
        d_bwd = nearest.mean_distance((k, "cad"), t.points, verts[model.faces])  # CAD samples -> template
        dist = dist + (d_fwd + d_bwd) / t.diag
        lap = lap + laplacian_smoothing(verts, topology) / t.diag
        nc = nc + normal_consistency(verts, model.faces, topology)
    k = len(targets)
    loss = (dist + config.w_laplacian * lap + config.w_normal * nc) / k
    parts = {name: float(value.detach()) / k for name, value in
             (("distance", dist), ("laplacian", lap), ("normal", nc))}
    return loss, parts


@torch.no_grad()
def evaluate_fit(model: DeformableMesh, targets: list[CadTarget], n_samples: int, seed: int) -> list[dict]:
    """Per CAD model: Chamfer (relative to its bbox diagonal), flipped and collapsed face counts."""
    generator = torch.Generator().manual_seed(seed + 1)
    topology = MeshTopology.from_faces(model.faces, model.template.shape[0])
    rows = []
    for k, t in enumerate(targets):
        verts = model(model.one_hot(k + 1))
        c = chamfer_distance(verts, model.faces, t.verts, t.faces, n_samples, generator)
        rows.append({"name": t.name, "chamfer_rel": c["chamfer"] / t.diag,
                     "hausdorff_rel": c["hausdorff"] / t.diag,
                     "flipped_faces": int(flipped_faces(verts, model.faces, topology).sum()),
                     "centroid_facing_faces": int(centroid_facing_faces(verts, model.faces).sum()),
                     "collapsed_faces": int(collapsed_faces(verts, model.faces).sum()),
                     "bbox_diag": t.diag})
    return rows


@deterministic()
def fit_shapes(cad_dir: str | Path, out: str | Path, config: ShapeFitConfig | None = None, seed: int = 0,
               progress: bool = True, overwrite: bool = False) -> dict:
    """``ntdm fit-shapes``: fit every category under ``cad_dir`` and write ``out``.

    A category folder with a ``subtypes.json`` (generated data, ntdm.io.read_cad_subtypes) is fitted
    to its training instances only (the held-out instances and subtypes never reach the shape
    model), grouped into its subtypes; without one (real PASCAL3D+) every CAD file is fitted and
    is its own subtype.

    Writes ``out/{category}/model.pt + config.json``, ``out/{category}/fitted/{NAME}.obj`` (the
    one-hot shapes), ``out/{category}/report.json`` and ``out/report.json`` (all meshes, total time,
    and a per-category entry). Resuming follows ntdm.fingerprint: ``out`` must have been fitted
    with the same settings (``checkpoint_every`` aside), seed, CAD file contents and code, else
    StaleOutputError (``overwrite`` deletes the fitted models first); then a fitted category is
    kept and an interrupted one resumes from ``out/{category}/checkpoint.pt``.
    """
    from ntdm.fingerprint import Stage

    config = config or ShapeFitConfig()
    out = Path(out)
    categories, subtypes = {}, {}
    for c, files in find_cad_categories(cad_dir).items():
        categories[c], subtypes[c] = training_cads(files)
    names = {c: [f.stem for f in files] for c, files in categories.items()}
    digests = {c: [hashlib.sha1(f.read_bytes()).hexdigest() for f in files] for c, files in categories.items()}
    stage = Stage(out, "fit-shapes", {"config": _result_settings(config), "seed": seed, "meshes": names,
                                      "subtypes": subtypes},
                  inputs={f"CAD {c}": d for c, d in digests.items()},
                  owned=tuple(f"{c}/{f}" for c in categories for f in ("model.pt", "config.json", "fitted", REPORT_FILE,
                                                                       CHECKPOINT_FILE)) + (REPORT_FILE,))
    stage.begin(overwrite)
    summary: dict = {"meshes": [], "time_s": 0.0, "categories": {}, "seed": seed, "config": asdict(config)}
    for category, files in categories.items():
        cat_dir = out / category
        report = _finished_report(cat_dir)
        if report is None:
            meshes = [load_mesh(f) for f in files]
            model, report = fit_shape_model(meshes, names[category], category, config, seed,
                                            cat_dir / CHECKPOINT_FILE, progress, subtypes[category])
            model.save(cat_dir)
            for k, name in enumerate(names[category]):
                verts = to_numpy(model(model.one_hot(k + 1)))
                save_mesh(cat_dir / "fitted" / f"{name}.obj", verts, to_numpy(model.faces))
            report.update(seed=seed, config=asdict(config), cad_sha1=digests[category],
                          chamfer_rel_mean=float(np.mean([m["chamfer_rel"] for m in report["meshes"]])),
                          flipped_faces_total=sum(m["flipped_faces"] for m in report["meshes"]))
            write_json(cat_dir / REPORT_FILE, report)
            (cat_dir / CHECKPOINT_FILE).unlink(missing_ok=True)
        summary["meshes"] += [{"category": category, **m} for m in report["meshes"]]
        summary["time_s"] += report["time_s"]
        summary["categories"][category] = {k: report[k] for k in ("meshes", "time_s", "steps", "chamfer_rel_mean",
                                                                  "flipped_faces_total")}
    write_json(out / REPORT_FILE, summary)
    stage.complete()
    return summary


def training_cads(files: list[Path]) -> tuple[list[Path], list[tuple[str, list[int]]] | None]:
    """The CAD files of one category that shape fitting may see, and their subtypes.

    files: the category's mesh files (one folder, sorted). With the folder's ``subtypes.json``:
    the files of role "train", which must be ``01..n`` (held-out ones come after them), and
    [(subtype, [1-based latent indices])] in order of first appearance; else all files and None.
    """
    if not files:
        return files, None
    record = read_cad_subtypes(files[0].parent)
    if record is None:
        return files, None
    train = [m["cad_index"] for m in record if m["role"] == "train"]
    where = files[0].parent / SUBTYPES_FILE
    if train != list(range(1, len(train) + 1)):
        raise ValueError(f"{where}: field 'models': the training CAD models must be indices 1..n, got {train}")
    by_index = {int(f.stem): f for f in files if f.stem.isdigit()}
    missing = [i for i in train if i not in by_index]
    if missing:
        raise FileNotFoundError(f"{where} names training CAD models {missing} that {files[0].parent} lacks")
    groups: dict[str, list[int]] = {}
    for m in record:
        if m["role"] == "train":
            groups.setdefault(m["subtype"], []).append(m["cad_index"])
    return [by_index[i] for i in train], list(groups.items())


# ---- helpers ----

def _mean_half_extent(targets: list[CadTarget]) -> tuple[float, float, float]:
    half = torch.stack([(t.verts.max(0).values - t.verts.min(0).values) / 2 for t in targets]).mean(0)
    return tuple(float(max(h, 1e-3 * max(half))) for h in half)  # a flat CAD axis must stay positive


def _result_settings(config: ShapeFitConfig) -> dict:
    """The settings that change the fitted model: all but ``checkpoint_every`` (a resumed fit is
    the uninterrupted one wherever its checkpoints were)."""
    return {k: v for k, v in asdict(config).items() if k != "checkpoint_every"}


def _finished_report(cat_dir: Path) -> dict | None:
    """The category's report if it and its model read back (the stage record vouches for their
    settings); None for a category still to fit."""
    path = cat_dir / REPORT_FILE
    if not (path.is_file() and (cat_dir / "model.pt").is_file()):
        return None
    try:  # an unreadable report or model (damaged, never half-written: atomic writes) is refitted
        report = json.loads(path.read_text())
        DeformableMesh.load(cat_dir)
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return report if isinstance(report, dict) else None


def _save_checkpoint(path, identity, step, elapsed, model, optimizer, schedule) -> None:
    state = {"identity": identity, "step": step, "elapsed": elapsed, "model": model.state_dict(),
             "optimizer": optimizer.state_dict(), "schedule": schedule.state_dict(),
             "rng": torch.get_rng_state()}
    atomic_write(path, lambda tmp: torch.save(state, tmp))


def _resume(path, identity, model, optimizer, schedule) -> tuple[int, float]:
    if path is None or not Path(path).is_file():
        return 0, 0.0
    from ntdm.fingerprint import StaleOutputError, setting_changes

    state = load_torch_file(path, "shape fitting checkpoint", f"delete {path} to fit this category afresh")
    if not isinstance(state, dict) or "identity" not in state:
        raise ValueError(f"{path}: not a shape fitting checkpoint (no 'identity'); delete it to fit afresh")
    changes = setting_changes(state["identity"], identity)
    if changes:
        raise StaleOutputError(path, "shape fitting", changes, remedy=f"delete {path} to fit this category afresh")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    schedule.load_state_dict(state["schedule"])
    torch.set_rng_state(state["rng"])
    return int(state["step"]), float(state["elapsed"])
