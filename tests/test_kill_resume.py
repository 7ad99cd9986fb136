"""Kill tests (issue 17): ``ntdm make-data``, ``fit-shapes``, ``train`` and ``infer`` as subprocesses
on tiny inputs, killed with SIGKILL at a seeded random point of their working time, then run again
to completion: the result must equal an uninterrupted run's, bit for bit (every stage is
deterministic: seeded per image / per job, deterministic torch mode, RNG states in checkpoints).
A kill can leave a killed atomic write's temporary (``.NAME.XXXX``) behind; such files, and
finished outputs damaged afterwards (truncated), must never be taken for finished ones: the rerun
redoes them, or a reader rejects them by name.

Issue 36 adds kills that land on the write boundary itself (``NTDM_KILL_AT_WRITE``, ntdm.io.files:
the process kills itself just before or just after it replaces a file with its finished
temporary) for every writer: the target is then the old file (or none) or the new one, each
complete, and a rerun finishes with the uninterrupted result; a ``torchrun`` training killed as a
whole and resumed; and ``ntdm demo`` (tests/_demo_settings.py's tiny settings) killed at a random
moment and rerun, which must give the same tables.

Marked ``kill`` (several minutes): ``make test-kill`` and ``.ci/run`` run them.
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
# The Mitsuba backend, the default engine, at its default of one Dr.Jit thread: each image restarts
# the sample sequence from its own seed and the search maps from their key, and one thread sums
# the atomic additions in a fixed order, so a resumed run is bit-identical
# (docs/decisions/201-reproducible-mitsuba.md).
# One process unless a test asks for workers: the write-boundary kills count one process's writes.
INFER = ["--steps", "10", "--init-batch", "36", "--threads", "1", "--workers", "1", "--quiet"]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


NTDM = [sys.executable, "-m", "ntdm.cli"]
# Two training processes on the CPU (gloo), as docs/training-distributed.md starts them
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "ntdm.cli"]


def _start(args: list[str], cwd: Path, launcher: list[str] = NTDM, env: dict | None = None) -> subprocess.Popen:
    """The command in a session of its own, so that a kill of the whole group reaches every
    process it started (torchrun's workers, the demo's pools), as a crash of the machine would."""
    return subprocess.Popen([*launcher, *args], cwd=cwd, env={**_env(), **(env or {})}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)


def _files(d: Path) -> set[Path]:
    return {p.relative_to(d) for p in d.rglob("*") if p.is_file()} if d.exists() else set()


def run(args: list[str], cwd: Path, watch: Path, launcher: list[str] = NTDM) -> float:
    """Run to completion; returns the working time: from the first file in ``watch`` to the end."""
    p = _start(args, cwd, launcher)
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


def run_killed(args: list[str], cwd: Path, watch: Path, work_s: float, rng: random.Random,
               launcher: list[str] = NTDM, group: bool = False) -> float:
    """Start, wait for the stage's first output file, SIGKILL after a random fraction of its
    working time (``group``: every process of the command's session at once); a run that
    finished first is repeated, from an empty output folder, with a kill drawn inside the working
    time that run took (the machine's speed varies between runs: the reference's working time
    alone once put every kill of a retry past the end). Returns the delay."""
    for attempt in range(6):
        delay = rng.uniform(0.1, 0.8) * work_s / (2 ** max(0, attempt - 1))
        p = _start(args, cwd, launcher)
        t0 = time.monotonic()
        while p.poll() is None and not _files(watch) and time.monotonic() - t0 < TIMEOUT:
            time.sleep(0.02)
        first = time.monotonic()
        while p.poll() is None and time.monotonic() - first < delay:
            time.sleep(0.01)
        if p.poll() is None:
            n = len(_files(watch))
            if group:
                os.killpg(p.pid, signal.SIGKILL)
            else:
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
          "images_written", "images_done", "images_skipped_existing", "workers", "s_per_image")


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


# ---- Kills on the write boundary (ntdm.io.files: NTDM_KILL_AT_WRITE) ----

def _complete(path: Path) -> None:
    """Raise unless ``path`` reads back whole as what its name says it is."""
    if path.is_dir():  # a search-map set (ntdm.inference.search_maps)
        json.loads((path / "meta.json").read_text())
        for name in ("G.npy", "A.npy"):
            np.load(path / name)
    elif path.suffix == ".json":
        json.loads(path.read_text())
    elif path.suffix == ".jsonl":
        [json.loads(line) for line in path.read_text().splitlines()]
    elif path.suffix == ".pt":
        torch.load(path, weights_only=False)
    elif path.suffix == ".npz":
        with np.load(path, allow_pickle=True) as z:
            [z[k] for k in z.files]
    elif path.suffix in (".png", ".JPEG"):
        from PIL import Image

        with Image.open(path) as im:
            im.load()
    else:
        path.read_text()


def _killed_at(stderr: str) -> tuple[str, Path]:
    """(phase, path) of the write the fault injection killed the process at."""
    line = next(x for x in stderr.splitlines() if x.startswith("NTDM_KILL_AT_WRITE: killed "))
    phase, path = line.removeprefix("NTDM_KILL_AT_WRITE: killed ").split(" replacing ", 1)
    return phase, Path(path)


# (stage, its output folder, the NTDM_KILL_AT_WRITE spec): every writer of results, checkpoints,
# search maps and data, killed before a replacement (the temporary written) or after it
WRITES = [
    ("make-data", "data", "before:3:*/images/*"),
    ("make-data", "data", "after:2:*/annotations/*.npz"),
    ("make-data", "data", "before:1:*/lists/*"),
    ("fit-shapes", "shapes", "before:3:*/checkpoint.pt"),  # the second checkpoint stays
    ("fit-shapes", "shapes", "after:1:*/model.pt"),
    ("train", "run", "before:4:*/checkpoint.pt"),
    ("train", "run", "after:2:*/log.jsonl"),
    ("infer", "infer", "before:2:*/L0/*.json"),
    ("infer", "infer", "after:2:*_amodal.png"),
    ("infer", "infer", "before:1:*/maps/*"),  # a search-map set, rendered into a folder of its own
]


@pytest.mark.parametrize(("stage", "folder", "spec"), WRITES, ids=[f"{w[0]}-{w[2]}" for w in WRITES])
def test_a_kill_on_the_write_boundary_leaves_the_old_file_or_the_new_one_and_a_rerun_finishes(ref, tmp_path, stage,
                                                                                               folder, spec):
    a, _ = ref
    args = {"make-data": ["make-data", "data", *DATA],
            "fit-shapes": ["fit-shapes", str(a / "data" / "CAD"), "--out", "shapes", *FIT],
            "train": ["train", "--data", str(a / "data"), "--shapes", str(a / "shapes"), "--out", "run", *TRAIN],
            "infer": ["infer", "--data", str(a / "data"), "--model", str(a / "run"), "--shapes", str(a / "shapes"),
                      "--out", "infer", *INFER, "--search-maps", "maps"]}[stage]
    p = _start(args, tmp_path, env={"NTDM_KILL_AT_WRITE": spec})
    try:
        _, err = p.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        pytest.fail(f"ntdm {stage} hung")
    assert p.returncode == -signal.SIGKILL, err.decode()
    phase, target = _killed_at(err.decode())
    assert target.is_relative_to(tmp_path / folder) or target.is_relative_to(tmp_path / "maps"), target
    temps = [q for q in target.parent.iterdir() if q.name.startswith(f".{target.name}.")]
    if phase == "before":  # the new content waits whole in its temporary; the target is the old one or none
        assert len(temps) == 1, temps
        _complete(temps[0])
        if target.exists():
            _complete(target)
    else:  # the new file is in place, whole; nothing of it is left in a temporary
        assert not temps, temps
        _complete(target)
    run(args, tmp_path, tmp_path / folder)
    same_tree(a / folder, tmp_path / folder, ignore=("search_maps",))


# ---- torchrun ----

def test_torchrun_training_killed_and_resumed_equals_an_uninterrupted_torchrun(ref, tmp_path):
    """``torchrun --nproc_per_node 2 -m ntdm.cli train`` (gloo, one thread per process) killed as
    a whole (every process at once, as a crash) and started again resumes from its checkpoint to
    the uninterrupted two-process run's result, bit for bit."""
    a, _ = ref
    args = ["train", "--data", str(a / "data"), "--shapes", str(a / "shapes"), "--out", "run", *TRAIN]
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    straight.mkdir()
    killed.mkdir()
    work = run(args, straight, straight / "run", TORCHRUN)
    assert json.loads((straight / "run" / "metrics.json").read_text())["processes"] == 2
    run_killed(args, killed, killed / "run", work, random.Random(SEED + 6), TORCHRUN, group=True)
    run(args, killed, killed / "run", TORCHRUN)
    same_tree(straight / "run", killed / "run")


# ---- ntdm demo as a whole ----

DEMO = ("import sys; sys.path.insert(0, 'tests'); from _demo_settings import TINY; from ntdm.demo import run_demo; "
        "run_demo(sys.argv[1], settings=TINY, progress=False)")


def _tables_without_times(path: Path) -> str:
    """tables.md with the wall-time column ("s / image") blanked: the one cell a rerun may change."""
    lines, col = [], None
    for line in path.read_text().splitlines():
        cells = line.split(" | ")
        if "s / image" in cells:
            col = cells.index("s / image")
        elif col is not None and line.startswith("| ") and len(cells) > col:
            cells[col] = "-"
        elif not line.startswith("|"):
            col = None
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def test_demo_killed_at_a_random_stage_and_rerun_gives_the_same_tables(tmp_path):
    """``ntdm demo`` (tiny settings) killed at a seeded random moment of its working time, every
    process of it at once, then run again: the same tables, metrics and per-image scores as an
    uninterrupted demo."""
    work = _run_demo(tmp_path / "straight")
    delay = run_killed([str(tmp_path / "killed")], ROOT, tmp_path / "killed", work, random.Random(SEED + 7),
                       [sys.executable, "-c", DEMO], group=True)
    print(f"ntdm demo: killed {delay:.1f} s into its {work:.1f} s")
    _run_demo(tmp_path / "killed")
    for name in ("metrics.json", "per_image.json", "metrics_per_category.json"):
        a, b = (json.loads((d / name).read_text()) for d in (tmp_path / "straight", tmp_path / "killed"))
        assert _strip(a) == _strip(b), name
    assert _tables_without_times(tmp_path / "straight" / "tables.md") == \
        _tables_without_times(tmp_path / "killed" / "tables.md")


def _run_demo(out: Path) -> float:
    """The tiny demo into ``out``, run from the repository root (DEMO finds tests/ there); its working time."""
    return run([str(out)], ROOT, out, [sys.executable, "-c", DEMO])
