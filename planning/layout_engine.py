"""Runs a layout study's tasks on Dask distributed, streaming results to a file.

- **Engine**: a ``distributed.LocalCluster`` (processes, one thread each) by default,
  or an existing cluster (``scheduler="tcp://host:8786"``), or ``"serial"`` (this
  process, the reference).  Each task is submitted under its own key
  (``Task.engine_key``) with ``retries``: a task that raises is re-run; a task whose
  worker dies is re-run by the scheduler on another worker.
- **Worker-local plants**: Drake objects are never pickled.  A task carries only
  plain dataclasses; on the worker, ``worker_checker`` builds the
  ``CollisionChecker`` (MultibodyPlant + SceneGraph) of the task's (layout,
  workpiece) once and keeps it in a small per-process LRU cache, so the patterns of
  one cell share one plant.
- **Results file** (JSON lines): a header line with the study config, then one line
  per finished task, written in one ``write`` + flush + fsync as each result arrives
  (``as_completed``).  A study restarted on the same file skips every key already in
  it (``load_results``): nothing is computed twice, nothing is lost; a torn last line
  (the process killed mid-write) is cut off and its task re-run.  A task that fails
  after its retries is written as an error line and re-run by the next resume.
"""

from __future__ import annotations

import collections
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from scancell.planning import layout_study as L

# Plants kept per worker process: the distinct (layout, workpiece) cells it saw last.
CHECKER_CACHE_SIZE = 8
_CHECKERS: "collections.OrderedDict" = collections.OrderedDict()
_STATS = {"built": 0, "reused": 0}


def _in_dask_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
        return True
    except (ImportError, ValueError):
        return False


def worker_checker(layout, workpiece):
    """This process's CollisionChecker for (layout, workpiece), built on first use.
    Returns (checker, reused)."""
    key = (layout, workpiece)
    if key in _CHECKERS:
        _CHECKERS.move_to_end(key)
        _STATS["reused"] += 1
        return _CHECKERS[key], True
    from scancell.planning.value import CollisionChecker

    if not _STATS["built"] and _in_dask_worker():
        # One engine thread per core: numba's parallel IK kernel must not spread over
        # the cores the other workers use (the serial engine keeps the process's own).
        import numba

        numba.set_num_threads(1)
    checker = CollisionChecker(workpiece, layout)
    _CHECKERS[key] = checker
    _STATS["built"] += 1
    while len(_CHECKERS) > CHECKER_CACHE_SIZE:
        _CHECKERS.popitem(last=False)
    return checker, False


def run_task(task: L.Task, config: L.StudyConfig) -> dict:
    """One task on this process (any worker, or the serial engine)."""
    t0, c0 = time.perf_counter(), time.process_time()
    checker, reused = worker_checker(task.setup.layout(), task.workpiece)
    rec = L.evaluate_task(task, config, checker)
    rec.update(worker=f"{os.uname().nodename}:{os.getpid()}", checker_reused=reused,
               time_task_s=time.perf_counter() - t0, cpu_task_s=time.process_time() - c0)
    return rec


@dataclass
class FailOnce:
    """Fault injector: the first attempt of every task (across processes, marked by a
    file in ``marker_dir``) raises; later attempts run ``run_task``.  For tests of
    the retry path."""

    marker_dir: str

    def __call__(self, task: L.Task, config: L.StudyConfig) -> dict:
        marker = Path(self.marker_dir) / task.engine_key
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return run_task(task, config)
        os.close(fd)
        raise RuntimeError(f"injected fault in task {task.key} (first attempt)")


# -- the results file ------------------------------------------------------------------
class ResultsFile:
    """Append-per-result JSON lines (module docstring)."""

    def __init__(self, file, config: L.StudyConfig):
        self.file = Path(file)
        self.config = config
        self.records: dict = {}
        self.errors: dict = {}
        self.torn = 0
        if self.file.exists() and self.file.stat().st_size:
            self._load()
        else:
            self.file.parent.mkdir(parents=True, exist_ok=True)
            self._append({"study": config.to_dict(), "format": "scancell-layout-study/1"})

    def _load(self):
        raw = self.file.read_bytes()
        good_end = raw.rfind(b"\n") + 1
        if good_end < len(raw):  # a torn last line: cut it, its task runs again
            self.torn += 1
            with open(self.file, "r+b") as f:
                f.truncate(good_end)
                f.flush()
                os.fsync(f.fileno())
        lines = raw[:good_end].decode().splitlines()
        for n, line in enumerate(lines, 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{self.file}:{n}: not a JSON line ({err.msg}); the results file is damaged "
                                 "(only a torn last line is repaired)") from None
            if n == 1:
                if "study" not in rec:
                    raise ValueError(f"{self.file}:1: no study header; not a layout study results file")
                old = rec["study"]
                new = self.config.to_dict()
                diff = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
                if diff:
                    k = diff[0]
                    raise ValueError(f"{self.file}:1: study config {k} = {old.get(k)!r} in the file, {new.get(k)!r} "
                                     f"now; resume with the same settings or write to another --out")
                continue
            if "error" in rec:
                self.errors[rec["key"]] = rec
            elif rec["key"] not in self.records:
                self.records[rec["key"]] = rec
                self.errors.pop(rec["key"], None)

    def _append(self, rec: dict):
        data = (L.dumps(rec) + "\n").encode()
        fd = os.open(self.file, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, data)  # one write of one whole line
            os.fsync(fd)
        finally:
            os.close(fd)

    def add(self, rec: dict) -> bool:
        """Append a finished task; False (not written) if its key is already there."""
        if rec["key"] in self.records:
            return False
        self._append(rec)
        self.records[rec["key"]] = rec
        self.errors.pop(rec["key"], None)
        return True

    def add_error(self, key: str, error: str):
        rec = {"key": key, "error": error}
        self._append(rec)
        self.errors[key] = rec


