"""The native batched env: spaces, autoreset, seeding, adaptation knobs, fairness of the map bank."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hrlctf.envs.opponents import make_opponent
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import ConfigError, MapConfig, preset
from hrlctf.game.engine import Engine

SMALL = ["map.bank_size=32"]


def make(n=4, **kw) -> CTFVectorEnv:
    kw.setdefault("overrides", SMALL)
    return CTFVectorEnv(kw.pop("config", "thesis"), num_envs=n, **kw)


def test_spaces_match_what_is_returned():
    for cfg, ov in (("thesis", SMALL), ("scouts", SMALL), ("thesis", SMALL + ['obs.mode="agent"'])):
        env = CTFVectorEnv(cfg, num_envs=3, overrides=ov, opponent="random")
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert obs.shape == (3, *env.single_observation_space.shape) and obs.dtype == np.uint8
        acts = env.action_space.sample()
        obs, rew, term, trunc, info = env.step(acts)
        assert env.observation_space.contains(obs)
        assert rew.shape == (3, env.n_agents) and rew.dtype == np.float32
        assert term.shape == trunc.shape == (3,)


def test_autoreset_reports_final_observation_and_outcome():
    env = make(8, opponent="astar", overrides=SMALL + ["max_steps=30"])
    env.reset(seed=1)
    seen_end = 0
    for _ in range(70):
        obs, rew, term, trunc, info = env.step(np.zeros((8, 4), np.int8))
        done = term | trunc
        assert np.array_equal(np.flatnonzero(done), info["final_idx"])
        if done.any():
            seen_end += int(done.sum())
            assert info["final_obs"].shape == (int(done.sum()), *env.single_observation_space.shape)
            assert (info["winner"][done] >= 0).all() and (info["winner"][~done] == -1).all()
            assert (info["episode_length"][done] <= 30).all()
            # the returned obs of a finished game is the first of its next episode
            assert (env.state.t[done] == 0).all()
    assert seen_end >= 8


def test_seeded_runs_repeat_and_do_not_depend_on_batch():
    def run(n, seed, slot, steps=60):
        env = make(n, opponent=["random", "patrol", "astar"])
        env.reset(seed=seed)
        rng, other = np.random.default_rng(7), np.random.default_rng(n)
        traj = []
        for _ in range(steps):
            a = other.integers(0, 5, (n, 4))
            a[slot] = rng.integers(0, 5, 4)
            obs, rew, term, trunc, info = env.step(a)
            traj.append((obs[slot].copy(), rew[slot].copy(), bool(term[slot]), bool(trunc[slot])))
        return traj

    env = make(16, opponent=["random", "stay"], overrides=SMALL + ["max_steps=3"])
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(np.zeros((16, 4), np.int8))
    assert set(info["final_opponent"]) <= {"random", "stay"} and len(info["final_opponent"]) == 16

    a = run(1, 103, 0)
    b = run(5, 100, 3)  # game 3 of a batch seeded 100 has seed 103
    c = run(1, 103, 0)
    for x, y, z in zip(a, b, c, strict=True):
        assert np.array_equal(x[0], z[0]) and np.array_equal(x[1], z[1])
        assert x[2:] == y[2:] and np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])


def test_adaptation_knobs_now_and_at_reset():
    env = make(4, opponent="stay")
    env.reset(seed=0)
    red = env.layout.team_units(1)
    env.adapt("red", speed=2, strength_bias=1.0)
    assert (env.state.speed[:, red] == 2).all()
    assert np.allclose(env.state.strength[:, red], 2.0)
    *_, info = env.step(np.zeros((4, 4), np.int8))
    (change,) = info["adaptations"]
    assert change["team"] == "red" and change["speed"] == 2 and change["when"] == "now"
    *_, info = env.step(np.zeros((4, 4), np.int8))
    assert "adaptations" not in info, "a change is reported once"
    env.adapt("red", when="reset", period=2)
    assert (env.state.period[:, red] == 1).all()
    env.reset()
    assert (env.state.period[:, red] == 2).all() and (env.state.speed[:, red] == 2).all()
    # only some games, mid-episode
    games = np.array([True, False, False, True])
    env.adapt("blue", games=games, vision=2.0)
    blue = env.layout.team_units(0)
    assert (env.state.vision[games][:, blue] == 2.0).all() and (env.state.vision[~games][:, blue] == 5.0).all()
    with pytest.raises(ValueError, match="allowed"):
        env.adapt("red", sped=2)
    with pytest.raises(ConfigError, match="red.ground.speed"):
        env.adapt("red", speed=0)


def test_composition_and_map_pool_changes():
    env = make(2, opponent="random")
    env.reset(seed=0)
    env.set_composition("blue", n_ground=3, n_air=1)
    obs, info = env.reset(seed=0)
    assert env.n_agents == 4 and env.single_action_space.shape == (4,)
    assert env.layout.n_ground == (3, 4) and env.layout.n_air == (1, 0)
    env.step(env.action_space.sample())
    env.set_map_pool(MapConfig(bank_size=5, bank_seed=99, obstacle_density=0.3))
    env.reset(seed=0)
    assert len(env.engine.pool) == 5 and env.state.obstacles.mean() > 0.25


def test_bad_input_is_rejected():
    env = make(2)
    with pytest.raises(RuntimeError):
        env.step(np.zeros((2, 4), np.int8))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 3), np.int8))
    with pytest.raises(ValueError, match="0..4"):
        env.step(np.full((2, 4), 7))
    with pytest.raises(ValueError, match="num_envs"):
        CTFVectorEnv("thesis", num_envs=0)
    with pytest.raises(ValueError, match="team"):
        CTFVectorEnv("thesis", team="green")
    with pytest.raises(ConfigError, match="preset"):
        CTFVectorEnv("thesys")
    with pytest.raises(ConfigError, match="max_stepz"):
        CTFVectorEnv("thesis", overrides=["max_stepz=3"])


def test_red_control_uses_its_canonical_frame():
    env = make(1, team="red", opponent="stay")
    obs, _ = env.reset(seed=3)
    me = env.agents[0]
    h, w = env.state.shape
    r, c = env.state.pos[0, me]
    assert obs[0, 2, h - 1 - r, w - 1 - c] == 1  # own ground channel, rotated view
    # "right" in red's frame is world "left"
    acts = np.zeros((1, 4), np.int8)
    acts[0, 0] = 2
    before = env.state.pos[0, me].copy()
    env.step(acts)
    after = env.state.pos[0, me]
    assert after[1] in (before[1], before[1] - 1) and after[0] == before[0]


def test_identical_heuristics_win_equally_often_on_the_bank():
    """Fairness of the symmetric maps and of the simultaneous rules: roomba vs roomba."""
    cfg = preset("thesis").replace(map=MapConfig(bank_size=200))
    eng = Engine(cfg)
    n = 600
    s = eng.new_state(n, seeds=2024)
    blue, red = make_opponent("roomba", cfg, 0), make_opponent("roomba", cfg, 1)
    blue.seed(np.arange(n) + 10_000)
    red.seed(np.arange(n) + 20_000)
    mask = np.ones(n, np.bool_)
    blue.reset(s, mask)
    red.reset(s, mask)
    acts = np.zeros((n, 8), np.int8)
    bu, ru = s.layout.team_units(0), s.layout.team_units(1)
    for _ in range(cfg.max_steps):
        acts[:, bu] = blue.act(s)
        acts[:, ru] = red.act(s)
        eng.step(s, acts)
        if s.done.all():
            break
    b, r = int((s.winner == 0).sum()), int((s.winner == 1).sum())
    decisive = b + r
    assert decisive >= 100, "too few decisive games to judge fairness"
    # under fairness P(blue | decisive) = 1/2; 4.5 standard deviations
    assert abs(b / decisive - 0.5) <= 4.5 * math.sqrt(0.25 / decisive)


def test_reset_options_and_adaptation_input_are_checked():
    env = make(3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown reset option 'map_id'"):
        env.reset(options={"map_id": 3})
    with pytest.raises(ValueError, match="map_ids"):
        env.reset(options={"map_ids": [-5, 0, 0]})
    with pytest.raises(ValueError, match="map_ids"):
        env.reset(options={"map_ids": [0, 1]})
    env.reset(options={"map_ids": [0, 1, -1]})
    assert env.state.map_id[:2].tolist() == [0, 1]
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=1.7)
    with pytest.raises(ValueError, match="boolean mask"):
        env.adapt("red", games=[0, 2, 0], speed=2)
    with pytest.raises(ValueError, match="no UAVs"):
        env.adapt("red", unit="air", vision=3.0)
    with pytest.raises(ValueError, match="no change"):
        env.adapt("red")
    with pytest.raises(ConfigError, match="red.ground.speed"):
        env.adapt("red", speed=2.5)


def test_adaptations_touch_only_their_fields_and_compose():
    env = make(2, opponent="stay")
    env.reset(seed=0)
    red = env.layout.team_units(1)
    env.adapt("red", when="reset", speed=2)
    env.adapt("red", vision=3.0)
    assert (env.state.speed[:, red] == 1).all(), "a change scheduled for reset waits for it"
    env.adapt("red", games=np.array([True, False]), period=2)
    env.adapt("red", attack_range=3.0)
    assert env.state.period[:, red].tolist() == [[2] * 4, [1] * 4]
    env.adapt("red", strength_bias=1.0)
    env.adapt("red", games=np.array([False, True]), strength=2.0)
    assert env.state.strength[:, red].tolist() == [[2.0] * 4, [3.0] * 4]
    env.reset()
    assert (env.state.speed[:, red] == 2).all() and (env.state.vision[:, red] == 3.0).all()
    # compositions combine, keep adaptations made before the reset, and are checked against the pool
    env.set_composition("blue", n_ground=2)
    env.set_composition("red", n_ground=3)
    env.adapt("red", speed=3)
    env.reset(seed=1)
    assert env.layout.n_ground == (2, 3) and (env.state.speed[:, env.layout.team_units(1)] == 3).all()
    tiny = CTFVectorEnv("tiny", num_envs=2, overrides=["map.bank_size=4"])
    with pytest.raises(ConfigError, match="spawn cells"):
        tiny.set_composition("blue", n_ground=30)
