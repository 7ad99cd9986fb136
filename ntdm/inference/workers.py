"""Inference over a data folder in several processes (``infer_dataset(..., workers=N)``,
``ntdm infer --workers N``, ``ntdm demo --infer-workers N``).

One image's inference is a sequence of small renders: on a CPU much of it is Python tracing
Dr.Jit kernels and torch bookkeeping, which one process runs on one core at a time. Independent
images in separate processes use the other cores. ``N`` workers are this process and ``N - 1``
worker processes (``python -c BOOT JOB``, which runs :func:`worker_main`: a fresh interpreter
that imports nothing of the caller's script, so a script without a ``__main__`` guard, or read
from stdin, works as in one process), started first, so that they load the models from their
folders (and check by content digest that they are this process's) while this process renders
the search maps or infers its first image. The search maps the first image lacks
(``search_dir``) are rendered before any image is inferred, so that none renders them again;
two or more missing categories side by side, every N-th by this process, the others by the
workers. Then every process takes the next pending image whenever it is free (a worker gets it
on its stdin and answers with one record line, which this process reads for the progress bar
and the summary; anything else a worker prints goes to this process's stderr). An image a
worker fails on is recorded as in a single process (its ``status: "failed"`` JSON); a worker
that dies stops the run naming it and its exit status, and the images finished so far are kept
(a rerun resumes). On Linux a worker ends with its parent (``PR_SET_PDEATHSIG``, set before its
imports), so a killed run leaves no worker behind.

Same result as one process: every image is seeded by its own (seed, subset, index) and the
renderers are reseeded per image; every image of a parallel run, the parent's included, runs on
:func:`workers_torch_threads` torch threads (and the config's Dr.Jit threads), so one image gives
the same bits as in a single process run on that many torch threads.
"""
from __future__ import annotations

import json
import os
import pickle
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
    """Every item's record (``ImageJob.run``), inferred by this process and ``workers - 1`` worker
    processes side by side, each taking the next pending image when it is free. ``model_dirs``:
    the training run folder and the shapes root ``trained`` and ``shapes`` came from."""
    from tqdm import tqdm

    from ntdm.fingerprint import digest

    threads = workers_torch_threads(workers)
    records = {item: job.record(item, "skipped") for item in items if job.done(item)}
    pending = [item for item in items if item not in records]
    bar = tqdm(total=len(items), initial=len(records), desc=f"infer ({workers} workers)", disable=not progress)
    if not pending:
        bar.close()
        return [records[item] for item in items]
    spec = {"job": job, "model_dirs": tuple(str(d) for d in model_dirs), "threads": threads,
            "digests": (digest(trained), digest(shapes)), "device": trained.background.device.type}
    with set_threads(torch=threads):
        # the maps the first image lacks (cheap to find out), so that as many processes start as have work
        missing = job.prepare_maps(pending[0], trained, shapes, renderers, render=False) if job.search_dir else []
        n_children = min(workers - 1, max(len(pending) - 1, len(missing) - 1))
        with tempfile.TemporaryDirectory(prefix="ntdm-workers-") as tmp:
            pool = _Pool([_start(Path(tmp) / f"worker{i}.pkl", spec) for i in range(n_children)], pending, records, bar)
            try:
                _prepare_maps_in_parallel(job, pending[0], missing, trained, shapes, renderers, pool)
                pool.dispatch()
                while (item := pool.take()) is not None:
                    pool.done(item, job.run(item, trained, shapes, renderers))
                pool.finish()
            finally:
                pool.close()
    bar.close()
    return [records[item] for item in items]


def _prepare_maps_in_parallel(job, item: tuple[str, int], missing: list[str], trained, shapes: dict, renderers,
                              pool: "_Pool") -> None:
    """Render the search maps image ``item`` lacks (``missing``) before any image is inferred, one
    category per process side by side: this process renders every n-th missing category, the
    worker processes the others (one process would render them one after the other while the
    cores idle, and every image would wait for them). The maps are the same whoever renders them
    (their samples follow from their key)."""
    if not missing:
        return  # none, or maps held in memory only (another process's would not reach this one)
    n = 1 + len(pool.procs)
    groups = [missing[i::n] for i in range(min(n, len(missing)))]
    for i, group in enumerate(groups[1:]):
        pool.send(i, {"item": list(item), "maps": group})
    job.prepare_maps(item, trained, shapes, renderers, categories=groups[0])
    pool.wait_for_maps()


