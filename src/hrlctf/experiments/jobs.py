"""Running independent experiment runs: one after another, in local worker processes, or as Ray tasks.

Every experiment here (``hrlctf reproduce``, ``hrlctf sweep``) is a list of independent runs, each described by
a picklable dict and executed by a module-level function, so the same list runs on any backend:

- ``local`` with ``workers = 1``: in this process, in order;
- ``local`` with ``workers > 1``: a :class:`concurrent.futures.ProcessPoolExecutor` (spawned processes, one
  torch thread each; see docs/performance.md for what two workers give on two cores);
- ``ray``: one Ray task per run on the Ray cluster at ``address``, or, when it is empty, on a new local Ray
  instance that listens on 127.0.0.1 only (:func:`~hrlctf.experiments.ray_local.start_ray`; docs/cluster.md).

Progress is the same on every backend (:class:`~hrlctf.progress.RunBoard`): this process reads each run
folder's ``progress.csv`` (one row per training iteration) every ``poll_s`` seconds, so a run in a worker
process or a Ray task shows its steps (or episodes), steps/s and win rate, and reports finishes as they happen
(a Ray task shows once its run has written ``progress.csv``: Ray queues the tasks beyond its CPUs).
A job whose folder holds ``done.json`` has finished before: it says ``skipped (finished)`` and its function runs
here (it only reads the result back).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..progress import ProgressOptions, RunBoard

__all__ = ["run_jobs", "job_name", "last_row"]

#: The ``progress.csv`` column that counts each unit of a job's ``"total"``.
_COLUMN = {"steps": "global_step", "episodes": "episodes"}


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def job_name(job: dict[str, Any]) -> str:
    """A job's ``"out"``, relative to its ``"root"`` when given (``"?"`` without one)."""
    out = Path(job.get("out", "?"))
    return str(out.relative_to(job["root"])) if "root" in job else str(out)


def last_row(progress_csv: Path) -> dict[str, str] | None:
    """The last complete row of a ``progress.csv`` being written (None: no file, or no row yet)."""
    try:
        with open(progress_csv, "rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 65536))
            tail = f.read().decode(errors="replace")
    except OSError:
        return None
    lines = tail.split("\n")[:-1]  # the text after the last newline may be a row being written
    if not lines or (len(lines) == 1 and size <= 65536):
        return None  # the header alone
    values = lines[-1].strip().split(",")
    return dict(zip(header, values, strict=False)) if len(values) == len(header) else None


def _float(row: dict[str, str], key: str) -> float:
    try:
        return float(row.get(key, "nan"))
    except ValueError:
        return float("nan")


class _Watcher(threading.Thread):
    """Reads the running jobs' ``progress.csv`` every ``poll_s`` seconds and reports them on ``board``."""

    def __init__(self, board: RunBoard, poll_s: float) -> None:
        super().__init__(daemon=True)
        self.board, self.poll_s = board, poll_s
        self.jobs: dict[str, dict[str, Any]] = {}
        self.queued: dict[str, tuple[dict[str, Any], float]] = {}
        self.lock = threading.Lock()
        self.halt = threading.Event()

    def add(self, job: dict[str, Any]) -> None:
        """Watch ``job`` (started), from what its folder's ``progress.csv`` holds already (a resumed run)."""
        before = self._done(job, last_row(Path(job["out"]) / "progress.csv") if "out" in job else None)
        self.board.start(job_name(job), job.get("total"), job.get("unit", "steps"),
                         0 if math.isnan(before) else before)
        with self.lock:
            self.jobs[job_name(job)] = job

    def queue(self, job: dict[str, Any]) -> None:
        """Watch for ``job`` (sent to Ray) to start: its ``progress.csv`` written from now on."""
        with self.lock:
            self.queued[job_name(job)] = (job, time.time())

    def _check_queued(self) -> None:
        with self.lock:
            queued = list(self.queued.items())
        for name, (job, since) in queued:
            try:
                began = (Path(job["out"]) / "progress.csv").stat().st_mtime >= since - 1.0
            except (OSError, KeyError):
                began = False
            if began:
                with self.lock:
                    self.queued.pop(name, None)
                self.add(job)

    @staticmethod
    def _done(job: dict[str, Any], row: dict[str, str] | None) -> float:
        return float("nan") if row is None else _float(row, _COLUMN.get(job.get("unit", "steps"), "global_step"))

    def remove(self, job: dict[str, Any]) -> None:
        """Stop watching ``job`` (finished), after reading its last row."""
        with self.lock:
            was_queued = self.queued.pop(job_name(job), None) is not None
        if was_queued:
            self.add(job)
        self.poll_once([(job_name(job), job)])
        with self.lock:
            self.jobs.pop(job_name(job), None)

    def poll_once(self, jobs: list[tuple[str, dict[str, Any]]] | None = None) -> None:
        """Report the last row of each of ``jobs`` (default: all watched)."""
        if jobs is None:
            with self.lock:
                jobs = list(self.jobs.items())
        for name, job in jobs:
            if "out" not in job:
                continue
            row = last_row(Path(job["out"]) / "progress.csv")
            done = self._done(job, row)
            if row is not None and not math.isnan(done):
                self.board.update(name, done, _float(row, "steps_per_s"), _float(row, "win_rate"))

    def run(self) -> None:
        while not self.halt.wait(self.poll_s):
            self._check_queued()
            self.poll_once()


def run_jobs(fn: Callable[[dict[str, Any]], Any], jobs: list[dict[str, Any]], *, backend: str = "local",
             workers: int = 1, address: str = "", log: Callable[[str], None] = print, title: str = "runs",
             options: ProgressOptions | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]`` on ``backend``, with progress shown under ``title``. A job's ``"total"`` and
    ``"unit"`` (``steps``, the default, or ``episodes``) say how far its run goes. A failing run raises here,
    in the caller."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend = {backend!r} is not allowed; expected 'local' or 'ray'")
    options = options or ProgressOptions()
    board = RunBoard(title, len(jobs), log=log, options=options)
    results: list[Any] = [None] * len(jobs)
    todo = []
    try:
        for k, j in enumerate(jobs):  # runs that finished before: read back here
            if "out" in j and (Path(j["out"]) / "done.json").exists():
                results[k] = fn(j)
                board.skip(job_name(j))
            else:
                todo.append(k)
        watcher = _Watcher(board, options.poll_s)
        watcher.start()
        try:
            _dispatch(fn, jobs, todo, results, watcher, backend=backend, workers=workers, address=address)
        finally:
            watcher.halt.set()
            watcher.join()
    finally:
        board.close()
    return results


