"""Inference over a data folder in several processes (``infer_dataset(..., workers=N)``,
``ntdm infer --workers N``, ``ntdm demo --infer-workers N``).

One image's inference is a sequence of small renders: on a CPU much of it is Python tracing
Dr.Jit kernels and torch bookkeeping, which one process runs on one core at a time. Independent
images in separate processes use the other cores. The parent infers the first image that is not
done itself, so that the search maps it renders (``search_dir``) are on disk before the workers
start and none renders them again (the maps of two or more categories that are missing are
rendered first, side by side: every N-th category by the parent, the others by worker processes
of their own); then ``N`` worker processes (``python -c BOOT JOB``, which
runs :func:`worker_main`: a fresh interpreter that imports nothing of the caller's script,
so a script without a ``__main__`` guard, or read from stdin, works as in one process) load the
models from their folders, check that they are the parent's (by content digest), and take the
remaining images round-robin. Each worker prints one record line per image, which the parent
reads for the progress bar and the summary; anything else a worker prints goes to the parent's
stderr. An image a worker fails on is recorded as in a single process (its ``status: "failed"``
JSON); a worker that dies stops the run naming it and its exit status, and the images finished
so far are kept (a rerun resumes). On Linux a worker ends with its parent (``PR_SET_PDEATHSIG``,
set before its imports), so a killed run leaves no worker behind.

Same result as one process: every image is seeded by its own (seed, subset, index) and the
renderers are reseeded per image; every image of a parallel run, the parent's included, runs on
:func:`workers_torch_threads` torch threads (and the config's Dr.Jit threads), so one image gives
the same bits as in a single process run on that many torch threads.
"""
from __future__ import annotations

import json
import os
import pickle
import queue as queue_module
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import torch

from ntdm.inference.models import load_models, renderers_for
from ntdm.threads import set_threads

RECORD = "NTDM-RECORD "  # the prefix of a worker's record lines on its stdout

# A worker's first lines, before it imports anything heavy: on Linux the kernel is asked to end it
# (SIGTERM) when its parent dies (PR_SET_PDEATHSIG = 1), so that a killed run (SIGKILL: no
# clean-up of its own) leaves no worker inferring behind it; a parent already gone ends it at once.
BOOT = """import sys
if sys.platform.startswith("linux"):
    import ctypes, os, signal
    ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))
    if os.getppid() != int(sys.argv[2]):
        sys.exit(1)
sys.path.insert(0, sys.argv[3])  # the parent's ntdm, not one the working folder may hold
from ntdm.inference.workers import worker_main
sys.exit(worker_main(sys.argv[1]))
"""


# The most worker processes the default starts: each holds the models and the search maps it
# reads (the demo's maps: 0.33 GB on disk, held in memory by every process), so many cores must
# not mean as many copies.
MAX_DEFAULT_WORKERS = 4


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def default_workers(device: str | torch.device = "cpu") -> int:
    """The worker processes ``ntdm infer`` starts without ``--workers``: one per usable core, at
    most :data:`MAX_DEFAULT_WORKERS`, on the CPU (one process keeps about one core busy:
    docs/decisions/022-inference-workers.md); one on a GPU, whose single device the processes
    would share."""
    return 1 if torch.device(device).type != "cpu" else max(1, min(usable_cores(), MAX_DEFAULT_WORKERS))


