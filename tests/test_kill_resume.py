"""Kill tests (issue 17): ``ntdm make-data``, ``fit-shapes``, ``train`` and ``infer`` as subprocesses
on tiny inputs, killed with SIGKILL at a seeded random point of their working time, then run again
to completion: the result must equal an uninterrupted run's, bit for bit (every stage is
deterministic: seeded per image / per job, deterministic torch mode, RNG states in checkpoints).
A kill can leave a killed atomic write's temporary (``.NAME.XXXX``) behind; such files, and
finished outputs damaged afterwards (truncated), must never be taken for finished ones: the rerun
redoes them, or a reader rejects them by name.

Marked ``kill`` (about two minutes here): ``make test-kill`` and ``.ci/run`` run them.
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.kill

ROOT = Path(__file__).resolve().parents[1]
SEED = 17  # the kill points are drawn from random.Random(SEED + stage)
TIMEOUT = 300  # seconds any one stage may take (a hang fails the test instead of CI)

DATA = ["--categories", "car", "--per-category", "4", "--levels", "L0", "--val-per-level", "3", "--nuisances", "",
        "--instances", "1", "--heldout-instances", "0", "--heldout-subtypes", "0", "--train-subtypes", "2", "--size", "64x80", "--spp", "1", "--workers", "1",
        "--quiet", "--seed", "0"]
FIT = ["--fast", "--steps", "100", "--level", "2", "--checkpoint-every", "5", "--eval-samples", "500",
       "--n-points", "1024", "--quiet"]
TRAIN = ["--fast", "--epochs", "12", "--batch-size", "2", "--texture-size", "16", "--checkpoint-every", "1",
         "--n-positive", "100", "--n-negative", "100", "--n-class-negative", "50", "--threads", "1", "--quiet"]
# The raster backend: bit-identical by construction. The Mitsuba backend resumes with the same
# samples too (each image restarts the sample sequence from its own seed, the search maps from
# their key), but its vertex normals are summed with atomic additions whose last bits vary.
INFER = ["--backend", "raster", "--steps", "10", "--init-batch", "36", "--threads", "1", "--quiet"]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ntdm.cli", *args], cwd=cwd, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _files(d: Path) -> set[Path]:
    return {p.relative_to(d) for p in d.rglob("*") if p.is_file()} if d.exists() else set()


def run(args: list[str], cwd: Path, watch: Path) -> float:
    """Run to completion; returns the working time: from the first file in ``watch`` to the end."""
    p = _start(args, cwd)
    first = None
    while p.poll() is None:
        if first is None and _files(watch):
            first = time.monotonic()
        time.sleep(0.05)
        if first is not None and time.monotonic() - first > TIMEOUT:
            p.kill()
            pytest.fail(f"ntdm {args[0]} hung")
    err = p.stderr.read().decode()
    assert p.returncode == 0, err
    return time.monotonic() - (first or time.monotonic())


def run_killed(args: list[str], cwd: Path, watch: Path, work_s: float, rng: random.Random) -> float:
    """Start, wait for the stage's first output file, SIGKILL after a random fraction of its
    working time; a run that finished first is repeated, from an empty output folder, with a kill
    drawn inside the working time that run took (the machine's speed varies between runs: the
    reference's working time alone once put every kill of a retry past the end). Returns the
    delay."""
    for attempt in range(6):
        delay = rng.uniform(0.1, 0.8) * work_s / (2 ** max(0, attempt - 1))
        p = _start(args, cwd)
        t0 = time.monotonic()
        while p.poll() is None and not _files(watch) and time.monotonic() - t0 < TIMEOUT:
            time.sleep(0.02)
        first = time.monotonic()
        while p.poll() is None and time.monotonic() - first < delay:
            time.sleep(0.01)
        if p.poll() is None:
            n = len(_files(watch))
            p.send_signal(signal.SIGKILL)
            p.wait()
            assert p.returncode == -signal.SIGKILL
            print(f"ntdm {args[0]}: SIGKILL {delay:.2f} s after its first output, {n} files written, "
                  f"{len(hidden(watch))} temporaries left")
            return delay
        p.wait()
        err = p.stderr.read().decode()
        assert p.returncode == 0, err
        work_s = min(work_s, time.monotonic() - first)  # finished this long after its first file
        shutil.rmtree(watch, ignore_errors=True)  # start afresh, as the uninterrupted run did
    pytest.fail(f"ntdm {args[0]} always finished before the kill")


def hidden(d: Path) -> list[Path]:
    return sorted(p for p in _files(d) if any(part.startswith(".") for part in p.parts))


def _same_npz(a: Path, b: Path) -> None:
    with np.load(a, allow_pickle=True) as x, np.load(b, allow_pickle=True) as y:
        assert sorted(x.files) == sorted(y.files), a
        for k in x.files:
            assert np.array_equal(x[k], y[k]) or (x[k].dtype == object and str(x[k]) == str(y[k])), f"{a}: {k}"


def _same_state(a: dict, b: dict, where: str) -> None:
    assert a.keys() == b.keys(), where
    for k in a:
        if k in TIMING:
            continue
        if isinstance(a[k], dict):
            _same_state(a[k], b[k], f"{where}.{k}")
        elif isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]), f"{where}.{k} differs"
        else:
            assert a[k] == b[k], f"{where}.{k}: {a[k]!r} != {b[k]!r}"


TIMING = ("time_s", "cpu_s", "feature_time_s", "search_time_s", "seconds", "images_per_second", "images_per_s", "images_per_cpu_s",
          "train_seconds", "train_cpu_seconds", "gbuffer_seconds", "wall_s", "mean_time_s", "resumed", "skipped", "renders",
          "images_written", "images_done", "images_skipped_existing", "workers")


def _strip(x):
    """A JSON record without its timings and resume counters (the only fields a resume may change)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def same_tree(a: Path, b: Path, ignore: tuple[str, ...] = ()) -> None:
    """``b`` (killed and resumed) holds what ``a`` (uninterrupted) holds, bit for bit; top-level
    folders named in ``ignore`` are left out."""
    fa = {p for p in _files(a) if p not in hidden(a) and p.parts[0] not in ignore}
    fb = {p for p in _files(b) if p not in hidden(b) and p.parts[0] not in ignore}
    assert fa == fb, f"only in the uninterrupted run: {sorted(fa - fb)}; only in the resumed: {sorted(fb - fa)}"
    for rel in sorted(fa):
        pa, pb = a / rel, b / rel
        if rel.suffix == ".npz":
            _same_npz(pa, pb)  # np.savez stamps the zip entries with the time: compare the arrays
        elif rel.suffix == ".pt":
            # torch.save names the archive after the (random) temporary file: compare the contents
            _same_state(torch.load(pa, weights_only=False), torch.load(pb, weights_only=False), str(rel))
        elif rel.suffix in (".json", ".jsonl"):
            la = [json.loads(x) for x in pa.read_text().splitlines() if x.strip()] if rel.suffix == ".jsonl" \
                else json.loads(pa.read_text())
            lb = [json.loads(x) for x in pb.read_text().splitlines() if x.strip()] if rel.suffix == ".jsonl" \
                else json.loads(pb.read_text())
            assert _strip(la) == _strip(lb), rel
        else:
            assert pa.read_bytes() == pb.read_bytes(), rel


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The uninterrupted chain data -> shapes -> train -> infer, and each stage's working time."""
    d = tmp_path_factory.mktemp("ref")
    t = {"data": run(["make-data", "data", *DATA], d, d / "data")}
    t["shapes"] = run(["fit-shapes", "data/CAD", "--out", "shapes", *FIT], d, d / "shapes")
    t["run"] = run(["train", "--data", "data", "--shapes", "shapes", "--out", "run", *TRAIN], d, d / "run")
    t["infer"] = run(["infer", "--data", "data", "--model", "run", "--shapes", "shapes", "--out", "infer", *INFER],
                     d, d / "infer")
    return d, t


def test_make_data_killed_and_resumed_equals_an_uninterrupted_run(ref, tmp_path):
    a, t = ref
    args = ["make-data", "data", *DATA]
    run_killed(args, tmp_path, tmp_path / "data", t["data"], random.Random(SEED + 1))
    # A killed atomic write leaves its temporary: plant the worst ones (a truncated list and CAD
    # mesh with the names the writers use) beside whatever the kill left.
    lists = tmp_path / "data" / "train" / "lists" / "car"
    lists.mkdir(parents=True, exist_ok=True)
    (lists / ".mesh01.txt.k1ll3d.txt").write_text("car_000")
    cad = tmp_path / "data" / "CAD" / "car"
    cad.mkdir(parents=True, exist_ok=True)
    (cad / ".01.off.k1ll3d.off").write_text("OFF\n3 1 0\n0 0")
    run(args, tmp_path, tmp_path / "data")
    same_tree(a / "data", tmp_path / "data")

    from ntdm.data import Pascal3DDataset, load_cad_models

    names = [it[2] for it in Pascal3DDataset(tmp_path / "data", "train").items]
    assert names == [it[2] for it in Pascal3DDataset(a / "data", "train").items]  # no "car_000"
    assert [len(m) for m in load_cad_models(tmp_path / "data").values()] == [2]

    # A finished image damaged afterwards (truncated) is rendered again, not trusted.
    img = tmp_path / "data" / "val" / "images" / "car" / "car_00001.JPEG"
    img.write_bytes(img.read_bytes()[:300])
    run(args, tmp_path, tmp_path / "data")
    same_tree(a / "data", tmp_path / "data")


def test_fit_shapes_killed_and_resumed_equals_an_uninterrupted_run(ref, tmp_path):
    a, t = ref
    args = ["fit-shapes", str(a / "data" / "CAD"), "--out", "shapes", *FIT]
    run_killed(args, tmp_path, tmp_path / "shapes", t["shapes"], random.Random(SEED + 2))
    run(args, tmp_path, tmp_path / "shapes")
    same_tree(a / "shapes", tmp_path / "shapes")
    # A truncated model.pt of a finished category is refitted, not kept.
    model = tmp_path / "shapes" / "car" / "model.pt"
    model.write_bytes(model.read_bytes()[:1000])
    run(args, tmp_path, tmp_path / "shapes")
    same_tree(a / "shapes", tmp_path / "shapes")


def test_train_killed_and_resumed_equals_an_uninterrupted_run(ref, tmp_path):
    a, t = ref
    args = ["train", "--data", str(a / "data"), "--shapes", str(a / "shapes"), "--out", "run", *TRAIN]
    run_killed(args, tmp_path, tmp_path / "run", t["run"], random.Random(SEED + 3))
    run(args, tmp_path, tmp_path / "run")
    # The reference's later inference left its search maps in the run folder (MODEL/search_maps):
    # an inference cache, not a training output.
    same_tree(a / "run", tmp_path / "run", ignore=("search_maps",))
    # A truncated model.pt: inference rejects it by name; a rerun of train writes it again.
    model = tmp_path / "run" / "model.pt"
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    from ntdm.io import CorruptFileError
    from ntdm.training.artifacts import load_trained

    with pytest.raises(CorruptFileError, match=r"model\.pt: not a readable trained model.*delete it and retrain"):
        load_trained(tmp_path / "run")
    run(args, tmp_path, tmp_path / "run")
    same_tree(a / "run", tmp_path / "run", ignore=("search_maps",))


def test_infer_killed_and_resumed_equals_an_uninterrupted_run(ref, tmp_path):
    a, t = ref
    args = ["infer", "--data", str(a / "data"), "--model", str(a / "run"), "--shapes", str(a / "shapes"),
            "--out", "infer", *INFER]
    run_killed(args, tmp_path, tmp_path / "infer", t["infer"], random.Random(SEED + 4))
    # A result JSON a kill left half-written under its temporary name must not be read as a result.
    (tmp_path / "infer" / "L0").mkdir(parents=True, exist_ok=True)
    (tmp_path / "infer" / "L0" / ".car_car_00002.json.k1ll3d.json").write_text('{"format_version": 1, "na')
    run(args, tmp_path, tmp_path / "infer")
    same_tree(a / "infer", tmp_path / "infer")
    # A finished result damaged afterwards is redone on resume, not skipped.
    res = tmp_path / "infer" / "L0" / "car_car_00000.json"
    res.write_text(res.read_text()[:40])
    run(args, tmp_path, tmp_path / "infer")
    same_tree(a / "infer", tmp_path / "infer")

    from ntdm.evaluation.run import load_results

    assert sorted(r["name"] for r in load_results(tmp_path / "infer")) == [f"car/car_0000{i}" for i in range(3)]


def _workers_in(cwd: Path) -> list[int]:
    """Pids of inference worker processes (ntdm.inference.workers) running in ``cwd``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
            if any(b"ntdm.inference.workers" in part for part in cmd) and Path(os.readlink(proc / "cwd")) == cwd.resolve():
                found.append(int(proc.name))
        except (OSError, ValueError):
            continue
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux's /proc")
def test_infer_in_workers_killed_leaves_no_worker_and_resumes_to_the_same_results(ref, tmp_path):
    """``ntdm infer --workers 2`` SIGKILLed: its workers end with it (none is left inferring), and
    the rerun gives the uninterrupted one-process run's results (one torch thread each: the same bits)."""
    a, t = ref
    args = ["infer", "--data", str(a / "data"), "--model", str(a / "run"), "--shapes", str(a / "shapes"),
            "--out", "infer", *INFER, "--workers", "2"]
    p = _start(args, tmp_path)
    deadline = time.monotonic() + TIMEOUT
    while p.poll() is None and not _workers_in(tmp_path) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert p.poll() is None and _workers_in(tmp_path), "no worker process seen while the run was going"
    p.send_signal(signal.SIGKILL)  # while its workers run (they start after the parent's first image)
    p.wait()
    deadline = time.monotonic() + 2  # SIGTERM from the kernel at once; without it a worker lives to its next image
    while _workers_in(tmp_path) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _workers_in(tmp_path), "a worker outlived its killed parent"
    run(args, tmp_path, tmp_path / "infer")
    same_tree(a / "infer", tmp_path / "infer")
