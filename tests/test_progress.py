"""``hrlctf.progress``: the ETA and count format, the plain line log, and the rich display drawn when forced on."""

from __future__ import annotations

import re
from io import StringIO

import pytest
from rich.console import Console

from hrlctf.progress import GameBoard, ProgressOptions, RunBoard, eta_seconds, format_duration, use_rich


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_durations_and_eta() -> None:
    assert [format_duration(s) for s in (None, float("nan"), -1, 0, 44.6, 60, 185, 3599, 3600, 7440)] == \
        ["?", "?", "?", "0s", "45s", "1m00s", "3m05s", "59m59s", "1h00m", "2h04m"]
    assert eta_seconds(10.0, 0, 4) is None  # nothing done: unknown
    assert eta_seconds(10.0, 1, 4) == pytest.approx(30.0)
    assert eta_seconds(10.0, 2.5, 5) == pytest.approx(10.0)
    assert eta_seconds(10.0, 4, 4) == 0.0


def test_run_board_plain_lines_carry_counts_and_eta() -> None:
    clock, log = Clock(), []
    board = RunBoard("source policies", 3, log=log.append, options=ProgressOptions(mode="plain", every_s=30),
                     clock=clock)
    board.skip("source/ppo-r0")
    board.start("source/fixed-r0", total=1000, unit="steps")
    clock.t += 10
    board.update("source/fixed-r0", 0, 0.0, float("nan"))  # the header row alone
    clock.t += 10
    board.update("source/fixed-r0", 250, 1234.4, 0.4)  # within every_s of the last line: not logged
    clock.t += 30
    board.update("source/fixed-r0", 500, 1234.4, 0.4)
    clock.t += 50
    board.finish("source/fixed-r0")
    board.start("source/confidence-r0", total=1000)
    board.close()
    assert log == [
        "[1/3 runs] source/ppo-r0: skipped (finished) | ETA ?",
        "[1/3 runs] source/fixed-r0: started | ETA ?",
        "[1/3 runs] source/fixed-r0: 0/1,000 steps (0%), 0 steps/s, win ? | ETA ?",
        # half of one run of the two to run in 50 s: 150 s to go
        "[1/3 runs] source/fixed-r0: 500/1,000 steps (50%), 1,234 steps/s, win 0.40 | ETA 2m30s",
        "[2/3 runs] source/fixed-r0: finished in 1m40s, win 0.40 | ETA 1m40s",
        "[2/3 runs] source/confidence-r0: started | ETA 1m40s",
    ]


def test_a_resumed_run_counts_only_the_work_of_this_call() -> None:
    clock, log = Clock(), []
    board = RunBoard("adaptation", 1, log=log.append, options=ProgressOptions(mode="plain", every_s=0), clock=clock)
    board.start("adapt/ppo/weak/r0", total=100, unit="episodes", base=60)  # 60 done before this call
    assert board.eta() is None
    clock.t += 20
    board.update("adapt/ppo/weak/r0", 80)  # half of what was left, in 20 s
    assert board.eta() == pytest.approx(20.0)
    assert log[-1] == "[0/1 runs] adapt/ppo/weak/r0: 80/100 episodes (80%), win ? | ETA 20s"


def test_game_board_lines_per_opponent() -> None:
    clock, log = Clock(), []
    board = GameBoard(["random", "astar"], 200, log=log.append, options=ProgressOptions(mode="plain"), clock=clock)
    clock.t += 10
    board.update("random", 100, 60)
    clock.t += 10
    board.update("random", 200, 110)
    clock.t += 20
    board.update("astar", 100, 5)
    board.close()
    assert log == ["[0/2 opponents] random: 100/200 games, win 0.60 | ETA 30s",
                   "[1/2 opponents] random: 200/200 games, win 0.55 | ETA 20s",
                   "[1/2 opponents] astar: 100/200 games, win 0.05 | ETA 13s"]


def test_the_rich_display_draws_when_forced_on() -> None:
    buf = StringIO()
    options = ProgressOptions(mode="auto", console=Console(force_terminal=True, file=buf, width=120))
    assert use_rich(options, print) and use_rich(options, lambda s: None)
    log: list[str] = []
    board = RunBoard("sweep", 2, log=log.append, options=options)
    board.skip("lr=1e-4")
    board.start("lr=3e-3", total=4096)
    board.update("lr=3e-3", 2048, 900.0, 0.5)
    board.finish("lr=3e-3")
    board.close()
    games = GameBoard(["stay"], 4, log=log.append, options=options)
    games.update("stay", 4, 3)
    games.close()
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", buf.getvalue())
    assert log == []  # everything went to the console
    assert "lr=1e-4: skipped (finished)" in text and "lr=3e-3: finished in" in text
    assert "sweep" in text and "stay: 4/4 games, win 0.75" in text


def test_auto_mode_and_bad_options() -> None:
    assert not use_rich(ProgressOptions(), lambda s: None)  # a custom log gets plain lines
    assert not use_rich(ProgressOptions(console=Console(file=StringIO())), print)  # not a terminal
    assert use_rich(ProgressOptions(mode="rich"), lambda s: None)
    with pytest.raises(ValueError, match="progress mode = 'fancy' is not allowed; expected 'auto', 'rich' or 'plain'"):
        ProgressOptions(mode="fancy")
    with pytest.raises(ValueError, match="poll_s = 0"):
        ProgressOptions(poll_s=0)
