"""ntdm.io: atomic writes and the one mesh reader/writer (known answers, round trips, errors)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from ntdm.data.cad import build_cad_model, load_cad_models, write_off
from ntdm.io import (
    CorruptFileError,
    atomic_directory,
    atomic_write,
    load_mesh,
    save_mesh,
    to_list,
    to_numpy,
    write_json,
    write_text,
)

# ---- atomic writes ----

def test_atomic_write_leaves_no_partial_file_when_the_writer_raises(tmp_path):
    target = tmp_path / "out" / "a.json"

    def half_then_fail(tmp):
        with open(tmp, "w") as fh:
            fh.write('{"half": ')  # a truncated JSON, as a kill mid-write would leave
        raise RuntimeError("writer died")

    with pytest.raises(RuntimeError, match="writer died"):
        atomic_write(target, half_then_fail)
    assert list(target.parent.iterdir()) == []  # neither the target nor the temporary

    write_json(target, {"old": 1})
    with pytest.raises(RuntimeError, match="writer died"):
        atomic_write(target, half_then_fail)
    assert [p.name for p in target.parent.iterdir()] == ["a.json"]
    assert target.read_text() == '{\n  "old": 1\n}\n'  # the previous version is untouched


@pytest.mark.parametrize("phase", ["before", "after"])
def test_a_kill_at_the_write_boundary_leaves_the_old_file_or_the_new_one(tmp_path, phase):
    """NTDM_KILL_AT_WRITE=PHASE:2:*.txt: the process dies at its second replacement of a .txt
    (the .json's does not count): before it, a.txt is still the old text and the new one waits
    complete in the hidden temporary; after it, a.txt is the new text."""
    import os
    import signal
    import subprocess
    import sys

    (tmp_path / "a.txt").write_text("old")
    script = ("import sys; from ntdm.io import write_json, write_text; d = sys.argv[1]; "
              "write_text(d + '/b.txt', 'b'); write_json(d + '/c.json', {}); write_text(d + '/a.txt', 'new'); "
              "write_text(d + '/d.txt', 'never')")
    env = {**os.environ, "NTDM_KILL_AT_WRITE": f"{phase}:2:*.txt"}
    p = subprocess.run([sys.executable, "-c", script, str(tmp_path)], env=env, capture_output=True, text=True)
    assert p.returncode == -signal.SIGKILL, p.stderr
    assert p.stderr.strip() == f"NTDM_KILL_AT_WRITE: killed {phase} replacing {tmp_path / 'a.txt'}"
    temps = [q for q in tmp_path.iterdir() if q.name.startswith(".a.txt.")]
    assert (tmp_path / "a.txt").read_text() == ("old" if phase == "before" else "new")
    assert [q.read_text() for q in temps] == (["new"] if phase == "before" else [])
    assert (tmp_path / "b.txt").read_text() == "b" and (tmp_path / "c.json").is_file()
    assert not (tmp_path / "d.txt").exists()
def test_atomic_directory_replaces_a_folder_whole_or_not_at_all(tmp_path):
    target = tmp_path / "maps" / "set"

    def write(files):
        def fill(tmp):
            for name, text in files.items():
                (tmp / name).write_text(text)
        return fill

    def half_then_fail(tmp):
        (tmp / "G.npy").write_text("half")
        raise RuntimeError("writer died")

    assert atomic_directory(target, write({"G.npy": "g", "meta.json": "m"})) == target
    with pytest.raises(RuntimeError, match="writer died"):
        atomic_directory(target, half_then_fail)
    assert sorted(p.name for p in target.iterdir()) == ["G.npy", "meta.json"]  # the old folder, untouched
    assert [p.name for p in target.parent.iterdir()] == ["set"]  # no temporary left beside it
    atomic_directory(target, write({"A.npy": "a"}))
    assert [p.name for p in target.iterdir()] == ["A.npy"]  # replaced whole: no file of the old set


def test_write_json_nan_is_null_and_text_is_exact(tmp_path):
    write_json(tmp_path / "x.json", {"a": np.float32(0.5), "b": float("nan"), "c": np.arange(2)})
    assert (tmp_path / "x.json").read_text() == '{\n  "a": 0.5,\n  "b": null,\n  "c": [\n    0,\n    1\n  ]\n}\n'
    write_text(tmp_path / "t.txt", "héllo\n")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo\n"


# ---- mesh files: known answers ----

def test_off_by_hand_known_answer(tmp_path):
    # A unit square as one quad and a triangle on top; a comment, counts on their own line,
    # per-face colours after the indices (allowed by OFF).
    path = tmp_path / "sq.off"
    path.write_text("OFF\n# a comment\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 2 0.25\n"
                    "4 0 1 2 3 255 0 0\n3 3 2 4\n")
    m = load_mesh(path)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 2, 0.25]])
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [3, 2, 4]]  # the quad fanned from its first vertex
    assert m.area == pytest.approx(1.0 + 0.5 * 1.0 * 1.0 * np.sqrt(1 + 0.25 ** 2))


def test_off_with_counts_glued_to_the_header(tmp_path):
    path = tmp_path / "g.off"
    path.write_text("OFF3 1 0\n0 0 0\n2 0 0\n0 3 0\n3 0 1 2\n")
    m = load_mesh(path)
    assert m.faces.tolist() == [[0, 1, 2]] and m.area == pytest.approx(3.0)


def test_obj_by_hand_known_answer(tmp_path):
    # 1-based, v/vt/vn references, a negative (relative) index, a group, and records the reader ignores
    path = tmp_path / "t.obj"
    path.write_text("# by hand\nmtllib x.mtl\no first\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 0.5 0.5 0.5\n"
                    "vt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\ng second\nusemtl red\ns off\nf 1//1 3//1 -1\n")
    m = load_mesh(path)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert m.area == pytest.approx(1.0)


def test_duplicates_merged_degenerate_and_unused_dropped(tmp_path):
    # vertex 3 repeats vertex 1 exactly, vertex 4 is unused; face 2 collapses to an edge after the
    # merge; face 3 has zero area but three distinct vertices (0, 1, 5 collinear) and is kept.
    path = tmp_path / "d.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nv 9 9 9\nv 2 0 0\n"
                    "f 1 2 3\nf 2 4 3\nf 1 2 6\n")
    m = load_mesh(path)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]])
    assert m.faces.tolist() == [[0, 1, 2], [0, 1, 3]]


def test_stl_triangle_soup_reads_back_connected(tmp_path):
    box = trimesh.creation.box((1.0, 0.5, 0.25))
    save_mesh(tmp_path / "b.stl", box.vertices, box.faces)  # STL stores 3 copies per face
    back = load_mesh(tmp_path / "b.stl")
    assert len(back.vertices) == 8 and len(back.faces) == 12 and back.is_watertight


# ---- mesh files: round trips ----

@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply"])
def test_cad_mesh_round_trips_exactly_within_float32(tmp_path, suffix):
    mesh = build_cad_model("chair", 2, seed=1).mesh
    verts = np.asarray(mesh.vertices, dtype=np.float32)  # float32 values: the text formats keep them bit-exact
    path = tmp_path / f"02{suffix}"
    save_mesh(path, verts, mesh.faces)
    back = load_mesh(path)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_array_equal(back.vertices.astype(np.float32), verts)


def test_load_cad_models_reads_what_generation_writes(tmp_path):
    meshes = [build_cad_model("car", i, seed=0).mesh for i in (1, 2)]
    for i, m in enumerate(meshes, 1):
        write_off(m, tmp_path / "CAD" / "car" / f"{i:02d}.off")
    back = load_cad_models(tmp_path)["car"]
    for m, r in zip(meshes, back):
        np.testing.assert_array_equal(r.faces, m.faces)
        # float64 coordinates written with 9 significant digits: relative error below 5e-9
        np.testing.assert_allclose(r.vertices, m.vertices, rtol=0, atol=5e-9 * np.abs(m.vertices).max())


# ---- mesh files: errors name the file, the line and the field ----

@pytest.mark.parametrize("name, text, pattern", [
    ("h.off", "PLY\n3 1 0\n", r"h\.off: line 1: expected the header 'OFF', got 'PLY'"),
    ("c.off", "OFF\n3 x 0\n", r"c\.off: line 2: counts 'NV NF NE': expected integers, got '3 x 0'"),
    ("v.off", "OFF\n3 1 0\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n", r"v\.off: line 4: vertex 1: expected numbers"),
    ("s.off", "OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", r"s\.off: line 4: vertex 1: expected 'x y z'"),
    ("i.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n",
     r"i\.off: line 6: face 0: vertex indices must lie in 0\.\.2, got \[0, 1, 3\]"),
    ("t.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
     r"t\.off: the header promises 3 vertices and 2 faces, the file ends after 3 vertices and 1 faces"),
    ("n.off", "OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n", r"n\.off: vertex 2 \(0-based\): .*NaN or inf"),
    ("e.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", r"e\.off: no triangle faces"),
    ("f.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", r"f\.obj: line 4: face 1: vertex 4 does not exist"),
    ("z.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", r"z\.obj: line 4: face 1: vertex indices must be 1\.\."),
    ("g.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", r"g\.obj: line 4: face 1: expected 'f i j k \.\.\.'"),
    ("w.obj", "v 0 0\n", r"w\.obj: line 1: vertex 1: expected 'v x y z'"),
    ("k.ply", "ply\nformat nonsense\n", r"k\.ply: could not parse as \.ply mesh"),
])
def test_malformed_mesh_files_name_file_line_and_field(tmp_path, name, text, pattern):
    (tmp_path / name).write_text(text)
    with pytest.raises(CorruptFileError, match=pattern):
        load_mesh(tmp_path / name)


def test_mesh_path_and_argument_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.off"):
        load_mesh(tmp_path / "missing.off")
    with pytest.raises(ValueError, match=r"unsupported mesh format '\.gltf'"):
        load_mesh(tmp_path / "a.gltf")
    with pytest.raises(ValueError, match=r"faces: indices must lie in 0\.\.2, got 0\.\.3"):
        save_mesh(tmp_path / "x.off", np.eye(3), [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"vertices: expected shape \[V, 3\], got \[3, 2\]"):
        save_mesh(tmp_path / "x.obj", np.zeros((3, 2)), [[0, 1, 2]])
    assert not (tmp_path / "x.off").exists() and not (tmp_path / "x.obj").exists()


# ---- Leaving torch: ntdm.io.to_numpy / to_list ----

def test_to_numpy_detaches_and_copies_off_the_device():
    t = torch.arange(6, dtype=torch.float32).reshape(2, 3).requires_grad_(True) * 2  # Tensor.numpy() refuses it
    a = to_numpy(t)
    assert isinstance(a, np.ndarray) and a.dtype == np.float32 and a.tolist() == [[0, 2, 4], [6, 8, 10]]
    assert to_list(t) == [[0.0, 2.0, 4.0], [6.0, 8.0, 10.0]] and to_list(t[1, 2]) == 10.0
    b = to_numpy(torch.tensor([1.5, -2.25], dtype=torch.bfloat16))  # numpy has no bfloat16
    assert b.dtype == np.float32 and b.tolist() == [1.5, -2.25]
    x = np.ones((2, 2), np.int16)
    assert to_numpy(x) is x and to_list(x) == [[1, 1], [1, 1]] and to_numpy(3.0) == np.float64(3.0)
