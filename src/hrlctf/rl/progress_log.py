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
        """Drop the rows of the iterations after ``iteration`` (a run that died between checkpoints), or start the
        file if it is missing."""
        if self.out is None:
            return
        if not self.path.exists():
            self.start()
            return
        with open(self.path, newline="") as f:
            rows = list(csv.reader(f))
        keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= iteration]
        with open(self.path, "w", newline="") as f:
            csv.writer(f).writerows(keep)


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
