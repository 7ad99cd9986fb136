"""Per-image result files of ``ntdm infer``.

For an image ``NAME`` of subset ``SUBSET`` the run folder gets ``SUBSET/NAME.json`` (written
last, so its presence marks the image done for resumed runs: the folder's stage record,
:func:`result_stage`, vouches for the settings it was made with) and beside it
``NAME_amodal.png``, ``NAME_visible.png``, ``NAME_occlusion.png`` (0/255 masks at image
resolution), ``NAME_overlay.png`` and ``NAME_mesh.obj`` (+ ``.mtl``, ``_texture.png``).
The JSON fields are listed in :data:`JSON_FIELDS` and in docs/inference.md.

An image whose inference failed gets a JSON too, ``status: "failed"`` with the error
(:data:`FAILURE_FIELDS`, :func:`write_failure`), and no other file: evaluation counts it as a
wrong prediction, and a resumed run tries it again (only ``status: "ok"`` marks an image done).
A JSON without ``status`` (written before the field existed) is a successful result.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from ntdm.export.mesh_obj import surface_labels, write_textured_obj
from ntdm.export.overlay import overlay_image
from ntdm.io import to_list, to_numpy, write_json, write_png

FORMAT_VERSION = 1
STATUS_OK, STATUS_FAILED = "ok", "failed"
JSON_FIELDS = {
    "format_version": "int, this file's layout version", "status": "'ok'",
    "name": "image name in the data set", "subset": "L0..L3 or a nuisance name",
    "category": "predicted class, by the rule in 'classify'",
    "classify": "'separate' (the best fit's class) or 'shared-pose' (every class under the best fit's camera)",
    "category_separate": "the class whose own fit has the lowest final loss (pose, shape, masks are its fit's)",
    "category_shared_pose": "the class with the lowest loss under the best fit's camera (average latent, scale 1)",
    "shared_pose_losses": "{category: reconstruction loss under the best fit's camera}",
    "azimuth": "rad", "elevation": "rad", "theta": "rad (in-plane)", "distance": "object units",
    "principal": "[px, py] in image pixels", "focal": "pixels",
    "R": "3x3 object-to-camera rotation Rz(theta) Rx(e - pi/2) Rz(-a)", "T": "[3] object origin in camera space",
    "latent": "fitted shape latent z", "instance_scale": "fitted s' [3]",
    "loss": "final reconstruction loss of the predicted category", "init_loss": "its best initial-search loss",
    "losses": "{category: final loss}", "init_losses": "{category: best initial loss}",
    "coverage_costs": "{category: coverage cost added when categories were compared} (InferenceConfig.coverage_cost on)",
    "pruned": "categories dropped after the initial search", "steps": "Adam steps at most (cfg.steps)",
    "steps_used": "{category: Adam steps run} (the convergence stop may end a fit early)",
    "skipped_steps": "{category: steps not applied because the gradient was NaN/inf}",
    "starts": "{category: [{start: [a, e, t], result: [a, e, t, distance], loss, flip, chosen}]}: every start "
              "fitted, the search's best first, flip starts (--flip-start) last; the chosen one gave the result",
    "search": "{category: 'cached' (pre-rendered maps) or 'direct'}",
    "search_time_s": "{category: initial-search seconds (a first image also renders the maps)}",
    "time_s": "wall time of the image (features, search, fits, masks)", "feature_time_s": "backbone time",
    "amodal_mask": "PNG path, relative to the JSON", "visible_mask": "PNG path", "occlusion_mask": "PNG path",
    "overlay": "PNG path", "mesh": "OBJ path (or null)", "backend": "renderer backend", "seed": "int",
}
FAILURE_FIELDS = {
    "format_version": "int", "status": "'failed'", "name": "image name in the data set",
    "subset": "L0..L3 or a nuisance",
    "error": "the error message", "error_type": "the exception's class name (e.g. ValueError)",
    "backend": "renderer backend", "seed": "int",
}


def safe_name(name: str) -> str:
    """A file-name-safe version of an image name (path separators and odd characters -> '_')."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(name)) or "_"


def result_path(out_dir: str | os.PathLike, subset: str, name: str) -> Path:
    return Path(out_dir) / safe_name(subset) / f"{safe_name(name)}.json"


