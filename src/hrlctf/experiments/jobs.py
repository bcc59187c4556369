"""Running independent experiment runs: one after another, in local worker processes, or as Ray tasks.

Every experiment here (``hrlctf reproduce``, ``hrlctf sweep``) is a list of independent runs, each described by
a picklable dict and executed by a module-level function, so the same list runs on any backend:

- ``local`` with ``workers = 1``: in this process, in order;
- ``local`` with ``workers > 1``: a :class:`concurrent.futures.ProcessPoolExecutor` (spawned processes, one
  torch thread each; on this 2-core machine two workers give 1.2-1.4x the throughput of one process);
- ``ray``: one Ray task per run on ``ray.init(address=...)`` (a local Ray instance when the address is empty).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["run_jobs"]


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def run_jobs(fn: Callable[[dict[str, Any]], Any], jobs: list[dict[str, Any]], *, backend: str = "local",
             workers: int = 1, address: str = "", log: Callable[[str], None] = print) -> list[Any]:
    """``[fn(job) for job in jobs]`` on ``backend``; a job's ``"out"`` (relative to its ``"root"``, when given)
    is logged as it finishes. A failing run raises here, in the caller."""
    def name(j: dict[str, Any]) -> str:
        out = Path(j.get("out", "?"))
        return str(out.relative_to(j["root"])) if "root" in j else str(out)

    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address=address or None, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(fn)
        return list(ray.get([remote.remote(j) for j in jobs]))
    if backend != "local":
        raise ValueError(f"backend = {backend!r} is not allowed; expected 'local' or 'ray'")
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        t0 = time.time()
        results: list[Any] = [None] * len(jobs)
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                 initializer=_one_thread) as pool:
            futures = {pool.submit(fn, j): k for k, j in enumerate(jobs)}
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()  # re-raises a worker's error here
                log(f"  {name(jobs[k])} (stage at {time.time() - t0:.0f} s)")
        return results
    results = []
    for j in jobs:
        t0 = time.time()
        results.append(fn(j))
        log(f"  {name(j)} ({time.time() - t0:.0f} s)")
    return results