def _dispatch(fn: Callable[[dict[str, Any]], Any], jobs: list[dict[str, Any]], todo: list[int],
              results: list[Any], watcher: _Watcher, *, backend: str, workers: int, address: str) -> None:
    """Run ``jobs[k]`` for ``k`` in ``todo`` into ``results``, telling ``watcher`` when each starts and ends."""
    if backend == "ray":
        import ray

        from .ray_local import start_ray

        start_ray(address)  # the cluster at address, or a local instance on 127.0.0.1 only
        remote = ray.remote(num_cpus=1)(fn)
        refs = {}
        for k in todo:
            refs[remote.remote(jobs[k])] = k
            watcher.queue(jobs[k])  # shown once its run writes progress.csv (Ray queues tasks past the CPUs)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=watcher.poll_s)
            for ref in ready:
                k = refs[ref]
                results[k] = ray.get(ref)  # re-raises a task's error here
                watcher.remove(jobs[k])
                watcher.board.finish(job_name(jobs[k]))
        return
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        n = min(workers, len(todo))
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"), initializer=_one_thread) as pool:
            futures = {pool.submit(fn, jobs[k]): k for k in todo}
            started: set[int] = set()
            pending = set(futures)
            while pending:
                # a job shows once a worker has taken it: the pool queues one job ahead, so at most n at a time
                for fut in sorted(pending, key=futures.__getitem__):
                    running = sum(f in pending and futures[f] in started for f in futures)
                    if futures[fut] not in started and running < n and (fut.running() or fut.done()):
                        started.add(futures[fut])
                        watcher.add(jobs[futures[fut]])
                done, pending = wait(pending, timeout=watcher.poll_s, return_when=FIRST_COMPLETED)
                for fut in done:
                    k = futures[fut]
                    results[k] = fut.result()  # re-raises a worker's error here
                    if k not in started:
                        watcher.add(jobs[k])
                    watcher.remove(jobs[k])
                    watcher.board.finish(job_name(jobs[k]))
        return
    for k in todo:
        watcher.add(jobs[k])
        results[k] = fn(jobs[k])
        watcher.remove(jobs[k])
        watcher.board.finish(job_name(jobs[k]))
