"""The single-game Gymnasium env: API conformance, seeding, canonical orientation, bad actions."""

from __future__ import annotations

import importlib.util
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from hrlctf.envs.gym_env import ENV_ID, ENV_VERSION, CTFEnv, register_envs
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import GameConfig, MapConfig, TeamConfig, UnitStats
from hrlctf.game.maps import parse_map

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


@pytest.fixture(autouse=True)
def _private_cache(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Map banks go to a temporary folder, never the home directory."""
    monkeypatch.setenv("HRLCTF_CACHE", str(tmp_path_factory.getbasetemp() / "gym-env-maps"))


def open_env(team: str = "blue", n: int = 1, opponent: str = "stay", **kw) -> CTFEnv:
    """An env on the 9x9 open map with ``n`` ground units a side."""
    cfg = GameConfig(
        map=MapConfig(height=9, width=9, bank_size=1),
        blue=TeamConfig(n_ground=n),
        red=TeamConfig(n_ground=n),
        **kw,
    )
    return CTFEnv(config=cfg, team=team, opponent=opponent, pool=parse_map(OPEN_9, "open9"))


def place(env: CTFEnv, positions: list[tuple[int, int]]) -> np.ndarray:
    """Put the units at world ``positions`` (engine unit order) and return the rebuilt observation."""
    env.state.pos[0] = np.array(positions, np.int16)
    env.state.alive[0] = True
    return env.observe()


def rollout(env: CTFEnv, seed: int, steps: int, actions: np.ndarray) -> list:
    """Observation bytes, rewards, flags and infos of ``steps`` steps (unseeded resets at episode ends)."""
    obs, info = env.reset(seed=seed)
    out = [(obs.tobytes(), info)]
    for k in range(steps):
        obs, r, term, trunc, info = env.step(actions[k % len(actions)])
        out.append((obs.tobytes(), r, term, trunc, {key: np.asarray(v).tolist() for key, v in info.items()}))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs.tobytes(), info))
    return out


# ---------------------------------------------------------------------------- API conformance


@pytest.mark.parametrize(
    "kw",
    [
        dict(preset="thesis"),
        dict(preset="thesis", team="red", opponent="astar"),
        dict(preset="scouts"),
        dict(preset="scouts", team="red", opponent=["random", "patrol"]),
        dict(preset="thesis", overrides=["obs.mode=agent"]),
        dict(preset="thesis", team="red", overrides=["obs.self_channel=true"]),
        dict(preset="scouts", overrides=["obs.mode=agent", "obs.self_channel=true", "obs.fog_memory=true"]),
    ],
    ids=lambda kw: "-".join(str(v) for v in kw.values()),
)
def test_check_env(kw):
    env = CTFEnv(**kw)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert not [w for w in caught if "spec" not in str(w.message)], [str(w.message) for w in caught]
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.uint8 and obs.shape == env.observation_space.shape
    assert env.action_space == gym.spaces.MultiDiscrete([5] * env.n_agents)


def test_observation_shapes_per_mode():
    c, h, w = 9, 20, 20
    assert CTFEnv(preset="thesis").observation_space.shape == (c, h, w)
    assert CTFEnv(preset="thesis", overrides=["obs.self_channel=true"]).observation_space.shape == (
        4,
        c + 1,
        h,
        w,
    )
    agent = CTFEnv(preset="scouts", overrides=["obs.mode=agent"])
    assert agent.observation_space.shape == (6, c, 2 * h - 1, 2 * w - 1)


def test_make_and_registration():
    register_envs()
    register_envs()  # idempotent
    assert ENV_ID == f"hrlctf/CTF-v{ENV_VERSION}" == "hrlctf/CTF-v0"
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "hrlctf.envs.gym_env:CTFEnv" and spec.max_episode_steps is None
    env = gym.make(ENV_ID, preset="thesis", team="red", opponent="stay", overrides=["max_steps=7"])
    assert env.unwrapped.team == 1 and env.unwrapped.config.max_steps == 7
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4, np.int64))
        steps += 1
        if term or trunc:
            break
    assert term or (trunc and info["reason"] == "time limit" and steps == 7)
    env.close()
    env.close()


@pytest.mark.skipif(not HAS_RENDER, reason="hrlctf.game.render is not available yet")
def test_make_check_env_with_render():
    env = gym.make(ENV_ID, preset="thesis", render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    with pytest.warns(UserWarning, match="render_mode"):
        assert CTFEnv(preset="tiny").render() is None


def test_config_arguments():
    assert CTFEnv().config.max_steps == 200  # thesis by default
    assert CTFEnv(preset="tiny", overrides=["max_steps=9"]).config.max_steps == 9
    with pytest.raises(ValueError, match="not both"):
        CTFEnv(config="thesis", preset="tiny")
    with pytest.raises(ValueError, match="team"):
        CTFEnv(preset="tiny", team="green")
    with pytest.raises(ValueError, match="render_mode"):
        CTFEnv(preset="tiny", render_mode="human")
    with pytest.raises(ValueError, match="unknown opponent"):
        CTFEnv(preset="tiny", opponent="wizard")


# ---------------------------------------------------------------------------- seeding


def test_same_seed_same_trajectory():
    acts = np.random.default_rng(5).integers(0, 5, (300, 4))
    a = rollout(CTFEnv(preset="thesis", opponent="random"), 42, 300, acts)
    b = rollout(CTFEnv(preset="thesis", opponent="random"), 42, 300, acts)
    assert a == b
    c = rollout(CTFEnv(preset="thesis", opponent="random"), 43, 300, acts)
    assert a != c


def test_reset_without_seed_continues_and_first_is_random():
    env = CTFEnv(preset="thesis")
    o1, _ = env.reset(seed=3)
    o2, _ = env.reset()
    o3, _ = env.reset(seed=3)
    o4, _ = env.reset()
    assert np.array_equal(o1, o3) and np.array_equal(o2, o4)
    firsts = {CTFEnv(preset="thesis").reset()[0].tobytes() for _ in range(4)}
    assert len(firsts) > 1


@pytest.mark.parametrize("opponent", ["random", "stay", "astar", "defend", "patrol", "roomba", ["random", "astar"]])
@pytest.mark.parametrize("preset", ["thesis", "scouts"])
def test_fast_path_matches_reference(opponent, preset):
    """The pre-bound kernel path equals Engine.step + Observer.observe + Opponent.act."""
    acts = np.random.default_rng(1).integers(0, 5, (250, 6 if preset == "scouts" else 4))
    fast = CTFEnv(preset=preset, team="red", opponent=opponent)
    ref = CTFEnv(preset=preset, team="red", opponent=opponent)
    ref._use_kernel = False
    assert rollout(fast, 7, 250, acts) == rollout(ref, 7, 250, acts)


@pytest.mark.parametrize("team", ["blue", "red"])
def test_matches_vector_env(team):
    """Game 0 of a CTFVectorEnv reset with the same seed plays the same episode."""
    env = CTFEnv(preset="thesis", team=team, opponent="random")
    venv = CTFVectorEnv("thesis", num_envs=1, team=team, opponent="random")
    obs, _ = env.reset(seed=11)
    vobs, _ = venv.reset(seed=11)
    assert np.array_equal(obs, vobs[0])
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.integers(0, 5, 4)
        obs, r, term, trunc, info = env.step(a)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(a[None])
        assert term == vterm[0] and trunc == vtrunc[0]
        assert r == pytest.approx(float(vinfo["team_reward"][0]))
        assert np.array_equal(info["died"], vinfo["died"][0])
        if term or trunc:
            assert info["winner"] == vinfo["winner"][0]
            assert np.array_equal(obs, vinfo["final_obs"][0])
            break
        assert np.array_equal(obs, vobs[0])


# ---------------------------------------------------------------------------- actions


def test_bad_actions_raise_and_leave_the_game_alone():
    env = CTFEnv(preset="thesis", opponent="random")
    clean = CTFEnv(preset="thesis", opponent="random")
    env.reset(seed=0)
    clean.reset(seed=0)
    bad = [
        (np.zeros(3, np.int64), "shape"),
        (np.zeros((1, 4), np.int64), "shape"),
        (np.zeros(4, np.float32), "dtype"),
        (np.array([0, 1, 5, 0]), r"action\[2\] = 5 is not allowed; allowed actions are 0..4"),
        (np.array([-1, 0, 0, 0], np.int8), r"action\[0\] = -1"),
        ("up", "expected"),
        (3, "shape"),
        ([[0, 1], [2]], "not allowed"),
    ]
    for action, match in bad:
        with pytest.raises(ValueError, match=match):
            env.step(action)
    for a in ([0, 1, 2, 3], (4, 3, 2, 1), np.array([1, 1, 1, 1], np.uint8), np.array([2, 2, 2, 2], np.int32)):
        o, r, *_ = env.step(a)
        oc, rc, *_ = clean.step(np.asarray(a))
        assert np.array_equal(o, oc) and r == rc  # the failed steps changed nothing (opponent included)


def test_step_before_reset_and_after_end():
    env = open_env(max_steps=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.int64))
    env.reset(seed=0)
    place(env, [(0, 0), (8, 8)])
    _, _, term, trunc, _ = env.step(np.zeros(1, np.int64))
    assert not term and not trunc
    _, r, term, trunc, info = env.step(np.zeros(1, np.int64))
    assert trunc and not term and r == 0.0
    assert info["winner"] == 2 and info["reason"] == "time limit" and info["t"] == 2
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.int64))
    env.reset()
    env.step(np.zeros(1, np.int64))


@pytest.mark.parametrize("team", ["blue", "red"])
def test_capture_terminates_with_reward(team):
    env = open_env(team=team)
    env.reset(seed=0)
    if team == "blue":
        place(env, [(4, 7), (0, 0)])  # blue next to the red flag (4, 8)
        move = 2  # right
    else:
        place(env, [(8, 8), (4, 1)])  # red next to the blue flag (4, 0)
        move = 2  # canonical right = world left for red
    _, r, term, trunc, info = env.step(np.array([move]))
    assert term and not trunc
    assert r == pytest.approx(1.0) and info["team_reward"] == pytest.approx(1.0)
    assert info["winner"] == env.team and info["reason"] == "capture"
    assert info["captured_by"][1 - env.team] == env.agent_units[0]
    assert not info["died"].any()


def test_info_reports_deaths():
    cfg = GameConfig(
        map=MapConfig(height=9, width=9, bank_size=1),
        blue=TeamConfig(n_ground=2),
        red=TeamConfig(n_ground=1, ground=UnitStats(strength=0.0)),
    )
    env = CTFEnv(config=cfg, team="blue", opponent="stay", pool=parse_map(OPEN_9, "open9"))
    env.reset(seed=0)
    place(env, [(4, 2), (0, 0), (4, 3)])  # red (strength 0, alone, on blue ground) dies for sure
    obs, r, term, trunc, info = env.step(np.zeros(2, np.int64))
    assert info["died"].tolist() == [False, False, True]
    assert term and info["reason"] == "elimination" and info["winner"] == 0
    assert r == pytest.approx(0.25)  # one kill
    assert obs[4].sum() == 0  # no enemy ground unit left in view


# ---------------------------------------------------------------------------- canonical orientation


def test_red_view_is_blue_view_of_the_rotated_game():
    """Blue and red envs on a rotate-symmetric map with mirrored positions see the same thing,
    and the same canonical actions keep them mirrored."""
    blue = CTFEnv(preset="thesis", team="blue", opponent="stay")
    red = CTFEnv(preset="thesis", team="red", opponent="stay")
    assert blue.engine.pool.bank.symmetry == "rotate"
    ob, _ = blue.reset(seed=4, options={"map_id": 17})
    red.reset(seed=4, options={"map_id": 17})
    h, w = blue.state.shape
    p = blue.state.pos[0]
    rot = np.stack([h - 1 - p[:, 0], w - 1 - p[:, 1]], axis=1)
    # red's unit j sits at the image of blue's unit j, and vice versa
    red.state.pos[0] = np.concatenate([rot[4:], rot[:4]])
    orr = red.observe()
    assert np.array_equal(ob, orr)
    rng = np.random.default_rng(2)
    compared = 0
    for _ in range(40):
        a = rng.integers(0, 5, 4)
        ob, rb, tb, _, ib = blue.step(a)
        orr, rr, tr, _, ir = red.step(a)
        if ib["died"].any() or ir["died"].any():
            break  # combat draws come in unit order, which differs between the two games
        assert np.array_equal(ob, orr) and rb == rr and tb == tr
        compared += 1
        if tb:
            break
    assert compared >= 5


def test_red_observation_is_rotated_world():
    env = open_env(team="red")
    env.reset(seed=0)
    obs = place(env, [(1, 2), (6, 7)])  # blue at (1, 2), red at (6, 7)
    # red sees itself at (8 - 6, 8 - 7) = (2, 1), the enemy at (7, 6), its own flag (4, 8) at (4, 0)
    assert obs[2, 2, 1] == 1 and obs[2].sum() == 1
    assert obs[4, 7, 6] == 1 and obs[4].sum() == 1
    assert obs[6, 4, 0] == 1 and obs[7, 4, 8] == 1
    assert obs[1, :, :4].all() and not obs[1, :, 5:].any()  # own territory on the left
    obs, *_ = env.step(np.array([1]))  # canonical up = world down for red
    assert env.state.pos[0, 1].tolist() == [7, 7]
    assert obs[2, 1, 1] == 1
