"""Procedural CAD models per PASCAL3D+ category, several subtypes each, and the ``CAD/`` files.

Every model is built from trimesh primitives (:mod:`~ntdm.data.cad.primitives`; for the bicycle's
first instance, assembled from the real bicycle that pybullet ships) by its subtype's builder
(:mod:`~ntdm.data.cad.catalog`: the subtypes of each category, which CAD index is which instance
and what it may be used for), fused into one watertight solid (manifold3d boolean union) and put
in the PASCAL3D+ object frame (ntdm.camera): z up, the front facing -y (azimuth 0 looks at the
front), centred on its bounding box and scaled so that its longest extent is 1. The parts are
kept beside the fused solid with a material role ("body", "trim", "glass", "metal") so that the
image synthesis can give wheels, windows and screens their own materials; the silhouette of the
parts equals that of the fused solid, which is what the ``.off`` file stores.

Files: ``CAD/{category}/NN.off`` (1-based cad_index, as PASCAL3D+) and, beside them,
``CAD/{category}/subtypes.json`` naming each index's subtype and role (ntdm.io.read_cad_subtypes),
so that shape fitting and training take only the training instances.
``load_cad_models(root)`` reads the ``.off`` files (real PASCAL3D+ or generated) with the one mesh
reader, ``ntdm.io.load_mesh``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import trimesh

from ntdm.data.cad.catalog import (
    CATEGORIES,
    ROLE_HELDOUT_INSTANCE,
    ROLE_HELDOUT_SUBTYPE,
    ROLE_TRAIN,
    SUBTYPES,
    CadEntry,
    CadLayout,
    CadModel,
    Subtype,
    build_cad_model,
    build_instance,
)
from ntdm.data.cad.primitives import ROLES
from ntdm.io import SUBTYPES_FILE, load_mesh, save_mesh, write_json

__all__ = ["CATEGORIES", "ROLES", "ROLE_HELDOUT_INSTANCE", "ROLE_HELDOUT_SUBTYPE", "ROLE_TRAIN", "SUBTYPES",
           "CadEntry", "CadLayout", "CadModel", "Subtype", "build_cad_model", "build_instance", "load_cad_models",
           "write_cad_folder", "write_off"]


def write_off(mesh: trimesh.Trimesh, path: str | os.PathLike) -> None:
    """Write ``mesh`` as the CAD file ``path`` (``CAD/{category}/NN.off``) with :func:`ntdm.io.save_mesh`."""
    save_mesh(path, mesh.vertices, mesh.faces)


def write_cad_folder(cad: str | os.PathLike, category: str, layout: CadLayout, seed: int) -> list[CadEntry]:
    """Build every CAD model of ``category`` under ``layout`` into ``cad/{category}/NN.off`` and write
    its ``subtypes.json``; returns the entries in CAD-index order."""
    folder = Path(cad) / category
    entries = layout.entries(category)
    for e in entries:
        mesh, _ = build_instance(category, e.subtype, e.instance, seed)
        write_off(mesh, folder / f"{e.cad_index:02d}.off")
    write_json(folder / SUBTYPES_FILE, {"format_version": 1, "category": category, "seed": seed,
                                        "models": [{"cad_index": e.cad_index, "subtype": e.subtype,
                                                    "instance": e.instance, "role": e.role} for e in entries]})
    return entries


def load_cad_models(root: str | os.PathLike) -> dict[str, list[trimesh.Trimesh]]:
    """``root/CAD/{category}/NN.off`` -> {category: [mesh of cad_index 1, 2, ...]}.

    ``root`` may also be the ``CAD`` folder itself. Indices must run 1..N without gaps, so that
    ``models[category][cad_index - 1]`` is the annotated CAD model. Each file is read by
    :func:`ntdm.io.load_mesh` (coordinates as stored, duplicate vertices merged, faces that
    repeat a vertex dropped; its docstring has the full convention).
    """
    root = Path(root)
    cad = root / "CAD" if (root / "CAD").is_dir() else root
    if not cad.is_dir():
        raise FileNotFoundError(f"{root}: no CAD folder (expected {root / 'CAD'}/{{category}}/NN.off)")
    out: dict[str, list[trimesh.Trimesh]] = {}
    for cat_dir in sorted(p for p in cad.iterdir() if p.is_dir()):
        files = {int(m.group(1)): f for f in cat_dir.iterdir() if (m := re.fullmatch(r"(\d+)\.off", f.name))}
        if not files:
            continue
        expected = list(range(1, len(files) + 1))
        if sorted(files) != expected:
            raise ValueError(f"{cat_dir}: CAD indices must be 01..{len(files):02d}, got {sorted(files)}")
        out[cat_dir.name] = [load_mesh(files[i]) for i in expected]
    if not out:
        raise FileNotFoundError(f"{cad}: no {{category}}/NN.off files")
    return out
