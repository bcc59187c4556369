"""Progress of ``run_jobs`` on each local backend: runs polled through their ``progress.csv``, finishes with
counts and an ETA, ``skipped (finished)`` on a rerun, and the rich display when forced on."""

from __future__ import annotations

import json
import re
import time
from io import StringIO
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from hrlctf.experiments.jobs import last_row, run_jobs
from hrlctf.progress import ProgressOptions

FAST = ProgressOptions(mode="plain", poll_s=0.02, every_s=0)


def logging_job(job: dict[str, Any]) -> int:
    """A run that writes a trainer-like ``progress.csv`` row by row, then ``done.json``; a rerun reads it back."""
    out = Path(job["out"])
    done = out / "done.json"
    if done.exists():
        return json.loads(done.read_text())["steps"]
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "progress.csv", "w") as f:
        f.write("iteration,global_step,episodes,win_rate,steps_per_s\n")
    for it in range(1, 5):
        time.sleep(0.15)
        with open(out / "progress.csv", "a") as f:
            f.write(f"{it},{it * 256},{it * 2},{0.25 * it},1000.0\n")
    done.write_text(json.dumps({"steps": 1024}))
    return 1024


def make_jobs(root: Path, n: int) -> list[dict[str, Any]]:
    return [{"root": str(root), "out": str(root / f"run{k}"), "total": 1024, "unit": "steps"} for k in range(n)]


@pytest.mark.parametrize("workers", [1, 2])
def test_runs_report_their_steps_and_finish_with_counts(tmp_path: Path, workers: int) -> None:
    log: list[str] = []
    assert run_jobs(logging_job, make_jobs(tmp_path, 2), workers=workers, log=log.append, options=FAST) == [1024] * 2
    steps = [line for line in log if " steps (" in line]
    assert steps, log  # the parent saw the runs' rows while they ran
    for line in steps:
        m = re.fullmatch(r"\[[01]/2 runs\] (run[01]): ([\d,]+)/1,024 steps \((\d+)%\), 1,000 steps/s, win (\S+) \| "
                         r"ETA (\S+)", line)
        assert m, line
        assert m.group(4) in ("0.25", "0.50", "0.75", "1.00")
    done = [line for line in log if ": finished in " in line]
    assert sorted(re.sub(r"^\[\d/2 runs\] ", "", line).split(":")[0] for line in done) == ["run0", "run1"]
    assert [line.split()[0] for line in done] == ["[1/2", "[2/2"]
    assert done[-1].endswith("| ETA 0s") and "win 1.00" in done[-1]
    assert sorted(line.split()[2].rstrip(":") for line in log if line.endswith("started | ETA ?")
                  or ": started |" in line) == ["run0", "run1"]
    # a rerun finds both finished: no run starts, each says so, the results are read back
    again: list[str] = []
    assert run_jobs(logging_job, make_jobs(tmp_path, 2), workers=workers, log=again.append, options=FAST) == [1024] * 2
    assert again == ["[1/2 runs] run0: skipped (finished) | ETA ?", "[2/2 runs] run1: skipped (finished) | ETA 0s"]


def test_rich_display_of_runs_when_forced_on(tmp_path: Path) -> None:
    buf = StringIO()
    opts = ProgressOptions(console=Console(force_terminal=True, file=buf, width=120), poll_s=0.02)
    log: list[str] = []
    assert run_jobs(logging_job, make_jobs(tmp_path, 2), log=log.append, title="stage x", options=opts) == [1024] * 2
    assert run_jobs(logging_job, make_jobs(tmp_path, 2), log=log.append, title="stage x", options=opts) == [1024] * 2
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", buf.getvalue())
    assert log == []
    assert "stage x" in text and "run0: finished in" in text and "run1: skipped (finished)" in text


def test_last_row_reads_only_complete_rows(tmp_path: Path) -> None:
    p = tmp_path / "progress.csv"
    assert last_row(p) is None
    p.write_text("iteration,global_step\n")
    assert last_row(p) is None
    p.write_text("iteration,global_step\n1,256\n2,5")  # the second row is being written
    assert last_row(p) == {"iteration": "1", "global_step": "256"}
    p.write_text("iteration,global_step\n" + "".join(f"{i},{i * 256}\n" for i in range(1, 20_000)))
    assert last_row(p) == {"iteration": "19999", "global_step": str(19999 * 256)}


def test_ray_tasks_report_progress_and_finishes(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        log: list[str] = []
        assert run_jobs(logging_job, make_jobs(tmp_path, 2), backend="ray", log=log.append, options=FAST) == [1024] * 2
        again: list[str] = []
        run_jobs(logging_job, make_jobs(tmp_path, 2), backend="ray", log=again.append, options=FAST)
    finally:
        ray.shutdown()
    assert any(re.search(r"run[01]: [\d,]+/1,024 steps \(\d+%\), 1,000 steps/s", line) for line in log), log
    done = [line for line in log if ": finished in " in line]
    assert [line.split()[0] for line in done] == ["[1/2", "[2/2"] and done[-1].endswith("| ETA 0s")
    assert again == ["[1/2 runs] run0: skipped (finished) | ETA ?", "[2/2 runs] run1: skipped (finished) | ETA 0s"]
