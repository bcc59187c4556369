"""The public end-of-step API: ``interact`` then ``finish_step`` is ``Engine.step`` without the moves."""

from __future__ import annotations

import numpy as np
import pytest

from hrlctf.game.config import RewardConfig
from hrlctf.game.engine import finish_step, interact
from hrlctf.game.state import BLUE, DRAW, StepResult

from ..conftest import place, scenario


def _both_ways(eng, state):
    """``Engine.step`` with every unit staying, and ``interact`` + ``finish_step`` on a copy of ``state``."""
    s2 = state.copy()
    r2 = eng.step(s2, np.zeros((s2.n_games, s2.layout.n_units), np.int8))
    mid, events = interact(state, eng.cfg.territory_bias)
    before, before_rewards = mid.copy(), events.team_reward.copy()
    s3, r3 = finish_step(mid, events, eng.cfg)
    for f in ("pos", "alive", "t", "done", "winner", "reason", "rng"):
        assert np.array_equal(getattr(s3, f), getattr(s2, f)), f
    for f in ("died", "killers", "captured_by", "terminated", "truncated", "team_reward", "agent_reward"):
        assert np.array_equal(getattr(r3, f), getattr(r2, f)), f
    for f in ("pos", "alive", "t", "done", "winner", "reason", "rng"):  # pure: its inputs are untouched
        assert np.array_equal(getattr(mid, f), getattr(before, f)), f
    assert np.array_equal(events.team_reward, before_rewards) and not events.terminated.any()
    return s3, r3


def test_capture_matches_engine_step():
    eng, s = scenario(1, 1)
    place(s, [(4, 8), (0, 0)])  # blue on red's flag
    s3, r3 = _both_ways(eng, s)
    assert r3.terminated[0] and not r3.truncated[0]
    assert (s3.winner[0], s3.reason[0], s3.t[0]) == (BLUE, 1, 1)
    assert r3.team_reward[0].tolist() == [1.0, -1.0]


def test_elimination_matches_engine_step_with_individual_rewards():
    rw = RewardConfig(individual_weight=0.5, death=-0.5)
    eng, s = scenario(1, 1, n_games=200, territory_bias=1.0, rewards=rw)
    place(s, [(2, 2), (2, 3)])  # the red intruder always dies at bias 1; blue sometimes too
    s3, r3 = _both_ways(eng, s)
    assert r3.terminated.all() and (s3.reason == 2).all()
    assert set(np.unique(s3.winner)) == {BLUE, DRAW}


def test_step_limit_truncation_matches_engine_step():
    eng, s = scenario(1, 1, max_steps=3)
    place(s, [(0, 0), (8, 8)])
    s.t[:] = 2
    s3, r3 = _both_ways(eng, s)
    assert r3.truncated[0] and not r3.terminated[0]
    assert (s3.winner[0], s3.reason[0], s3.t[0]) == (DRAW, 3, 3)
    assert r3.team_reward[0].tolist() == [eng.cfg.rewards.step] * 2


def test_without_the_clock_only_capture_and_elimination_end_the_game():
    eng, s = scenario(1, 1, max_steps=3)
    place(s, [(0, 0), (8, 8)])
    s.t[:] = 2
    mid, events = interact(s, eng.cfg.territory_bias)
    s3, r3 = finish_step(mid, events, eng.cfg, advance_clock=False)
    assert s3.t[0] == 2 and not s3.done[0] and not r3.truncated[0]
    place(s, [(4, 8), (0, 0)])
    mid, events = interact(s, eng.cfg.territory_bias)
    s3, r3 = finish_step(mid, events, eng.cfg, advance_clock=False)
    assert s3.t[0] == 2 and r3.terminated[0] and s3.winner[0] == BLUE


def test_bad_input_names_the_argument():
    eng, s = scenario(1, 1)
    _, res = interact(s, 1.0)
    with pytest.raises(TypeError, match="state must be a GameState"):
        finish_step(res, res, eng.cfg)
    with pytest.raises(TypeError, match="result must be a StepResult"):
        finish_step(s, s, eng.cfg)
    with pytest.raises(TypeError, match="cfg must be a GameConfig"):
        finish_step(s, res, {"max_steps": 3})
    with pytest.raises(TypeError, match="advance_clock must be True or False"):
        finish_step(s, res, eng.cfg, advance_clock="no")
    with pytest.raises(ValueError, match=r"result\.died has shape"):
        finish_step(s, StepResult.empty(1, 3), eng.cfg)
    bad = StepResult.empty(1, 2)
    bad.captured_by[0, 1] = 5
    with pytest.raises(ValueError, match=r"result\.captured_by"):
        finish_step(s, bad, eng.cfg)
    eng3, _ = scenario(2, 1)
    with pytest.raises(ValueError, match="cfg has units"):
        finish_step(s, res, eng3.cfg)
