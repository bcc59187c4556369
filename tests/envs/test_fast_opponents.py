"""Faster opponents take two decisions per step (issue 20 item 4): heuristics, learned players, every face."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hrlctf.envs.gym_env import CTFEnv
from hrlctf.envs.match import play_match
from hrlctf.envs.opponents import make_opponent
from hrlctf.envs.parallel import CTFParallelEnv
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import ConfigError, MapConfig, TeamConfig, UnitStats, preset

FAST = UnitStats(decisions=2)


def _raid_game(n_maps: int):
    """The thesis game on 12x12 maps: four fast red A* raiders, blue one UAV (no ground unit can stop them)."""
    return preset("thesis").replace(map=MapConfig(height=12, width=12, bank_size=n_maps), max_steps=200,
                                    blue=TeamConfig(n_ground=0, n_air=1), red=TeamConfig(n_ground=4, ground=FAST))


def _first_episodes(env: CTFVectorEnv, actions: np.ndarray):
    """(winner, reason, length) of every game's first episode, stepping ``actions`` until each has ended once."""
    n = env.num_envs
    winner, reason, length = np.full(n, -1), np.zeros(n, np.int64), np.zeros(n, np.int64)
    steps = 0
    while (winner < 0).any():
        _, _, te, tr, info = env.step(actions)
        steps += 1
        new = (te | tr) & (winner < 0)
        winner[new], reason[new], length[new] = info["winner"][new], info["reason"][new], info["episode_length"][new]
    return winner, reason, length, steps


def test_fast_astar_raiders_reach_the_flag_on_every_12x12_map():
    # every map of a 300-map bank (bank_seed 0): with the straight two-cell run (speed 2) the raiders are still
    # looping at the 200-step limit on maps 62 and 271 (0.7 %; 4 of 1,000 maps), with two decisions never
    cfg = _raid_game(300)
    env = CTFVectorEnv(cfg, num_envs=300, team="blue", opponent="astar", seed=0)
    env.reset(seed=0, options={"map_ids": np.arange(300)})
    winner, reason, length, steps = _first_episodes(env, np.zeros((300, 1), np.int64))
    assert (winner == 1).all() and (reason == 1).all(), np.flatnonzero((winner != 1) | (reason != 1))
    # the clock counts one step per env step: the longest first episode took exactly the env steps it took
    assert length.max() == steps
    # two decisions per step halve the way (an A* raider takes the shortest path): the normal raiders take
    # more steps on the same maps
    slow = CTFVectorEnv(cfg.replace(red=TeamConfig(n_ground=4)), num_envs=300, team="blue", opponent="astar",
                        seed=0)
    slow.reset(seed=0, options={"map_ids": np.arange(300)})
    _, slow_reason, slow_length, _ = _first_episodes(slow, np.zeros((300, 1), np.int64))
    assert (slow_reason == 1).all() and slow_length.mean() > 1.5 * length.mean()


@pytest.mark.parametrize("name", ["astar", "raid", "patrol", "roomba", "random", "defend"])
def test_every_heuristic_is_asked_again_in_the_second_decision(name):
    cfg = preset("thesis").replace(red=TeamConfig(n_ground=4, ground=FAST))
    env = CTFVectorEnv(cfg, num_envs=4, team="blue", opponent=name, seed=3)
    calls = []
    act = env.opponent.act

    def spy(state):
        calls.append((int(state.t[0]), state.pos.copy()))
        return act(state)

    env.opponent.act = spy
    env.reset(seed=3)
    for _ in range(6):
        env.step(np.zeros((4, 4), np.int64))
    assert [t for t, _ in calls] == [t for t in range(6) for _ in range(2)]  # twice per step, one clock
    assert int(env.state.t.max()) == 6
    moved = [not np.array_equal(calls[2 * k][1], calls[2 * k + 1][1]) for k in range(6)]
    if name != "defend":  # the second decision sees the state after the first (here: someone moved)
        assert any(moved)


class _Counting:
    """A player that counts its calls and the clock it saw (wrapping another one)."""

    def __init__(self, inner):
        self.inner, self.clocks = inner, []

    def seed(self, seeds):
        self.inner.seed(seeds)

    def reset(self, state, mask=None):
        self.inner.reset(state, mask)

    def act(self, state):
        self.clocks.append(int(state.t[0]))
        return self.inner.act(state)


def test_a_learned_opponent_is_asked_twice_per_step_on_the_new_state():
    torch = pytest.importorskip("torch")
    from hrlctf.rl.config import train_preset
    from hrlctf.rl.networks import build_network
    from hrlctf.rl.policy import PolicyPlayer

    tcfg = train_preset("tiny")
    game = tcfg.game.replace(red=replace(tcfg.game.red, ground=FAST), max_steps=12)
    tcfg = replace(tcfg, game=game)
    torch.manual_seed(0)
    from hrlctf.game.engine import Engine
    from hrlctf.game.observe import Observer

    st = Engine(game).new_state(1, seeds=0)
    shape = Observer.for_game(st, 1, game).shape
    net = build_network(tcfg.net, (shape[1] * tcfg.frame_stack, *shape[2:]), 5)  # random weights
    red = _Counting(PolicyPlayer(net, tcfg, game, 1))
    blue = _Counting(make_opponent("stay", game, 0))
    res = play_match(game, blue, red, seed=1, render=False)
    assert blue.clocks == list(range(res.steps))  # the one-decision side: once per step
    # the fast learned side: twice per step (the last step's second decision is skipped if its first ended it)
    assert red.clocks[: 2 * (res.steps - 1)] == [t for t in range(res.steps - 1) for _ in range(2)]
    assert red.clocks[2 * (res.steps - 1):] in ([res.steps - 1], [res.steps - 1] * 2)


def test_faces_that_ask_an_agent_once_per_step_refuse_a_fast_team():
    fast_red = preset("thesis").replace(red=TeamConfig(n_ground=4, ground=FAST))
    with pytest.raises(ConfigError, match=r"red\.ground\.decisions = 2 is not allowed for the controlled team 'red'"):
        CTFVectorEnv(fast_red, num_envs=2, team="red")
    with pytest.raises(ConfigError, match=r"red\.ground\.decisions = 2 is not allowed for CTFParallelEnv"):
        CTFParallelEnv(fast_red)
    with pytest.raises(ConfigError, match=r"red\.ground\.decisions = 2 > 1 needs a step that asks"):
        CTFEnv(fast_red)  # the single-game env binds one-decision kernel arguments
    CTFVectorEnv(fast_red, num_envs=2, team="blue")  # a fast opponent is fine
