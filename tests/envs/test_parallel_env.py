"""The PettingZoo parallel env: API and seed tests, agent lifecycle, observations, actions."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from hrlctf.envs.parallel import CTFParallelEnv, agent_names, parallel_env
from hrlctf.game.config import GameConfig, MapConfig, ObsConfig, TeamConfig, UnitStats, preset
from hrlctf.game.maps import parse_map
from hrlctf.game.observe import N_CHANNELS, team_frames

HAS_RENDER = importlib.util.find_spec("hrlctf.game.render") is not None

#: 9x9 open rotate-symmetric map: blue flag (4, 0), red flag (4, 8); columns 0..3 blue, 5..8 red.
OPEN_9 = """
symmetry: rotate
.........
.........
.........
.........
B.......R
.........
.........
.........
.........
"""

QUICK = [
    "map.height=7",
    "map.width=7",
    "map.bank_size=16",
    "blue.n_ground=2",
    "red.n_ground=2",
    "max_steps=30",
]


@pytest.fixture(autouse=True)
def _private_cache(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Map banks go to a temporary folder, never the home directory."""
    monkeypatch.setenv("HRLCTF_CACHE", str(tmp_path_factory.getbasetemp() / "parallel-env-maps"))


def open_env(blue: TeamConfig, red: TeamConfig, **kw) -> CTFParallelEnv:
    """A parallel env on the 9x9 open map."""
    cfg = GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=blue, red=red, **kw)
    return CTFParallelEnv(config=cfg, pool=parse_map(OPEN_9, "open9"))


def place(env: CTFParallelEnv, positions: list[tuple[int, int]]) -> dict[str, np.ndarray]:
    """Put the units at world ``positions`` (engine order) and rebuild the observations."""
    env.game.pos[0] = np.array(positions, np.int16)
    env.game.alive[0] = True
    return env.observe()


CONFIGS = [
    dict(preset="thesis"),
    dict(preset="scouts"),
    dict(preset="tiny"),
    dict(preset="tiny", overrides=QUICK + ["blue.n_air=1", "red.n_air=1"]),
    dict(preset="tiny", overrides=QUICK + ["end_on_elimination=false", "blue.n_air=1"]),
    dict(preset="scouts", overrides=["obs.mode=agent", "obs.self_channel=true"]),
]


@pytest.mark.parametrize("kw", CONFIGS, ids=lambda kw: "-".join(map(str, kw.values()))[:60])
def test_parallel_api(kw):
    env = parallel_env(**kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings
        parallel_api_test(env, num_cycles=1000)
        for seed in range(3):  # more episodes, so that deaths and all endings happen
            env.reset(seed=seed)
            while env.agents:
                env.step({a: env.action_space(a).sample() for a in env.agents})


@pytest.mark.parametrize("kw", CONFIGS[:4], ids=lambda kw: "-".join(map(str, kw.values()))[:60])
def test_parallel_seed(kw):
    parallel_seed_test(lambda: parallel_env(**kw))


def test_same_seed_same_game_and_no_global_randomness():
    def play(seed: int) -> list:
        env = parallel_env(preset="tiny", overrides=QUICK)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=seed)
        out = [{a: o.tobytes() for a, o in obs.items()}]
        while env.agents:
            np.random.seed(rng.integers(1 << 30))  # noqa: NPY002 - the global state must not matter
            obs, rew, term, trunc, info = env.step({a: int(rng.integers(5)) for a in env.agents})
            out.append(({a: o.tobytes() for a, o in obs.items()}, rew, term, trunc, info))
        return out

    assert play(3) == play(3)
    assert play(3) != play(4)


def test_names_and_spaces():
    env = parallel_env(preset="scouts")
    names = [f"{t}_{k}_{i}" for t in ("blue", "red") for k, n in (("ground", 4), ("air", 2)) for i in range(n)]
    assert env.possible_agents == names == agent_names(preset("scouts"))
    obs, infos = env.reset(seed=0)
    assert env.agents == names and set(obs) == set(infos) == set(names)
    for a in names:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a) and env.action_space(a).n == 5
        assert env.observation_space(a).shape == (N_CHANNELS + 1, 20, 20)
        assert obs[a] in env.observation_space(a)
    assert env.action_space(names[0]) is not env.action_space(names[1])  # seeded independently
    assert env.state().shape == env.state_space.shape == (N_CHANNELS, 20, 20)
    agent = parallel_env(preset="scouts", overrides=["obs.mode=agent"])
    assert agent.observation_space("red_air_1").shape == (N_CHANNELS, 39, 39)


def test_observations_are_team_frames_with_self_channel():
    env = parallel_env(preset="scouts")
    obs, _ = env.reset(seed=5)
    for t, team in enumerate(("blue", "red")):
        frame = np.zeros((1, N_CHANNELS, 20, 20), np.uint8)
        team_frames(env.game, t, False, frame)
        members = [a for a in env.agents if a.startswith(team)]
        for a in members:
            o = obs[a]
            assert np.array_equal(o[:N_CHANNELS], frame[0])
            r, c = env.game.pos[0, env.unit_index[a]]
            if t == 1:
                r, c = 19 - r, 19 - c
            assert o[N_CHANNELS].sum() == 1 and o[N_CHANNELS, r, c] == 1