def write_result(out_dir: str | os.PathLike, name: str, subset: str, image: np.ndarray, result, model,
                 backend: str, seed: int, steps: int, export_mesh: bool = True, texture_size: int = 128) -> Path:
    """Write every file of one image's result; returns the JSON path. ``image``: RGB [H, W, 3]."""
    json_path = result_path(out_dir, subset, name)
    stem = json_path.with_suffix("")
    masks = {"amodal_mask": result.amodal_mask, "visible_mask": result.visible_mask,
             "occlusion_mask": result.occlusion_mask}
    masks = {key: to_numpy(mask).astype(bool) for key, mask in masks.items()}
    files = {}
    for key, mask in masks.items():
        p = Path(f"{stem}_{key.split('_')[0]}.png")
        write_png(p, mask)
        files[key] = p.name
    over = overlay_image(image, masks["visible_mask"], masks["occlusion_mask"], masks["amodal_mask"], result.camera)
    files["overlay"] = write_png(Path(f"{stem}_overlay.png"), over).name
    files["mesh"] = None
    if export_mesh:
        gb = result.gbuffer
        tex = surface_labels(gb.uv, gb.hit, result.visible_mask, result.occlusion_mask, texture_size)
        files["mesh"] = write_textured_obj(Path(f"{stem}_mesh.obj"), result.fit.verts, model.faces,
                                           model.template, tex).name
    h = result.fit.result
    record = {
        "format_version": FORMAT_VERSION, "status": STATUS_OK, "name": name, "subset": subset,
        "category": result.category,
        "azimuth": float(h.azimuth), "elevation": float(h.elevation), "theta": float(h.theta),
        "distance": float(h.distance), "principal": to_list(result.camera.principal),
        "focal": float(result.camera.focal), "R": to_list(result.R), "T": to_list(result.T),
        "latent": to_list(h.z), "instance_scale": to_list(h.scale), "loss": result.fit.loss,
        "init_loss": result.fit.init_loss, "steps": steps, **result.categories_record(),
        "time_s": result.time_s, "feature_time_s": result.feature_time_s,
        **result.classification_record(), **files, "backend": backend, "seed": seed,
    }
    return write_json(json_path, record)


def write_failure(out_dir: str | os.PathLike, name: str, subset: str, error: BaseException, backend: str,
                  seed: int) -> Path:
    """Write the JSON of an image whose inference failed (fields: :data:`FAILURE_FIELDS`); returns its path."""
    record = {"format_version": FORMAT_VERSION, "status": STATUS_FAILED, "name": name, "subset": subset,
              "error": str(error) or type(error).__name__, "error_type": type(error).__name__,
              "backend": backend, "seed": seed}
    return write_json(result_path(out_dir, subset, name), record)


def result_stage(out_dir: str | os.PathLike, data_root: str | os.PathLike, trained, shapes: dict, cfg,
                 backend: str, split: str, categories, seed: int, subsets):
    """The ntdm.fingerprint stage of an inference result folder: the inference settings, backend,
    split, categories, seed and device; inputs: the data folder, the trained model and the shape
    models (by content). Not in it, since no result depends on them: the subsets, ``limit`` and
    ``shard`` (which images a run covers: each image is seeded by its own name), the mesh export
    and the search-map folder. Owned: the subsets' folders and the summaries."""
    from ntdm.fingerprint import Stage, digest, folder_identity

    settings = {"config": cfg.to_dict(), "backend": backend, "split": split,
                "categories": None if categories is None else list(categories), "seed": seed,
                "device": trained.background.device.type}
    inputs = {"data": folder_identity(data_root), "model": digest(trained), "shapes": digest(shapes)}
    return Stage(Path(out_dir), "infer", settings, inputs,
                 owned=tuple(safe_name(s) for s in subsets) + ("summary*.json",))


def result_done(path: str | os.PathLike) -> bool:
    """Whether a resumed run may skip this image: its JSON exists, reads back and says
    ``status: "ok"``. A failed image is tried again; a truncated or otherwise unreadable JSON,
    which atomic writes never leave but a damaged disk may, is redone."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        return read_result(path)["status"] == STATUS_OK
    except ValueError:
        return False


def read_result(path: str | os.PathLike) -> dict:
    """Load a result JSON, checking its format version and fields; ``status`` is filled in
    ("ok" where an older file has none); mask paths become absolute."""
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable result JSON ({err})") from err
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: not a readable result JSON (expected an object, got {type(rec).__name__})")
    if rec.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {rec.get('format_version')!r}, expected {FORMAT_VERSION}")
    rec.setdefault("status", STATUS_OK)
    if rec["status"] not in (STATUS_OK, STATUS_FAILED):
        raise ValueError(f"{path}: field 'status': expected {STATUS_OK!r} or {STATUS_FAILED!r}, got {rec['status']!r}")
    required = ("name", "subset", "category", "R", "amodal_mask") if rec["status"] == STATUS_OK else (
        "name", "subset", "error")
    missing = [k for k in required if k not in rec]
    if missing:
        raise ValueError(f"{path}: missing fields {missing} (a {rec['status']!r} result needs {list(required)})")
    for key in ("amodal_mask", "visible_mask", "occlusion_mask", "overlay", "mesh"):
        if rec.get(key):
            rec[key] = str(path.parent / rec[key])
    return rec
