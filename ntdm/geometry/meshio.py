"""Reading and writing triangle meshes (.off/.obj/.ply/.stl) through trimesh, with clear errors.

PASCAL3D+ CAD models are .off files named by their 1-based cad_index (``CAD/car/01.off``). A CAD
folder is either one category (mesh files inside) or a root with one sub-folder per category.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from ntdm.export.files import atomic_write

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read one triangle mesh; multi-part files (scenes, OBJ groups) are concatenated.

    Duplicate vertices are merged (CAD files often repeat them per face). Raises
    FileNotFoundError / ValueError naming the file and what is wrong with it.
    """
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format '{path.suffix}', expected one of {MESH_SUFFIXES}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mesh file does not exist")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as err:  # trimesh raises many types for malformed files
        raise ValueError(f"{path}: could not parse as {path.suffix} mesh ({type(err).__name__}: {err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangle faces found (expected a surface mesh)")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{path}: vertex coordinates contain NaN or inf")
    return mesh


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write vertices [V, 3] and faces [F, 3] to ``path`` (format from its suffix), atomically."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format '{path.suffix}', expected one of {MESH_SUFFIXES}")
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    data = mesh.export(file_type=path.suffix.lower()[1:])
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data if isinstance(data, bytes) else data.encode()))


def list_mesh_files(folder: str | os.PathLike) -> list[Path]:
    """Mesh files directly inside ``folder``, sorted by name."""
    # Hidden files are skipped: ``.NN.off.XXXX.off`` is a killed atomic write's temporary.
    return sorted(p for p in Path(folder).iterdir()
                  if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and not p.name.startswith("."))


def find_cad_categories(cad_dir: str | os.PathLike) -> dict[str, list[Path]]:
    """{category: sorted mesh files} of a category folder or of a root of category folders."""
    cad_dir = Path(cad_dir)
    if not cad_dir.is_dir():
        raise FileNotFoundError(f"{cad_dir}: CAD folder does not exist")
    files = list_mesh_files(cad_dir)
    if files:
        return {cad_dir.name: files}
    found = {d.name: list_mesh_files(d) for d in sorted(cad_dir.iterdir()) if d.is_dir()}
    found = {name: fs for name, fs in found.items() if fs}
    if not found:
        raise ValueError(f"{cad_dir}: no {'/'.join(MESH_SUFFIXES)} files, neither inside nor in its "
                         f"category sub-folders (expected CAD/car/01.off, ... or CAD/ with category folders)")
    return found
