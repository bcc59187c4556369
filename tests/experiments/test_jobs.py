"""Tests of ``hrlctf.experiments.jobs.run_jobs``: in this process and in worker processes (no Ray)."""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hrlctf.experiments.jobs import run_jobs


def seeded_job(job: dict[str, Any]) -> dict[str, Any]:
    """A deterministic run: draws from its own seed; says where it ran and with how many torch threads."""
    rng = np.random.default_rng(job["seed"])
    torch = sys.modules.get("torch")
    return {"out": job["out"], "draws": rng.random(4).tolist(), "total": int(rng.integers(0, 10**9)),
            "pid": os.getpid(), "threads": torch.get_num_threads() if torch is not None else None}


def failing_job(job: dict[str, Any]) -> int:
    """Fails for the job marked ``fail``, naming it; returns its seed otherwise."""
    if job.get("fail"):
        raise ValueError(f"run {job['out']} failed: lr = -1 is not allowed")
    return int(job["seed"])


def make_jobs(root: Path, n: int) -> list[dict[str, Any]]:
    return [{"root": str(root), "out": str(root / "runs" / f"seed{s}"), "seed": s} for s in range(n)]


def finished(log: list[str]) -> list[str]:
    """The runs that the plain log's lines ``[k/n runs] NAME: finished in ... | ETA ...`` name, in order."""
    return [m.group(1) for line in log if (m := re.fullmatch(r"\[\d+/\d+ runs\] (.+): finished in .+", line))]


def strip(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in ("pid", "threads")} for r in results]


def test_workers_give_the_same_results_as_one_process(tmp_path: Path) -> None:
    jobs = make_jobs(tmp_path, 5)
    log1: list[str] = []
    inline = run_jobs(seeded_job, jobs, log=log1.append)
    assert [r["out"] for r in inline] == [j["out"] for j in jobs]  # in the jobs' order
    assert all(r["pid"] == os.getpid() for r in inline)
    assert strip(inline) == strip(run_jobs(seeded_job, jobs, log=lambda s: None))  # deterministic
    assert len({r["total"] for r in inline}) == len(jobs)  # each job drew from its own seed
    log2: list[str] = []
    pooled = run_jobs(seeded_job, jobs, workers=2, log=log2.append)
    assert strip(pooled) == strip(inline)  # same values, same order, whatever order they finished in
    pids = {r["pid"] for r in pooled}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2  # ran in at most two worker processes
    assert all(r["threads"] == 1 for r in pooled)  # one torch thread per worker
    for log in (log1, log2):  # every finished run is logged once, by its folder relative to its root
        assert sorted(finished(log)) == sorted(str(Path("runs") / f"seed{s}") for s in range(5))
        assert [line.split()[0] for line in log if ": finished in " in line] == [f"[{k}/5" for k in range(1, 6)]


def test_one_job_or_one_worker_runs_here(tmp_path: Path) -> None:
    [only] = run_jobs(seeded_job, make_jobs(tmp_path, 1), workers=4, log=lambda s: None)
    assert only["pid"] == os.getpid()
    assert run_jobs(seeded_job, [], workers=2, log=lambda s: None) == []


def test_log_names_the_runs() -> None:
    log: list[str] = []
    jobs = [{"out": "/r/a/b", "root": "/r", "seed": 0}, {"out": "plain/out", "seed": 1}, {"seed": 2}]
    assert run_jobs(failing_job, jobs, log=log.append) == [0, 1, 2]
    assert finished(log) == ["a/b", "plain/out", "?"]
    done = [line for line in log if ": finished in " in line]  # each with the count and the ETA
    assert [line.split()[0] for line in done] == ["[1/3", "[2/3", "[3/3"]
    assert all(re.search(r": finished in \d+s \| ETA (\d+s|\?)$", line) for line in done)


def test_an_error_in_process_names_the_job_and_stops(tmp_path: Path) -> None:
    jobs = make_jobs(tmp_path, 4)
    jobs[1]["fail"] = True
    log: list[str] = []
    with pytest.raises(ValueError, match=r"run .*seed1 failed: lr = -1 is not allowed"):
        run_jobs(failing_job, jobs, log=log.append)
    assert finished(log) == [str(Path("runs") / "seed0")]  # later jobs never ran
    assert not any("seed2" in line or "seed3" in line for line in log)


def test_an_error_in_a_worker_surfaces_in_the_caller(tmp_path: Path) -> None:
    jobs = make_jobs(tmp_path, 3)
    jobs[2]["fail"] = True
    with pytest.raises(ValueError, match=r"run .*seed2 failed: lr = -1 is not allowed"):
        run_jobs(failing_job, jobs, workers=2, log=lambda s: None)


def test_unknown_backend_is_refused_before_any_run() -> None:
    ran: list[str] = []
    with pytest.raises(ValueError, match="backend = 'threads' is not allowed; expected 'local' or 'ray'"):
        run_jobs(failing_job, [{"seed": 0}], backend="threads", log=ran.append)
    assert ran == []