class _Pool:
    """The worker processes of a parallel run and the images left to infer.

    A worker says it is ready once its models are loaded, then gets one command at a time on its
    stdin (an image to infer, or search maps to render) and answers each with one record line on
    its stdout; one reader thread per worker files the answer and hands that worker the next
    pending image, while this process's own thread takes images from the same queue (:meth:`take`).
    A worker that exits with an image or maps outstanding, or with a non-zero status, is an error
    (:meth:`take`, :meth:`finish` and :meth:`wait_for_maps` raise it); its finished images are kept.
    """

    def __init__(self, procs: list[subprocess.Popen], pending: list[tuple[str, int]], records: dict, bar):
        self.procs, self.records, self.bar = procs, records, bar
        self.pending = list(pending)
        self.outstanding: dict[int, object] = {}  # worker -> its item, or "maps"
        self.ready: set[int] = set()  # workers that are loaded and have nothing to do
        self.released: set[int] = set()  # workers told to stop (their exit status does not matter)
        self.dispatching = False
        self.error: str | None = None
        self.cond = threading.Condition()
        self.readers = [threading.Thread(target=self._read, args=(i,), daemon=True) for i in range(len(procs))]
        for r in self.readers:
            r.start()

    def send(self, i: int, command: dict) -> None:
        """Give worker ``i`` a command, an image or maps to render (it waits in the pipe while the
        worker loads); the worker holds it until its answer."""
        with self.cond:  # (re-entrant: the readers send under it too)
            self.outstanding[i] = "maps" if "maps" in command else tuple(command["item"])
            try:
                self.procs[i].stdin.write(json.dumps(command) + "\n")
                self.procs[i].stdin.flush()
            except (OSError, ValueError):  # it has died (or its pipe is closed); its reader reports it
                pass

    def wait_for_maps(self) -> None:
        with self.cond:
            self.cond.wait_for(lambda: self.error or "maps" not in self.outstanding.values())
            self._raise()

    def dispatch(self) -> None:
        """From now on, every free worker takes the next pending image."""
        with self.cond:
            self.dispatching = True
            for i in sorted(self.ready):
                self._give(i)

    def take(self) -> tuple[str, int] | None:
        """The next pending image for this process, or None when none is left."""
        with self.cond:
            self._raise()
            return self.pending.pop(0) if self.pending else None

    def done(self, item: tuple[str, int], record: dict) -> None:
        with self.cond:
            self.records[item] = record
            self.bar.update(1)

    def finish(self) -> None:
        """Wait for the workers' outstanding images; stop the workers that have none."""
        with self.cond:
            for i in range(len(self.procs)):
                if i not in self.outstanding:
                    self._release(i)
            self.cond.wait_for(lambda: self.error or not self.outstanding)
            self._raise()

    def close(self) -> None:
        for i, proc in enumerate(self.procs):
            with self.cond:
                self.released.add(i)
            if proc.poll() is None:
                proc.terminate()
            proc.wait()
        for r in self.readers:
            r.join(timeout=10)

    def _give(self, i: int) -> None:
        # under self.cond: worker i is free
        if self.dispatching and self.pending and not self.error:
            self.send(i, {"item": list(self.pending.pop(0))})
        elif self.dispatching:
            self._release(i)
        else:
            self.ready.add(i)

    def _release(self, i: int) -> None:
        # under self.cond: nothing more for worker i; a loaded worker exits at the end of its stdin
        self.ready.discard(i)
        if i not in self.released:
            self.released.add(i)
            try:
                self.procs[i].stdin.close()
            except (OSError, ValueError):
                pass

    def _raise(self) -> None:
        if self.error:
            raise RuntimeError(self.error)

    def _read(self, i: int) -> None:
        proc = self.procs[i]
        for line in proc.stdout:
            if not line.startswith(RECORD):  # the worker's own output (library messages, warnings)
                sys.stderr.write(line)
                continue
            msg = json.loads(line[len(RECORD):])
            with self.cond:
                if "record" in msg:
                    self.records[tuple(msg["item"])] = msg["record"]
                    self.bar.update(1)
                if "ready" not in msg:  # the answer to its outstanding command
                    self.outstanding.pop(i, None)
                if i not in self.outstanding:  # (a ready worker may already hold the maps to render)
                    self._give(i)
                self.cond.notify_all()
        status = proc.wait()
        with self.cond:
            lost = self.outstanding.pop(i, None)
            if (lost is not None or (status != 0 and i not in self.released)) and not self.error:
                done = sum(1 for r in self.records.values() if r["status"] != "skipped")
                what = "rendering search maps" if lost == "maps" else f"after {done} images of the run"
                self.error = (f"inference worker {i} exited with status {status} {what} (its error is printed "
                              "above); the finished images and maps are kept, a rerun resumes")
            self.cond.notify_all()


def _start(spec_path: Path, spec: dict) -> subprocess.Popen:
    """A worker process on ``spec`` (pickled to ``spec_path``); ntdm importable as in this process."""
    import ntdm

    with open(spec_path, "wb") as f:
        pickle.dump(spec, f)
    root = str(Path(ntdm.__file__).resolve().parents[1])  # where this ntdm is imported from
    return subprocess.Popen([sys.executable, "-c", BOOT, str(spec_path), str(os.getpid()), root],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)


def worker_main(spec_path: str) -> int:
    """A worker process: load the models, check they are the parent's, say it is ready, then
    answer each command line on stdin with one record line on stdout (``{"item": [subset, k]}``:
    infer that image; with ``"maps": [categories]``: render those categories' search maps for
    the image's geometry) until stdin ends."""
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
    print(RECORD + json.dumps({"ready": True}), flush=True)
    with renderers.render_threads(job.cfg.render_threads):
        for line in sys.stdin:
            command = json.loads(line)
            item = tuple(command["item"])
            if "maps" in command:
                rendered = job.prepare_maps(item, trained, shapes, renderers, categories=command["maps"])
                print(RECORD + json.dumps({"maps": rendered}), flush=True)
            else:
                rec = job.run(item, trained, shapes, renderers)
                print(RECORD + json.dumps({"item": list(item), "record": rec}), flush=True)
    return 0
