"""Units that take several decisions per step (``UnitStats.decisions``, issue 20 item 4): the engine's phases."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from hrlctf.game.config import ConfigError, MapConfig, TeamConfig, UnitStats, preset
from hrlctf.game.engine import Engine, state_from_positions

UP, RIGHT, STAY = 1, 2, 0


def _open_game(red: UnitStats, n_red: int = 1):
    """A 9x9 open map, blue flag bottom-left, red flag top-right, one blue unit in the top-left corner (out of
    everyone's range), ``n_red`` red units in the middle."""
    cfg = preset("thesis").replace(map=MapConfig(height=9, width=9, bank_size=4), max_steps=5,
                                   blue=TeamConfig(n_ground=1), red=TeamConfig(n_ground=n_red, ground=red))
    terr = np.zeros((9, 9), np.int8)
    terr[:, 5:] = 1
    flags = np.array([[8, 0], [0, 8]])
    pos = [[0, 0]] + [[4, 4 + k] for k in range(n_red)]
    return cfg, state_from_positions(cfg, np.zeros((9, 9), np.uint8), terr, flags, np.array(pos))


def _step(cfg, state, first, second):
    """One step: red's units play ``first``, then (asked again) ``second``; the phases' states are recorded."""
    eng = Engine(cfg, parallel=False)
    seen = []

    def redecide(st, phase):
        seen.append((phase, st.pos[0].copy(), int(st.t[0])))
        a = np.zeros((st.n_games, st.layout.n_units), np.int8)
        a[:, 1:] = second
        return a

    a = np.zeros((1, state.layout.n_units), np.int8)
    a[:, 1:] = first
    res = eng.step(state, a, redecide=redecide)
    return res, seen


def test_a_fast_unit_turns_within_one_step_after_seeing_its_first_move():
    cfg, s = _open_game(UnitStats(decisions=2))
    res, seen = _step(cfg, s, UP, RIGHT)
    assert [p for p, _, _ in seen] == [1]  # asked once more, in phase 1
    assert seen[0][1][1].tolist() == [3, 4]  # ... on the state after its first move (one cell up)
    assert s.pos[0, 1].tolist() == [3, 5]  # then one cell right: a turn inside one step
    assert int(s.t[0]) == 1 and not res.terminated[0]


def test_a_fast_unit_can_stop_after_one_move_and_slow_units_do_not_move_twice():
    cfg, s = _open_game(UnitStats(decisions=2))
    _step(cfg, s, UP, STAY)
    assert s.pos[0, 1].tolist() == [3, 4]  # one move, then a stop: not a straight two-cell run
    # blue (one decision) moved once although the second phase's actions say "up" for every unit
    cfg, s = _open_game(UnitStats(decisions=2))
    eng = Engine(cfg, parallel=False)
    down = 3
    eng.step(s, np.array([[down, UP]], np.int8), redecide=lambda st, p: np.array([[down, UP]], np.int8))
    assert s.pos[0].tolist() == [[1, 0], [2, 4]]


def test_the_clock_and_the_step_limit_count_game_steps_not_decisions():
    cfg, s = _open_game(UnitStats(decisions=3))
    eng = Engine(cfg, parallel=False)
    assert eng.n_phases == 3 and eng.phase_teams(1) == (1,) and eng.phase_teams(0) == (0, 1)
    clocks = []
    for _ in range(5):
        res = eng.step(s, np.zeros((1, 2), np.int8),
                       redecide=lambda st, p: (clocks.append(int(st.t[0])), np.zeros((1, 2), np.int8))[1])
    assert int(s.t[0]) == 5 and res.truncated[0] and s.done[0]  # max_steps = 5 game steps
    assert clocks == [t for t in range(5) for _ in range(2)]  # phases 1 and 2 of step t see clock t


def test_a_capture_in_the_first_phase_ends_the_step_with_its_clock():
    cfg, s = _open_game(UnitStats(decisions=2))
    s.pos[0, 1] = (7, 0)  # red unit right above blue's flag at (8, 0)
    eng = Engine(cfg, parallel=False)
    asked = []
    res = eng.step(s, np.array([[0, 3]], np.int8), redecide=lambda st, p: asked.append(p) or np.zeros((1, 2), np.int8))
    assert res.terminated[0] and s.winner[0] == 1 and int(s.t[0]) == 1 and asked == []
    w = cfg.rewards
    assert res.team_reward[0, 1] == pytest.approx(w.capture + w.step)  # the step reward is paid once


def test_rewards_of_both_phases_add_up_and_the_step_reward_is_paid_once():
    cfg, s = _open_game(UnitStats(decisions=2))
    s.pos[0, 1] = (6, 0)  # two cells above blue's flag at (8, 0): the capture comes in the second decision
    eng = Engine(cfg, parallel=False)
    res = eng.step(s, np.array([[0, 3]], np.int8), redecide=lambda st, p: np.array([[0, 3]], np.int8))
    assert res.terminated[0] and s.winner[0] == 1 and int(s.t[0]) == 1
    assert res.captured_by[0].tolist() == [1, -1]
    w = cfg.rewards
    assert res.team_reward[0, 1] == pytest.approx(w.capture + w.step)
    assert res.team_reward[0, 0] == pytest.approx(w.flag_lost + w.step)


def test_decisions_is_validated_and_a_one_decision_caller_refuses_a_fast_team():
    for bad in (0, 5):
        with pytest.raises(ConfigError, match=r"red\.ground\.decisions = .* expected an integer in 1\.\.4"):
            preset("thesis").replace(red=TeamConfig(ground=UnitStats(decisions=bad)))
    cfg, s = _open_game(UnitStats(decisions=2))
    eng = Engine(cfg, parallel=False)
    with pytest.raises(ValueError, match=r"red\.ground\.decisions = 2 > 1: Engine\.step needs redecide="):
        eng.step(s, np.zeros((1, 2), np.int8))
    with pytest.raises(ConfigError, match=r"red\.ground\.decisions = 2 > 1"):
        eng.step_args(s, np.zeros((1, 2), np.int8), None)


def _trajectory_digest(cfg, n=16, steps=80):
    """SHA-256 of every array a seeded batch of ``n`` games produces over ``steps`` steps of seeded random
    actions (finished games are reset)."""
    eng = Engine(cfg, parallel=False)
    s = eng.new_state(n, seeds=12345)
    rng = np.random.default_rng(7)
    h = hashlib.sha256()
    for _ in range(steps):
        res = eng.step(s, rng.integers(0, 5, (n, s.layout.n_units)).astype(np.int8))
        for a in (s.pos, s.alive, s.t, s.done, s.winner, s.reason, res.team_reward, res.agent_reward, res.died,
                  res.killers, res.captured_by, res.terminated, res.truncated):
            h.update(np.ascontiguousarray(a).tobytes())
        if s.done.any():
            eng.reset(s, s.done.copy())
    return h.hexdigest()


#: ``_trajectory_digest`` of the thesis game (strength bias 0, 20x20 maps, bank_size 64) computed with the engine
#: before decision phases existed (commit a532840): one decision per step must stay bit-for-bit what it was.
_BEFORE = "5be69c5446f8434d027b830e16ab22baba1f37cebb8bb910e033ddb4c9face54"


def test_one_decision_per_step_is_bit_for_bit_the_engine_before_phases():
    cfg = preset("thesis").replace(map=MapConfig(bank_size=64))
    assert cfg.blue.strength_bias == 0.0 == cfg.red.strength_bias
    explicit = cfg.replace(red=TeamConfig(n_ground=4, ground=UnitStats(decisions=1)))
    assert _trajectory_digest(cfg) == _BEFORE
    assert _trajectory_digest(explicit) == _BEFORE
