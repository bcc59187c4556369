"""Progress of long jobs (``hrlctf reproduce``, ``sweep``, ``eval``): counts, an ETA and the work in progress.

Two displays show the same events: a rich live display (a bar for the job, one per run in progress) when
standard output is a terminal, and a plain log of one line per event otherwise, each line carrying the counts
and the ETA, e.g. ``[2/9 runs] source/ppo-r0: 40,960/600,000 steps (7%), 1,234 steps/s, win 0.42 | ETA 5m10s``.

- :class:`RunBoard`: the runs of one stage: started, progressed (steps or episodes, steps/s, win rate),
  finished, or ``skipped (finished)`` (a rerun finding the run done);
- :class:`GameBoard`: the games of an evaluation, per opponent.

This module is a leaf: it imports nothing from hrlctf (``rich`` only when its display is drawn).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ProgressOptions", "RunBoard", "GameBoard", "format_duration", "eta_seconds", "use_rich"]

Log = Callable[[str], None]


@dataclass(frozen=True)
class ProgressOptions:
    """How progress is shown: ``mode`` ``"auto"`` (rich on a terminal when logging to ``print``, plain lines
    otherwise), ``"rich"`` or ``"plain"``; ``console``, the rich Console to draw on (default: standard output);
    ``poll_s``, how often run folders are read; ``every_s``, the least time between two plain progress lines of
    one run or opponent (finishes always print)."""

    mode: str = "auto"
    console: Any = None
    poll_s: float = 2.0
    every_s: float = 30.0

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "rich", "plain"):
            raise ValueError(f"progress mode = {self.mode!r} is not allowed; expected 'auto', 'rich' or 'plain'")
        if not (self.poll_s > 0 and self.every_s >= 0):
            raise ValueError(f"poll_s = {self.poll_s}, every_s = {self.every_s} are not allowed; expected "
                             "poll_s > 0 and every_s >= 0")


def use_rich(options: ProgressOptions, log: Log) -> bool:
    """Whether ``options`` draw the rich display: forced, or ``auto`` with ``log`` being ``print`` and the
    console (standard output by default) a terminal."""
    if options.mode != "auto":
        return options.mode == "rich"
    if options.console is not None:
        return bool(options.console.is_terminal)
    return log is print and sys.stdout.isatty()


def format_duration(seconds: float | None) -> str:
    """``"?"`` (unknown), ``"45s"``, ``"3m05s"``, ``"2h04m"``."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def eta_seconds(elapsed: float, done: float, total: float) -> float | None:
    """Time left when ``done`` of ``total`` units took ``elapsed`` seconds (None while nothing is done)."""
    if total <= done:
        return 0.0
    if done <= 0 or elapsed <= 0:
        return None
    return elapsed * (total - done) / done


def _rate(x: float) -> str:
    return "?" if x != x else f"{x:.2f}"


class _Display:
    """The rich live display or the plain log: one bar (or line prefix) for the whole job, one per item."""

    def __init__(self, title: str, total: int, unit: str, options: ProgressOptions, log: Log) -> None:
        self.log, self.rich = log, use_rich(options, log)
        self._tasks: dict[str, Any] = {}
        if self.rich:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("{task.fields[info]}"), console=options.console or Console(),
                                refresh_per_second=4)
            self.main = self.bar.add_task(f"[bold]{title}", total=max(total, 1), info=unit)
            self.bar.start()

    def line(self, text: str) -> None:
        if self.rich:
            self.bar.console.print(text, markup=False, highlight=False)
        else:
            self.log(text)

    def job(self, done: int, info: str) -> None:
        if self.rich:
            self.bar.update(self.main, completed=done, info=info)

    def item(self, name: str, done: float, total: float | None, info: str) -> None:
        if not self.rich:
            return
        if name not in self._tasks:
            self._tasks[name] = self.bar.add_task(f"  {name}", total=total, info="")
        self.bar.update(self._tasks[name], completed=done, total=total, info=info)

    def drop(self, name: str) -> None:
        if self.rich and name in self._tasks:
            self.bar.remove_task(self._tasks.pop(name))

    def close(self) -> None:
        if self.rich:
            self.bar.stop()


@dataclass
class _Run:
    total: float | None
    unit: str
    done: float = 0.0
    base: float = 0.0  # done before this call (a resumed run's earlier work)
    speed: float = float("nan")
    win: float = float("nan")
    logged: float = -math.inf
    started: float = field(default_factory=time.monotonic)


