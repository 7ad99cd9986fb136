"""ntdm.fingerprint, the one resume rule: what a stage record holds, what counts as a change, what
``overwrite`` deletes, and the code version. (The commands meeting it: tests/test_cli_end_to_end.py.)"""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
import torch

from ntdm.fingerprint import (
    STAGE_FILE,
    Stage,
    StaleOutputError,
    code_version,
    digest,
    folder_identity,
    setting_changes,
    source_digest,
)


def _package(root, body: str):
    (root / "pkg").mkdir(parents=True, exist_ok=True)
    (root / "pkg" / "mod.py").write_text(textwrap.dedent(body))
    return root / "pkg"


def test_the_code_hash_ignores_docstrings_comments_and_layout_but_not_code(tmp_path):
    base = source_digest(_package(tmp_path / "a", '''
        """Module doc."""
        def f(x):
            """Doc."""
            return x + 1  # one
        '''))
    reworded = source_digest(_package(tmp_path / "b", '''
        """Another module doc, longer."""


        def f(x):   # a comment
            """Other doc."""

            return (x + 1)
        '''))
    changed = source_digest(_package(tmp_path / "c", '''
        """Module doc."""
        def f(x):
            """Doc."""
            return x + 2  # one
        '''))
    assert base == reworded and base != changed
    (tmp_path / "a" / "pkg" / "new.py").write_text("y = 1\n")  # a new module counts too
    assert source_digest(tmp_path / "a" / "pkg") != base


def test_the_code_version_names_the_package_python_and_libraries():
    v = code_version()
    assert len(v["ntdm"]) == 16 and v["python"].count(".") == 2
    assert v["torch"] == torch.__version__ and v["numpy"] == np.__version__
    assert code_version() is v  # once per process


def test_content_digest_follows_content_not_identity():
    a = {"w": torch.arange(6.0).reshape(2, 3), "names": ["x", "y"], "k": 1}
    b = {"k": 1, "names": ["x", "y"], "w": torch.arange(6.0).reshape(2, 3)}  # same content, other order
    assert digest(a) == digest(b)
    b["w"][1, 2] += 1e-6
    assert digest(a) != digest(b)
    assert digest(torch.zeros(2, 3)) != digest(torch.zeros(3, 2)) != digest(torch.zeros(2, 3, dtype=torch.float64))
    m1, m2 = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    m2.load_state_dict(m1.state_dict())
    assert digest(m1) == digest(m2) and digest(m1) != digest(torch.nn.Linear(2, 2))
    with pytest.raises(TypeError, match="cannot hash a object"):
        digest(object())


def _stage(folder, **settings) -> Stage:
    return Stage(folder, "toy", {"a": 1, "sizes": [1, 2], "n": 3, **settings}, {"data": "d0"},
                 growable=("n", "sizes"), owned=("out.txt", "parts", "log*.json"))


def _write_outputs(folder):
    (folder / "parts" / "deep").mkdir(parents=True)
    (folder / "parts" / "deep" / "p.bin").write_bytes(b"x")
    (folder / "out.txt").write_text("done")
    (folder / "log1.json").write_text("{}")
    (folder / "mine.txt").write_text("the user's")


def test_a_fresh_folder_starts_and_the_same_stage_resumes(tmp_path):
    st = _stage(tmp_path / "o")
    assert st.begin() is None
    rec = json.loads((tmp_path / "o" / STAGE_FILE).read_text())
    assert rec["status"] == "in progress" and rec["fingerprint"] == st.fingerprint and rec["code"] == code_version()
    st.complete()
    again = _stage(tmp_path / "o").begin()
    assert again["status"] == "complete" and again["settings"] == {"a": 1, "sizes": [1, 2], "n": 3}


def test_a_changed_setting_input_or_code_stops_naming_it(tmp_path, monkeypatch):
    _stage(tmp_path).begin()
    with pytest.raises(StaleOutputError) as err:
        _stage(tmp_path, a=2, extra=True).begin()
    msg = str(err.value)
    assert msg.startswith(f"{tmp_path}: holds toy outputs") and "--overwrite" in msg
    assert err.value.changes == ["setting a: 1 -> 2", "setting extra: \"<absent>\" -> true"]
    other = _stage(tmp_path)
    other.inputs = {"data": "d1"}
    with pytest.raises(StaleOutputError, match=r"input data: changed \(d0 -> d1\)"):
        other.begin()
    import ntdm.fingerprint as fp

    newer = {**code_version(), "torch": "9.9"}
    monkeypatch.setattr(fp, "code_version", lambda: newer)
    with pytest.raises(StaleOutputError, match=r"code version: other libraries \(torch .* -> 9\.9\)"):
        _stage(tmp_path).begin()