def test_agent_mode_crop_is_centred_on_the_agent():
    env = open_env(TeamConfig(n_ground=1), TeamConfig(n_ground=1), obs=ObsConfig(mode="agent", self_channel=True))
    env.reset(seed=0)
    obs = place(env, [(1, 2), (6, 7)])
    for a in ("blue_ground_0", "red_ground_0"):
        o = obs[a]
        assert o.shape == (N_CHANNELS + 1, 17, 17)
        assert o[N_CHANNELS, 8, 8] == 1 and o[N_CHANNELS].sum() == 1
        assert o[2, 8, 8] == 1  # own ground unit at the centre
    # red (world (6, 7)) sees its flag (world (4, 8)) rotated: at offset (+2, -1) from the centre
    assert obs["red_ground_0"][6, 10, 7] == 1


def test_actions_are_in_the_team_frame_and_validated():
    env = open_env(TeamConfig(n_ground=1), TeamConfig(n_ground=1))
    env.reset(seed=0)
    place(env, [(2, 2), (6, 6)])
    env.step({"blue_ground_0": 1, "red_ground_0": np.int64(1)})  # both "up" in their own frame
    assert env.game.pos[0].tolist() == [[1, 2], [7, 6]]
    env.step({"blue_ground_0": np.array(2)})  # red missing: stays
    assert env.game.pos[0].tolist() == [[1, 3], [7, 6]]
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"green_ground_0": 0})
    with pytest.raises(ValueError, match=r"0\.\.4"):
        env.step({"blue_ground_0": 5})
    with pytest.raises(ValueError, match="not allowed"):
        env.step({"blue_ground_0": 1.5})
    with pytest.raises(RuntimeError, match="reset"):
        parallel_env(preset="tiny").step({})


def test_killed_agent_terminates_once_and_leaves():
    env = open_env(TeamConfig(n_ground=2, n_air=1, ground=UnitStats(strength=0.0)), TeamConfig(n_ground=1))
    assert env.possible_agents == ["blue_ground_0", "blue_ground_1", "blue_air_0", "red_ground_0"]
    env.reset(seed=0)
    # blue_ground_0 stands alone on red ground next to red_ground_0: it dies for sure (F = 0);
    # red, on its own ground and facing a strength-0 enemy, survives for sure.
    place(env, [(4, 6), (0, 0), (8, 0), (4, 7)])
    obs, rew, term, trunc, info = env.step({})
    assert set(obs) == set(rew) == set(term) == set(trunc) == set(info) == set(env.possible_agents)
    assert term == {"blue_ground_0": True, "blue_ground_1": False, "blue_air_0": False, "red_ground_0": False}
    assert not any(trunc.values())
    assert info["blue_ground_0"]["died"] and info["blue_ground_0"]["killers"] == ["red_ground_0"]
    assert "winner" not in info["blue_ground_0"]
    assert rew["red_ground_0"] == pytest.approx(0.25)
    assert env.agents == ["blue_ground_1", "blue_air_0", "red_ground_0"]
    for _ in range(3):
        obs, rew, term, trunc, info = env.step({"blue_ground_0": 1})  # ignored: no longer in play
        for d in (obs, rew, term, trunc, info):
            assert "blue_ground_0" not in d and set(d) == set(env.agents)
        assert not any(term.values())


def test_capture_terminates_everyone():
    env = open_env(TeamConfig(n_ground=2, n_air=1), TeamConfig(n_ground=1, n_air=1))
    obs, _ = env.reset(seed=0)
    place(env, [(4, 7), (0, 0), (1, 1), (8, 1), (7, 7)])  # blue_ground_0 next to the red flag
    obs, rew, term, trunc, info = env.step({"blue_ground_0": 2})
    assert all(term.values()) and not any(trunc.values()) and set(term) == set(env.possible_agents)
    assert env.agents == []
    for a, i in info.items():
        assert i["winner"] == "blue" and i["reason"] == "capture"
        assert i["captured_flag"] == (a == "blue_ground_0")
    assert rew["blue_air_0"] == pytest.approx(1.0) and rew["red_air_0"] == pytest.approx(-1.0)
    assert env.step({}) == ({}, {}, {}, {}, {})
    obs, _ = env.reset()
    assert len(env.agents) == 5 and set(obs) == set(env.agents)


def test_step_limit_truncates_everyone():
    env = open_env(TeamConfig(n_ground=1, n_air=1), TeamConfig(n_ground=1), max_steps=3)
    env.reset(seed=0)
    place(env, [(0, 0), (8, 8), (8, 8)])
    for _ in range(2):
        _, _, term, trunc, _ = env.step({})
        assert not any(term.values()) and not any(trunc.values())
    _, _, term, trunc, info = env.step({})
    assert all(trunc.values()) and not any(term.values()) and len(trunc) == 3
    assert all(i["winner"] == "draw" and i["reason"] == "time limit" and i["t"] == 3 for i in info.values())
    assert env.agents == []


@pytest.mark.skipif(not HAS_RENDER, reason="hrlctf.game.render is not available yet")
def test_render():
    env = parallel_env(preset="tiny", render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    with pytest.warns(UserWarning, match="render_mode"):
        assert parallel_env(preset="tiny").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(preset="tiny", render_mode="human")
