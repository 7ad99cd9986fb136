"""Triangle meshes on disk (.off/.obj/.ply/.stl): the one reader and writer of CAD and fitted meshes.

PASCAL3D+ CAD models are .off files named by their 1-based cad_index (``CAD/car/01.off``). A CAD
folder is either one category (mesh files inside) or a root with one sub-folder per category.

.off and .obj are parsed here, line by line, so that a malformed file is reported with its line
and field; .ply and .stl (often binary) go through trimesh without its processing, and all four
then get the same clean-up (:func:`load_mesh` states it).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ntdm.io.files import CorruptFileError, atomic_write, write_text
from ntdm.io.tensors import to_list

if TYPE_CHECKING:  # trimesh is imported on use: most users of ntdm.io never read a mesh
    import trimesh

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")


def load_mesh(path: str | os.PathLike) -> "trimesh.Trimesh":
    """Read one triangle mesh -> ``trimesh.Trimesh`` (float64 vertices [V, 3], int64 faces [F, 3]).

    The convention, the same for every caller (dataset CAD models, shape fitting):

    - Coordinates are returned as stored: no recentring, rescaling or axis swap (PASCAL3D+ CAD
      files are already in the object frame of ``ntdm.camera``: z up, front towards -y, in the
      units of the file).
    - .off: ``OFF`` with the counts on the same line (also glued, ``OFF12 20 0``, as some
      exporters write) or the next; ``#`` comments; one vertex per line (extra values such as
      colours ignored); polygons are fan-triangulated ``(0, i, i+1)``; per-face colours ignored.
      .obj: ``v`` and ``f`` records only (``f 1/2/3``, ``f 1//3`` and negative indices accepted,
      polygons fan-triangulated); groups and objects are concatenated; other records ignored.
    - Vertices with bit-identical coordinates are merged, keeping the first one (STL triangle
      soups and per-face vertex copies become one connected surface); vertices that no face uses
      are dropped (they would count as surface points when fitting). Vertex order is otherwise
      kept, so a mesh with distinct, used vertices reads back with the same indices.
    - Faces that repeat a vertex index (after merging) are dropped: they are edges, not triangles.
      Zero-area faces with three distinct vertices are kept (dropping one would open the surface).

    Raises FileNotFoundError for a missing file, ValueError for an unsupported suffix, and
    :class:`CorruptFileError` (a ValueError) naming the file and, for .off/.obj, the line and
    field for a malformed file, out-of-range indices, NaN/inf coordinates or no faces at all.
    """
    import trimesh

    path = Path(path)
    suffix = _check_suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mesh file does not exist")
    if suffix in (".off", ".obj"):
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        verts, faces = (_parse_off if suffix == ".off" else _parse_obj)(path, lines)
    else:
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as err:  # trimesh raises many types for malformed files
            raise CorruptFileError(f"{path}: could not parse as {suffix} mesh ({type(err).__name__}: {err})") from None
        if not isinstance(mesh, trimesh.Trimesh):
            raise CorruptFileError(f"{path}: no triangle faces found (expected a surface mesh)")
        verts, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    verts, faces = _clean(path, verts, faces.reshape(-1, 3))
    return trimesh.Trimesh(verts, faces, process=False)


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write vertices [V, 3] and faces [F, 3] (0-based) to ``path``, format from its suffix, atomically.

    .off and .obj store coordinates with 9 significant digits, enough for float32 values to read
    back bit-identically; .ply and .stl are written by trimesh (binary; STL stores float32 and
    one vertex copy per face, which :func:`load_mesh` merges back).
    """
    import trimesh

    path = Path(path)
    suffix = _check_suffix(path)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"save_mesh({path}): vertices: expected shape [V, 3], got {list(v.shape)}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise ValueError(f"save_mesh({path}): faces: expected integer shape [F, 3], got {f.dtype} {list(f.shape)}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"save_mesh({path}): faces: indices must lie in 0..{len(v) - 1}, got {f.min()}..{f.max()}")
    if suffix == ".off":
        return write_text(path, "".join(["OFF\n", f"{len(v)} {len(f)} 0\n", _rows(v, "{:.9g}"),
                                          _rows(f, "{:d}", "3 ")]))
    if suffix == ".obj":
        return write_text(path, "".join([_rows(v, "{:.9g}", "v "), _rows(f + 1, "{:d}", "f ")]))
    data = trimesh.Trimesh(v, f, process=False).export(file_type=suffix[1:])
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data if isinstance(data, bytes) else data.encode()))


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


