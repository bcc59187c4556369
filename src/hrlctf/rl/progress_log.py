"""A training run's log: one row per iteration in ``progress.csv`` and, optionally, TensorBoard scalars in ``tb/``;
and the progress bar of the terminal."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

__all__ = ["ProgressLog", "ProgressBar"]


class ProgressLog:
    """The log of the run folder ``out`` (None: nothing is written) with the columns ``fields``; the first three
    (iteration, global step, episodes) are not plotted, the others are TensorBoard scalars when ``tensorboard``."""

    def __init__(self, out: Path | None, fields: tuple[str, ...], tensorboard: bool) -> None:
        self.out = out
        self.fields = fields
        self.tensorboard = tensorboard
        self._writer: Any = None

    @property
    def path(self) -> Path:
        """The ``progress.csv`` file."""
        assert self.out is not None
        return self.out / "progress.csv"

    def start(self) -> None:
        """Write a new ``progress.csv`` holding the header row."""
        with open(self.path, "w", newline="") as f:
            csv.writer(f).writerow(self.fields)

    def write(self, row: dict[str, float]) -> None:
        """Append ``row`` (a value per field; NaN scalars are not plotted)."""
        if self.out is None:
            return
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in self.fields])
        w = self._tb(int(row["global_step"]))
        if w is not None:
            for k in self.fields[3:]:
                v = row[k]
                if not (isinstance(v, float) and math.isnan(v)):
                    w.add_scalar(k, v, row["global_step"])

    def _tb(self, global_step: int) -> Any:
        if self._writer is None and self.out is not None and self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # a resumed run drops the events logged after its checkpoint
            self._writer = SummaryWriter(str(self.out / "tb"), purge_step=global_step or None)
        return self._writer

    def flush(self) -> None:
        """Flush the TensorBoard events written so far."""
        if self._writer is not None:
            self._writer.flush()

    def truncate(self, iteration: int) -> None:
        """Drop the rows of the iterations after ``iteration`` (a run that died between checkpoints; a torn last
        row too) by truncating the file, which is never rewritten; start the file if it is missing or empty.
        :class:`~hrlctf.rl.checkpoint.CheckpointError` (one line, naming the file) when its header is not this
        run's columns or a row before the cut is malformed."""
        if self.out is None:
            return
        if not self.path.exists() or self.path.stat().st_size == 0:
            self.start()
            return
        data = self.path.read_bytes()
        lines = data.splitlines(keepends=True)
        header = self._row(lines[0], 1)
        if tuple(header) != self.fields:
            extra = [f for f in header if f not in self.fields][:3]
            lacking = [f for f in self.fields if f not in header][:3]
            raise self._error(f"its header has {len(header)} columns, not this run's {len(self.fields)} (columns "
                              f"{extra or 'none'} are not this run's, {lacking or 'none'} are missing); it is another "
                              "run's log: move it away")
        offset = len(lines[0])
        for n, line in enumerate(lines[1:], start=2):
            if not line.endswith(b"\n") and n == len(lines):  # torn: the run died while writing it
                break
            row = self._row(line, n)
            if len(row) != len(self.fields) or not row[0].isdigit():
                raise self._error(f"line {n} is not a row of {len(self.fields)} columns starting with the "
                                  "iteration")
            if int(row[0]) > iteration:
                break
            offset += len(line)
        if offset < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(offset)

    def _row(self, line: bytes, n: int) -> list[str]:
        try:
            return next(csv.reader([line.decode("utf-8")]), [])
        except (UnicodeDecodeError, csv.Error):
            raise self._error(f"line {n} is not UTF-8 CSV") from None

    def _error(self, why: str) -> Exception:
        from .checkpoint import CheckpointError

        return CheckpointError(f"cannot resume: log {str(self.path)!r}: {why}")


class ProgressBar:
    """A rich progress bar over the run's ``total`` game steps, ``completed`` of them done; shows the speed and the
    win rate of the last logged row."""

    def __init__(self, total: int, completed: int) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("[bold]train"), BarColumn(),
                            TextColumn("{task.completed:,}/{task.total:,} steps"), TextColumn("{task.fields[info]}"),
                            TimeRemainingColumn())
        self.task = self.bar.add_task("train", total=total, completed=completed, info="")
        self.bar.start()

    def update(self, row: dict[str, float]) -> None:
        """Show the logged ``row``."""
        wr = row["win_rate"]
        self.bar.update(self.task, completed=row["global_step"],
                        info=f"{row['steps_per_s']:,.0f} steps/s  win {wr:.2f}" if wr == wr else "")

    def stop(self) -> None:
        """Close the bar."""
        self.bar.stop()
