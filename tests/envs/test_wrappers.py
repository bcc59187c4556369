"""Wrappers over the batched env: frame stacking, sensor noise, fog, statistics, schedules."""

from __future__ import annotations

import numpy as np
import pytest

from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.envs.wrappers import AdaptationSchedule, EpisodeStatistics, Fog, FrameStack, SensorNoise
from hrlctf.game.observe import EN_A, EN_G, N_CHANNELS, VIS

SMALL = ["map.bank_size=16"]


def env_(n=4, config="thesis", **kw):
    kw.setdefault("opponent", "random")
    return CTFVectorEnv(config, num_envs=n, overrides=kw.pop("overrides", SMALL), **kw)


def test_frame_stack_orders_frames_and_restarts_on_autoreset():
    base = env_(6, overrides=SMALL + ["max_steps=5"])
    env = FrameStack(base, 4)
    obs, _ = env.reset(seed=0)
    c = N_CHANNELS
    assert obs.shape == (6, 4 * c, 20, 20) == (6, *env.single_observation_space.shape)
    for j in range(1, 4):
        assert np.array_equal(obs[:, j * c:(j + 1) * c], obs[:, :c]), "first frame repeated"
    history = [obs[:, :c].copy()]
    rng = np.random.default_rng(0)
    for step in range(1, 5):
        obs, *_, info = env.step(rng.integers(0, 5, (6, 4)))
        history.append(obs[:, 3 * c:].copy())
        want = [history[max(step - 3 + j, 0)] for j in range(4)]
        assert np.array_equal(obs, np.concatenate(want, axis=1))
    obs, _, term, trunc, info = env.step(rng.integers(0, 5, (6, 4)))  # step 5: every game ends
    assert (term | trunc).all()
    final = info["final_obs"]
    assert final.shape == (6, 4 * c, 20, 20)
    assert np.array_equal(final[:, :3 * c], np.concatenate(history[2:5], axis=1))
    for j in range(1, 4):
        assert np.array_equal(obs[:, j * c:(j + 1) * c], obs[:, :c]), "new episode starts a fresh stack"
    agent = FrameStack(env_(2, overrides=SMALL + ['obs.mode="agent"']), 4)
    o, _ = agent.reset(seed=0)
    assert o.shape == (2, 4, 4 * c, 39, 39)


def test_sensor_noise_drops_and_misplaces_enemy_detections():
    base = env_(8)
    clean, _ = base.reset(seed=1)
    n_enemy = clean[:, [EN_G, EN_A]].sum()
    assert n_enemy > 0
    none = SensorNoise(env_(8), p_miss=0.0, p_misplace=0.0)
    assert np.array_equal(none.reset(seed=1)[0], clean)
    drop = SensorNoise(env_(8), p_miss=1.0, p_misplace=0.0)
    o, _ = drop.reset(seed=1)
    assert o[:, [EN_G, EN_A]].sum() == 0 and np.array_equal(np.delete(o, [EN_G, EN_A], 1),
                                                            np.delete(clean, [EN_G, EN_A], 1))
    move = SensorNoise(env_(8), p_miss=0.0, p_misplace=1.0, radius=1)
    o, _ = move.reset(seed=1)
    # every detection moved to a neighbouring cell (merges possible, never further than 1)
    assert 0 < o[:, EN_G].sum() <= clean[:, EN_G].sum()
    for i in range(8):
        for r, c in zip(*np.nonzero(o[i, EN_G]), strict=True):
            near = clean[i, EN_G, max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
            assert near.any()
    again = SensorNoise(env_(8), p_miss=0.0, p_misplace=1.0, radius=1)
    assert np.array_equal(again.reset(seed=1)[0], o), "noise is seeded"
    with pytest.raises(ValueError, match="p_miss"):
        SensorNoise(env_(2), p_miss=1.5)


def test_fog_reduces_vision_under_partial_observability():
    clear = env_(4, config="scouts")
    o1, _ = clear.reset(seed=0)
    foggy = Fog(env_(4, config="scouts"), vision=2.0)
    o2, info = foggy.reset(seed=0)
    assert o2[:, VIS].sum() < o1[:, VIS].sum()
    # a change is reported in the first info after it (here: reset's)
    assert any(ch.get("vision") == 2.0 for ch in info["adaptations"])
    with pytest.raises(ValueError, match="obs.full"):
        Fog(env_(2), vision=2.0)


def test_episode_statistics_count_outcomes():
    env = EpisodeStatistics(env_(16, opponent="stay", overrides=SMALL + ["max_steps=20"]))
    env.reset(seed=0)
    finished = 0
    wins = 0
    for _ in range(45):
        *_, info = env.step(np.random.default_rng(finished).integers(0, 5, (16, 4)))
        if "episode" in info:
            ep = info["episode"]
            finished += len(ep["idx"])
            wins += int((ep["outcome"] == 1).sum())
            assert (ep["length"] <= 20).all() and (ep["length"] >= 1).all()
            assert np.array_equal(ep["outcome"] == 1, info["winner"][ep["idx"]] == 0)
    s = env.summary()
    assert s["episodes"] == finished >= 16 and s["win"] == pytest.approx(wins / finished)


def test_adaptation_schedule_applies_at_its_step():
    env = AdaptationSchedule(env_(2, opponent="stay"), [(3, {"team": "red", "speed": 2})])
    env.reset(seed=0)
    red = env.unwrapped.layout.team_units(1)
    for k in range(5):
        *_, info = env.step(np.zeros((2, 4), np.int8))
        assert ("adaptations" in info) == (k == 3)
        assert (env.unwrapped.state.speed[:, red] == (2 if k >= 3 else 1)).all()


def test_sensor_noise_stays_on_visible_free_cells_and_covers_final_obs():
    from hrlctf.game.observe import OBST

    env = SensorNoise(env_(8, config="scouts", overrides=SMALL + ["max_steps=6"]), p_miss=0.0, p_misplace=1.0,
                      radius=2, seed=3)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    info: dict = {"final_idx": []}
    for _ in range(12):
        for o in [obs] + ([info["final_obs"]] if len(info["final_idx"]) else []):
            marks = o[:, EN_G] | o[:, EN_A]
            assert not (marks & (1 - o[:, VIS])).any(), "a detection on a hidden cell"
            assert not (o[:, EN_G] & o[:, OBST]).any(), "a ground detection on an obstacle"
        obs, _, term, trunc, info = env.step(rng.integers(0, 5, (8, 6)))
    drop = SensorNoise(env_(4, overrides=SMALL + ["max_steps=2"]), p_miss=1.0, p_misplace=0.0)
    drop.reset(seed=0)
    drop.step(np.zeros((4, 4), np.int8))
    *_, info = drop.step(np.zeros((4, 4), np.int8))
    assert len(info["final_idx"]) == 4 and info["final_obs"][:, [EN_G, EN_A]].sum() == 0
    with pytest.raises(ValueError, match="before FrameStack"):
        SensorNoise(FrameStack(env_(2), 4))
    with pytest.raises(ValueError, match="reduces vision"):
        Fog(env_(2, config="scouts"), vision=9.0)


def test_frame_stack_follows_a_composition_change():
    env = FrameStack(env_(2), 4)
    env.reset(seed=0)
    env.unwrapped.set_composition("blue", n_ground=2)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, 4 * N_CHANNELS, 20, 20) == (2, *env.single_observation_space.shape)
    env.step(np.zeros((2, 2), np.int8))