SUBTYPES_FILE = "subtypes.json"  # our own extra beside a category's CAD files (real PASCAL3D+ has none)
CAD_ROLES = ("train", "heldout_instance", "heldout_subtype")


def read_cad_subtypes(category_dir: str | os.PathLike) -> list[dict] | None:
    """The subtype record of a category's CAD folder (``CAD/{category}/subtypes.json``, written by
    ``ntdm make-data``), or None when there is none (real PASCAL3D+: every CAD model is its own
    subtype and may be trained on).

    Returns one dict per CAD index in order: ``{"cad_index": int, "subtype": str, "role": str}``,
    role one of :data:`CAD_ROLES` (only "train" models may reach shape fitting and training).
    Raises :class:`CorruptFileError` naming the file and field when the record is malformed.
    """
    import json

    path = Path(category_dir) / SUBTYPES_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        models = record["models"]
    except (ValueError, KeyError, TypeError) as err:
        raise CorruptFileError(f"{path}: expected JSON with a 'models' list ({type(err).__name__}: {err})") from None
    out = []
    for k, m in enumerate(models, 1):
        if not isinstance(m, dict) or m.get("cad_index") != k or not isinstance(m.get("subtype"), str) \
                or m.get("role") not in CAD_ROLES:
            raise CorruptFileError(f"{path}: field 'models[{k - 1}]': expected {{'cad_index': {k}, 'subtype': "
                                   f"str, 'role': one of {CAD_ROLES}}}, got {m!r}")
        out.append({"cad_index": k, "subtype": m["subtype"], "role": m["role"]})
    return out


# ---- helpers ----

def _check_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format '{path.suffix}', expected one of {MESH_SUFFIXES}")
    return suffix


def _rows(a: np.ndarray, fmt: str, prefix: str = "") -> str:
    line = prefix + " ".join([fmt] * a.shape[1]) + "\n"
    return "".join(line.format(*row) for row in to_list(a))


def _content(lines: list[str]):
    """(1-based line number, tokens) of the lines that hold something besides a ``#`` comment."""
    for i, line in enumerate(lines, 1):
        tokens = line.split("#", 1)[0].split()
        if tokens:
            yield i, tokens


def _numbers(path: Path, lineno: int, tokens: list[str], kind, what: str):
    try:
        return [kind(t) for t in tokens]
    except ValueError:
        expected = "integers" if kind is int else "numbers"
        raise CorruptFileError(f"{path}: line {lineno}: {what}: expected {expected}, got {' '.join(tokens)!r}") from None


def _fan(idx: list[int]) -> list[list[int]]:
    """Polygon ``idx`` -> triangles (idx[0], idx[i], idx[i+1]) (exact for convex polygons)."""
    return [[idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1)]