def test_growable_settings_may_grow_but_not_shrink(tmp_path):
    _stage(tmp_path).begin()
    grown = _stage(tmp_path, n=5, sizes=[1, 2, 3])
    assert grown.fingerprint == _stage(tmp_path).fingerprint  # growth is not a change of identity
    grown.begin()
    with pytest.raises(StaleOutputError, match=r"setting n: 5 -> 4"):
        _stage(tmp_path, n=4, sizes=[1, 2, 3]).begin()
    with pytest.raises(StaleOutputError, match=r"setting sizes: \[1, 2, 3\] -> \[1, 3\]"):
        _stage(tmp_path, n=5, sizes=[1, 3]).begin()


def test_outputs_without_a_record_are_not_trusted(tmp_path):
    _write_outputs(tmp_path)
    with pytest.raises(StaleOutputError, match=r"no stage record .*\(out\.txt, parts, log1\.json\)"):
        _stage(tmp_path).begin()
    (tmp_path / STAGE_FILE).write_text("{not json")
    with pytest.raises(StaleOutputError, match="unreadable stage record"):
        _stage(tmp_path).begin()


def test_overwrite_deletes_what_the_stage_owns_and_nothing_else(tmp_path):
    _stage(tmp_path).begin()
    _write_outputs(tmp_path)
    assert _stage(tmp_path, a=2).begin(overwrite=True) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == [STAGE_FILE, "mine.txt"]
    assert json.loads((tmp_path / STAGE_FILE).read_text())["settings"]["a"] == 2
    # A folder of another stage is not emptied by a mistaken --out.
    Stage(tmp_path / "data", "make-data", {}, owned=("out.txt",)).begin()
    (tmp_path / "data" / "out.txt").write_text("images")
    with pytest.raises(ValueError, match="holds make-data outputs, not toy outputs"):
        _stage(tmp_path / "data").begin(overwrite=True)
    assert (tmp_path / "data" / "out.txt").read_text() == "images"
    with pytest.raises(ValueError, match="inside the output folder"):
        Stage(tmp_path, "toy", {}, owned=("../elsewhere",))


def test_folder_identity_is_the_stage_fingerprint_or_the_file_listing(tmp_path):
    st = _stage(tmp_path / "up")
    st.begin()
    (tmp_path / "up" / "out.txt").write_text("a")
    listed = folder_identity(tmp_path / "up")  # in progress: its files stand for it
    assert listed.startswith("listing:")
    (tmp_path / "up" / "out2.txt").write_text("b")
    assert folder_identity(tmp_path / "up") != listed
    st.complete()
    assert folder_identity(tmp_path / "up") == f"toy:{st.fingerprint}"


def test_setting_changes_walks_nested_settings():
    old = {"config": {"steps": 2, "lr": 0.1, "grid": [12, 4]}, "seed": 0}
    new = {"config": {"steps": 3, "lr": 0.1, "grid": (12, 4)}, "seed": 0}  # tuples read back as lists
    assert setting_changes(old, new) == ["config.steps: 2 -> 3"]


def test_the_demo_overwrites_a_stage_and_every_stage_reading_it():
    from ntdm.demo import DEMO_STAGES, overwritten_stages

    assert overwritten_stages(False) == set() and overwritten_stages(True) == set(DEMO_STAGES)
    assert overwritten_stages(["infer"]) == {"infer"}
    assert overwritten_stages(["train"]) == {"train", "infer", "infer_shift", "compare"}
    assert overwritten_stages(["data"]) == set(DEMO_STAGES)
    with pytest.raises(ValueError, match=r"unknown stage\(s\) \['inference'\]"):
        overwritten_stages(["inference"])


def test_a_stale_demo_stage_names_the_demo_flag(tmp_path):
    from ntdm.demo import _stage

    with pytest.raises(StaleOutputError, match=r"pass --overwrite infer to recompute this stage and the demo stages "
                                               r"that read it") as err:
        with _stage("infer"):
            raise StaleOutputError(tmp_path, "infer", ["setting config.steps: 2 -> 3"])
    assert err.value.changes == ["setting config.steps: 2 -> 3"] and err.value.flag == "--overwrite infer"


def test_the_code_hash_is_cached_by_the_files_state_and_follows_an_edit(tmp_path, monkeypatch):
    import os

    monkeypatch.setenv("NTDM_CACHE_DIR", str(tmp_path / "cache"))
    pkg = _package(tmp_path / "a", "def f(x):\n    return x + 1\n")
    first = source_digest(pkg)
    assert first == source_digest(pkg, cache=False)
    cached = list((tmp_path / "cache" / "source-digest").glob("*.txt"))
    assert len(cached) == 1 and cached[0].read_text().strip() == first
    cached[0].write_text("f" * 64 + "\n")  # a second process on the same files reads the cache
    assert source_digest(pkg) == "f" * 64
    cached[0].write_text("not a digest\n")  # a damaged entry is computed again
    assert source_digest(pkg) == first
    (pkg / "mod.py").write_text("def f(x):\n    return x + 2\n")  # an edit: size or mtime moves
    st = (pkg / "mod.py").stat()
    os.utime(pkg / "mod.py", ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    edited = source_digest(pkg)
    assert edited != first and edited == source_digest(pkg, cache=False)
