"""``hrlctf eval`` off a terminal: a line per batch of games with the opponents done, the win rate and an ETA."""

from __future__ import annotations

import re

import pytest

pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402


def test_eval_prints_games_done_per_opponent(tmp_path, capsys):
    assert main(["eval", "ppo", "--opponents", "stay,random", "--games", "3", "--out", str(tmp_path / "ev")]) == 0
    lines = capsys.readouterr().out.splitlines()
    progress = [line for line in lines if line.startswith("[")]
    assert len(progress) == 2, lines
    assert re.fullmatch(r"\[1/2 opponents\] stay: 3/3 games, win (\d\.\d\d) \| ETA (\d+s|\d+m\d\ds)", progress[0])
    assert re.fullmatch(r"\[2/2 opponents\] random: 3/3 games, win (\d\.\d\d) \| ETA 0s", progress[1])
    assert lines.index(progress[-1]) < next(i for i, line in enumerate(lines) if line.startswith("## "))
    assert (tmp_path / "ev" / "eval.json").exists()


def test_eval_of_a_shipped_policy_is_titled_by_its_name(tmp_path, capsys):
    assert main(["eval", "ppo", "--opponents", "stay", "--games", "1", "--out", str(tmp_path / "ev")]) == 0
    title = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("## "))
    assert title.startswith("## ppo vs heuristics (1 games each"), title
    assert "ppo vs heuristics" in (tmp_path / "ev" / "eval.md").read_text()