def _parse_off(path: Path, lines: list[str]) -> tuple[np.ndarray, np.ndarray]:
    rows = _content(lines)
    first = next(rows, None)
    if first is None or not first[1][0].startswith("OFF"):
        got = first[1][0] if first else "an empty file"
        raise CorruptFileError(f"{path}: line {first[0] if first else 1}: expected the header 'OFF', got {got!r}")
    lineno, tokens = first
    counts = ([tokens[0][3:]] if tokens[0][3:] else []) + tokens[1:]
    if not counts:
        lineno, counts = next(rows, (lineno, []))
    nums = _numbers(path, lineno, counts[:3], int, "counts 'NV NF NE'")
    if len(nums) < 2 or min(nums) < 0:
        raise CorruptFileError(f"{path}: line {lineno}: counts: expected 'NV NF NE' (non-negative integers), "
                               f"got {' '.join(counts)!r}")
    nv, nf = nums[0], nums[1]
    verts, faces = np.empty((nv, 3)), []
    k = -1
    for k, (lineno, tokens) in zip(range(nv + nf), rows):
        if k < nv:
            if len(tokens) < 3:
                raise CorruptFileError(f"{path}: line {lineno}: vertex {k}: expected 'x y z', got {' '.join(tokens)!r}")
            verts[k] = _numbers(path, lineno, tokens[:3], float, f"vertex {k}")
            continue
        field = f"face {k - nv}"
        head = _numbers(path, lineno, tokens[:1], int, field)[0]
        if head < 3 or len(tokens) < 1 + head:
            raise CorruptFileError(f"{path}: line {lineno}: {field}: expected 'N i1 .. iN' with N >= 3, "
                                   f"got {' '.join(tokens)!r}")
        idx = _numbers(path, lineno, tokens[1:1 + head], int, field)
        if min(idx) < 0 or max(idx) >= nv:
            raise CorruptFileError(f"{path}: line {lineno}: {field}: vertex indices must lie in 0..{nv - 1}, "
                                   f"got {idx}")
        faces += _fan(idx)
    if k + 1 < nv + nf:
        raise CorruptFileError(f"{path}: the header promises {nv} vertices and {nf} faces, the file ends after "
                               f"{min(k + 1, nv)} vertices and {max(k + 1 - nv, 0)} faces (truncated?)")
    return verts, np.array(faces, dtype=np.int64).reshape(-1, 3)


def _parse_obj(path: Path, lines: list[str]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, face_lines = [], [], []
    for lineno, tokens in _content(lines):
        if tokens[0] == "v":
            if len(tokens) < 4:
                raise CorruptFileError(f"{path}: line {lineno}: vertex {len(verts) + 1}: expected 'v x y z', "
                                       f"got {' '.join(tokens)!r}")
            verts.append(_numbers(path, lineno, tokens[1:4], float, f"vertex {len(verts) + 1}"))
        elif tokens[0] == "f":
            field = f"face {len(face_lines) + 1}"
            if len(tokens) < 4:
                raise CorruptFileError(f"{path}: line {lineno}: {field}: expected 'f i j k ...' with 3 or more "
                                       f"vertices, got {' '.join(tokens)!r}")
            idx = _numbers(path, lineno, [t.split("/", 1)[0] for t in tokens[1:]], int, field)
            # 1-based; a negative index counts back from the last vertex defined so far
            idx = [i - 1 if i > 0 else len(verts) + i if i < 0 else -1 for i in idx]
            if min(idx) < 0:
                raise CorruptFileError(f"{path}: line {lineno}: {field}: vertex indices must be 1.. or negative "
                                       f"(relative) and refer to a vertex, got {' '.join(tokens[1:])!r}")
            faces += _fan(idx)
            face_lines.append((lineno, field, max(idx)))
    for lineno, field, top in face_lines:  # forward references are resolved once all vertices are known
        if top >= len(verts):
            raise CorruptFileError(f"{path}: line {lineno}: {field}: vertex {top + 1} does not exist "
                                   f"(the file has {len(verts)} vertices)")
    return np.array(verts, dtype=np.float64).reshape(-1, 3), np.array(faces, dtype=np.int64).reshape(-1, 3)


def _clean(path: Path, verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices, drop faces with a repeated index and unused vertices (order kept)."""
    bad = ~np.isfinite(verts).all(1)
    if bad.any():
        raise CorruptFileError(f"{path}: vertex {int(np.flatnonzero(bad)[0])} (0-based): coordinates contain "
                               f"NaN or inf ({int(bad.sum())} such vertices)")
    if len(verts):
        # np.unique compares rows exactly; `first[inverse]` maps each vertex to its first copy.
        _, first, inverse = np.unique(verts, axis=0, return_index=True, return_inverse=True)
        faces = first[inverse.reshape(-1)][faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    if len(faces) == 0:
        raise CorruptFileError(f"{path}: no triangle faces found (expected a surface mesh)")
    used = np.zeros(len(verts), dtype=bool)
    used[faces] = True
    remap = np.cumsum(used) - 1
    return verts[used], remap[faces]