@dataclass
class StudyRun:
    """What one run of ``run_study`` did."""

    n_tasks: int
    n_resumed: int  # finished in the file before this run
    n_computed: int = 0
    n_failed: int = 0
    n_torn: int = 0
    wall_s: float = 0.0
    engine: str = ""
    n_workers: int = 0
    records: list = field(default_factory=list, repr=False)

    @property
    def complete(self) -> bool:
        return len(self.records) == self.n_tasks


def _bar(total, initial, enabled):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="layout study", unit="task", disable=not enabled,
                dynamic_ncols=True)


def run_study(tasks, config: L.StudyConfig, results_file, scheduler: str | None = None, n_workers: int = 2,
              retries: int = 2, progress: bool = True, on_result=None, task_fn=None) -> StudyRun:
    """Run every task not yet in ``results_file``; see the module docstring.

    ``scheduler``: None (a LocalCluster of ``n_workers`` processes), "serial", or an
    existing scheduler's address.  ``on_result(record, run)`` is called after each
    result is written (progress hooks; an exception there stops the study, and the
    file keeps every result written so far).  ``task_fn`` replaces ``run_task``
    (fault injection)."""
    task_fn = task_fn or run_task
    results = ResultsFile(results_file, config)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("the study lists a task twice")
    pending = [t for t in tasks if t.key not in results.records]
    run = StudyRun(n_tasks=len(tasks), n_resumed=len(tasks) - len(pending), n_torn=results.torn)
    t0 = time.perf_counter()
    bar = _bar(len(tasks), run.n_resumed, progress)

    def finished(rec):
        if results.add(rec):
            run.n_computed += 1
            bar.update(1)
            if on_result is not None:
                on_result(rec, run)

    try:
        if scheduler == "serial":
            run.engine, run.n_workers = "serial", 1
            for t in pending:
                for attempt in range(retries + 1):  # as the engine does: retries, then an error line
                    try:
                        rec = task_fn(t, config)
                        break
                    except Exception as err:  # noqa: BLE001 -- any task failure is recorded, not fatal
                        rec, last = None, err
                if rec is None:
                    results.add_error(t.key, f"{type(last).__name__}: {last}")
                    bar.write(f"task {t.key} failed after {retries} retries: {type(last).__name__}: {last}")
                else:
                    finished(rec)
        elif pending:
            _run_dask(pending, config, scheduler, n_workers, retries, task_fn, finished, results, run, bar)
    finally:
        bar.close()
        run.wall_s = time.perf_counter() - t0
        wanted = set(keys)
        run.records = [results.records[k] for k in keys if k in results.records]
        run.n_failed = len([k for k in results.errors if k in wanted and k not in results.records])
    return run


def _run_dask(pending, config, scheduler, n_workers, retries, task_fn, finished, results, run, bar):
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="20s")
        run.engine = f"dask {scheduler}"
    else:
        logging.getLogger("distributed").setLevel(logging.ERROR)
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
        run.engine = f"dask LocalCluster({n_workers} workers)"
    try:
        run.n_workers = len(client.scheduler_info(n_workers=-1)["workers"]) if scheduler else n_workers
        by_key = {t.engine_key: t for t in pending}
        # Submitted in order, so that the patterns of one cell run close together (and
        # mostly on a worker that already holds its plant).
        futures = [client.submit(task_fn, t, config, key=t.engine_key, retries=retries, pure=False)
                   for t in pending]
        try:
            for fut in as_completed(futures):
                task = by_key[fut.key]
                if fut.status == "error":
                    err = fut.exception()
                    results.add_error(task.key, f"{type(err).__name__}: {err}")
                    bar.write(f"task {task.key} failed after {retries} retries: {type(err).__name__}: {err}")
                    continue
                finished(fut.result())
        finally:
            client.cancel([f for f in futures if not f.done()])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def serial_reference(tasks, config, results_file) -> StudyRun:
    """The same study in this process (the reference a distributed run must equal)."""
    return run_study(tasks, config, results_file, scheduler="serial", progress=False)


def is_nan(v) -> bool:
    return isinstance(v, float) and math.isnan(v)