def workers_torch_threads(workers: int) -> int:
    """torch threads of each process of a parallel run: this process's count shared by the
    workers, at least one."""
    return max(1, torch.get_num_threads() // max(1, workers))


def run_parallel(job, items: list[tuple[str, int]], trained, shapes: dict, renderers, workers: int,
                 model_dirs: tuple[str | os.PathLike, str | os.PathLike], progress: bool = True) -> list[dict]:
    """Every item's record (``ImageJob.run``), inferred by this process (the first pending one)
    and ``workers`` worker processes (the rest, round-robin). ``model_dirs``: the training run
    folder and the shapes root ``trained`` and ``shapes`` came from."""
    from tqdm import tqdm

    from ntdm.fingerprint import digest

    threads = workers_torch_threads(workers)
    records = {item: job.record(item, "skipped") for item in items if job.done(item)}
    pending = [item for item in items if item not in records]
    bar = tqdm(total=len(items), initial=len(records), desc=f"infer ({workers} workers)", disable=not progress)
    spec = {"job": job, "model_dirs": tuple(str(d) for d in model_dirs), "threads": threads,
            "digests": (digest(trained), digest(shapes)), "device": trained.background.device.type}
    with set_threads(torch=threads):
        if pending:  # the first pending image here: its search maps go to disk before the workers start
            _prepare_maps_in_parallel(job, pending[0], trained, shapes, renderers, workers, spec)
            records[pending[0]] = job.run(pending[0], trained, shapes, renderers)
            bar.update(1)
    rest = pending[1:]
    chunks = [rest[i::workers] for i in range(workers) if rest[i::workers]]
    if chunks:
        with tempfile.TemporaryDirectory(prefix="ntdm-workers-") as tmp:
            procs = [_start(Path(tmp) / f"worker{i}.pkl", {**spec, "items": chunk}) for i, chunk in enumerate(chunks)]
            try:
                _collect(procs, records, len(rest), bar)
            finally:
                for proc in procs:
                    if proc.poll() is None:
                        proc.terminate()
                    proc.wait()
    bar.close()
    return [records[item] for item in items]


def _prepare_maps_in_parallel(job, item: tuple[str, int], trained, shapes: dict, renderers, workers: int,
                              spec: dict) -> None:
    """Render the search maps image ``item`` lacks, one category per process side by side: this
    process renders every ``workers``-th missing category, worker processes the others, before any
    image is inferred (one process would render them one after the other while the cores idle).
    The maps are the same whoever renders them (their samples follow from their key)."""
    if job.search_dir is None:
        return  # maps held in memory only: another process's would not reach this one
    missing = job.prepare_maps(item, trained, shapes, renderers, render=False)
    if len(missing) < 2:
        return  # none, or one: the first image renders it as it goes
    groups = [missing[i::workers] for i in range(min(workers, len(missing)))]
    with tempfile.TemporaryDirectory(prefix="ntdm-maps-") as tmp:
        procs = [_start(Path(tmp) / f"maps{i}.pkl", {**spec, "items": [item], "maps": group})
                 for i, group in enumerate(groups[1:], start=1)]
        try:
            job.prepare_maps(item, trained, shapes, renderers, categories=groups[0])
            for i, proc in enumerate(procs, start=1):
                out, _ = proc.communicate()  # its record line; anything else it printed goes to stderr
                sys.stderr.write("".join(line + "\n" for line in out.splitlines() if not line.startswith(RECORD)))
                if proc.returncode != 0:
                    raise RuntimeError(f"search-map worker {i} ({', '.join(groups[i])}) exited with status "
                                       f"{proc.returncode} (its error is printed above); the maps written so far "
                                       "are kept, a rerun renders the rest")
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.terminate()
                proc.wait()


def _start(spec_path: Path, spec: dict) -> subprocess.Popen:
    """A worker process on ``spec`` (pickled to ``spec_path``); ntdm importable as in this process."""
    import ntdm

    with open(spec_path, "wb") as f:
        pickle.dump(spec, f)
    root = str(Path(ntdm.__file__).resolve().parents[1])  # where this ntdm is imported from
    return subprocess.Popen([sys.executable, "-c", BOOT, str(spec_path), str(os.getpid()), root],
                            stdout=subprocess.PIPE, text=True, bufsize=1)


def _collect(procs: list[subprocess.Popen], records: dict, n: int, bar) -> None:
    """Receive ``n`` records from the workers' stdout; a worker that exits before sending all of
    its own stops the run (RuntimeError naming it and its exit status)."""
    lines: queue_module.Queue = queue_module.Queue()

    def read(i: int, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            if line.startswith(RECORD):
                lines.put((i, json.loads(line[len(RECORD):])))
            else:  # the worker's own output (library messages, warnings)
                sys.stderr.write(line)
        lines.put((i, None))  # end of its output: it has exited or is exiting

    readers = [threading.Thread(target=read, args=(i, p), daemon=True) for i, p in enumerate(procs)]
    for r in readers:
        r.start()
    got, open_ = 0, len(procs)
    while got < n and open_:
        i, msg = lines.get()
        if msg is None:
            open_ -= 1
            status = procs[i].wait()
            if status != 0:
                raise RuntimeError(f"inference worker {i} exited with status {status} after {got} of {n} images of "
                                   "the workers (its error is printed above); the finished images are kept, a "
                                   "rerun resumes")
            continue
        records[tuple(msg["item"])] = msg["record"]
        got += 1
        bar.update(1)
    if got < n:
        raise RuntimeError(f"inference workers sent {got} of {n} records and exited; the finished images are kept, "
                           "a rerun resumes")


def worker_main(spec_path: str) -> int:
    """A worker process: load the models, check they are the parent's, infer the spec's items,
    print one record line per image (a spec with ``maps``: render those categories' search maps
    for its one item's geometry instead, print one record line naming them)."""
    with open(spec_path, "rb") as f:
        spec = pickle.load(f)
    set_threads(torch=spec["threads"])
    from ntdm.fingerprint import digest

    job = spec["job"]
    run_dir, shapes_dir = spec["model_dirs"]
    trained, shapes = load_models(run_dir, shapes_dir, spec["device"])
    if (digest(trained), digest(shapes)) != tuple(spec["digests"]):
        raise RuntimeError(f"inference worker: the models in {run_dir} and {shapes_dir} are not the ones the run "
                           "was started with (content digests differ)")
    renderers = renderers_for(trained, job.cfg, job.backend)
    with renderers.render_threads(job.cfg.render_threads):
        if "maps" in spec:  # a search-map worker: render these categories' maps for the item's geometry
            rendered = job.prepare_maps(tuple(spec["items"][0]), trained, shapes, renderers, categories=spec["maps"])
            print(RECORD + json.dumps({"maps": rendered}), flush=True)
            return 0
        for item in spec["items"]:
            rec = job.run(tuple(item), trained, shapes, renderers)
            print(RECORD + json.dumps({"item": list(item), "record": rec}), flush=True)
    return 0