class RunBoard:
    """Progress of ``total`` independent runs (one stage of an experiment): thread-safe, so a watcher thread
    may report run progress while the caller reports finishes."""

    def __init__(self, title: str, total: int, *, log: Log = print, options: ProgressOptions | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.title, self.total, self.options = title, total, options or ProgressOptions()
        self.clock = clock
        self.finished = self.skipped = 0
        self.t0 = clock()
        self.runs: dict[str, _Run] = {}
        self._lock = threading.RLock()
        self._view = _Display(title, total, "runs", self.options, log)
        self._refresh()

    # ------------------------------------------------------------------ the counts and the ETA
    def eta(self) -> float | None:
        """Seconds left for the runs not finished, from the work done by this call (finished runs and the
        in-progress runs' fractions; skipped runs count as none)."""
        with self._lock:
            todo = self.total - self.skipped
            part = sum(min(1.0, max(0.0, (r.done - r.base) / max(r.total - r.base, 1e-9)))
                       for r in self.runs.values() if r.total)
            return eta_seconds(self.clock() - self.t0, self.finished + part, todo)

    def counts(self) -> str:
        """``"[done/total runs]"`` (done includes skipped)."""
        return f"[{self.finished + self.skipped}/{self.total} runs]"

    def _suffix(self) -> str:
        return f" | ETA {format_duration(self.eta())}"

    def _refresh(self) -> None:
        n = self.finished + self.skipped
        self._view.job(n, f"{self.skipped} skipped  elapsed {format_duration(self.clock() - self.t0)}  "
                          f"ETA {format_duration(self.eta())}")

    # ------------------------------------------------------------------ events
    def start(self, name: str, total: float | None = None, unit: str = "steps", base: float = 0.0) -> None:
        """Run ``name`` (of ``total`` ``unit``, when known; ``base`` of them done before, by a run being
        resumed) has started."""
        with self._lock:
            self.runs[name] = _Run(total, unit, done=base, base=base, started=self.clock())
            self._view.line(f"{self.counts()} {name}: started{self._suffix()}")
            self._view.item(name, 0, total, "")
            self._refresh()

    def update(self, name: str, done: float, speed: float = float("nan"), win: float = float("nan")) -> None:
        """Run ``name`` has done ``done`` of its units at ``speed`` steps/s with win rate ``win``."""
        with self._lock:
            r = self.runs.get(name)
            if r is None:
                return
            r.done, r.speed, r.win = done, speed, win
            info = f"{speed:,.0f} steps/s  win {_rate(win)}" if speed == speed else f"win {_rate(win)}"
            self._view.item(name, done, r.total, info)
            now = self.clock()
            if not self._view.rich and now - r.logged >= self.options.every_s:
                r.logged = now
                of = f"/{r.total:,.0f} {r.unit} ({done / r.total:.0%})" if r.total else f" {r.unit}"
                speed_txt = f", {speed:,.0f} steps/s" if speed == speed else ""
                self._view.line(f"{self.counts()} {name}: {done:,.0f}{of}{speed_txt}, win {_rate(win)}"
                                f"{self._suffix()}")
            self._refresh()

    def finish(self, name: str) -> None:
        """Run ``name`` has finished."""
        with self._lock:
            r = self.runs.pop(name, None)
            took = self.clock() - r.started if r is not None else 0.0
            self.finished += 1
            win = f", win {_rate(r.win)}" if r is not None and r.win == r.win else ""
            self._view.drop(name)
            self._view.line(f"{self.counts()} {name}: finished in {format_duration(took)}{win}{self._suffix()}")
            self._refresh()

    def skip(self, name: str) -> None:
        """Run ``name`` had finished before (a rerun): nothing to do."""
        with self._lock:
            self.skipped += 1
            self._view.line(f"{self.counts()} {name}: skipped (finished){self._suffix()}")
            self._refresh()

    def close(self) -> None:
        """Stop the display."""
        self._view.close()


class GameBoard:
    """Progress of an evaluation: ``games`` games against each of ``opponents``, reported per batch of games
    (a plain line each)."""

    def __init__(self, opponents: list[str], games: int, *, log: Log = print, options: ProgressOptions | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.opponents, self.games, self.clock = list(opponents), games, clock
        self.options = options or ProgressOptions()
        self.done: dict[str, int] = dict.fromkeys(self.opponents, 0)
        self.t0 = clock()
        self._view = _Display("eval", len(self.opponents), "opponents", self.options, log)

    def eta(self) -> float | None:
        """Seconds left for the games not played, at the pace so far."""
        return eta_seconds(self.clock() - self.t0, sum(self.done.values()), self.games * len(self.opponents))

    def update(self, opponent: str, done: int, wins: int) -> None:
        """``done`` games against ``opponent`` are played, ``wins`` of them won."""
        self.done[opponent] = done
        finished = sum(d >= self.games for d in self.done.values())
        eta = format_duration(self.eta())
        win = wins / done if done else float("nan")
        self._view.job(finished, f"ETA {eta}")
        self._view.item(opponent, done, self.games, f"win {_rate(win)}")
        self._view.line(f"[{finished}/{len(self.opponents)} opponents] {opponent}: {done}/{self.games} games, "
                            f"win {_rate(win)} | ETA {eta}")
        if done >= self.games:
            self._view.drop(opponent)

    def close(self) -> None:
        """Stop the display."""
        self._view.close()
