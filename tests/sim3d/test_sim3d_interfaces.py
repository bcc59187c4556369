"""The 3D simulation's interfaces: the Gymnasium env (same spaces as the 2D env), the CLI, the sim-to-sim eval."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: headless rendering
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from hrlctf.cli import main  # noqa: E402
from hrlctf.envs.gym_env import CTFEnv  # noqa: E402
from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.sim3d.gym_env import ENV_ID_3D, Sim3DEnv  # noqa: E402

TINY = ["max_steps=6", "map.bank_size=4"]


@pytest.mark.parametrize(("preset", "team", "overrides"), [
    ("tiny", "blue", TINY),
    ("tiny", "red", [*TINY, "obs.mode=agent"]),
    ("scouts", "blue", ["map.bank_size=2"]),
])
def test_gym_env_has_the_2d_spaces(preset, team, overrides):
    e2 = CTFEnv(preset=preset, overrides=overrides, team=team, opponent="patrol")
    e3 = Sim3DEnv(preset=preset, overrides=overrides, team=team, opponent="patrol")
    assert e3.observation_space == e2.observation_space
    assert e3.action_space == e2.action_space
    o2, _ = e2.reset(seed=4)
    o3, info = e3.reset(seed=4)
    assert np.array_equal(o3, o2)  # the same game, observed by the same 2D functions
    assert info["seed"] == 4


def test_gym_env_plays_a_game_to_its_end():
    env = Sim3DEnv(preset="tiny", overrides=TINY, team="red", opponent="astar", render_mode="rgb_array",
                   render_size=(48, 48))
    obs, _ = env.reset(seed=2)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.shape == (48, 48, 3)
    total, steps = 0.0, 0
    rng = np.random.default_rng(0)
    while True:
        obs, r, term, trunc, info = env.step(rng.integers(0, 5, env.n_agents))
        assert env.observation_space.contains(obs)
        total += r
        steps += 1
        assert info["t"] == steps and info["sim_time"] > 0
        if term or trunc:
            break
    assert steps <= 6 and info["winner"] in (0, 1, 2)
    assert trunc == (info["reason"] == "time limit")
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(env.n_agents, np.int64))
    env.reset(seed=2)
    with pytest.raises(ValueError, match="integers in 0..4"):
        env.step(np.array([7]))
    env.close()


def test_gym_env_passes_the_checker_and_is_registered():
    env = gym.make(ENV_ID_3D, preset="tiny", overrides=["max_steps=3", "map.bank_size=4"], opponent="stay")
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_trained_policy_with_wrong_observations_is_refused(tmp_path):
    from hrlctf.sim3d.match import Sim3DMatch

    class Picky:
        def seed(self, seeds):
            pass

        def reset(self, state, mask):
            raise ConfigError("this game gives the policy (9, 7, 7) observations but it was trained on (9, 20, 20)")

        def act(self, state):  # pragma: no cover - never reached
            raise AssertionError

    from hrlctf.game.config import preset

    cfg = preset("tiny").replace(max_steps=3)
    with pytest.raises(ConfigError, match="the blue policy cannot play this game: .*trained on"):
        Sim3DMatch(cfg, Picky(), "stay", seed=0)


def test_cli_sim3d_plays_and_films(tmp_path, capsys):
    out = tmp_path / "m.gif"
    rc = main(["sim3d", "--preset", "tiny", "--set", "map.bank_size=4", "--max-steps", "5", "--seed", "3",
               "--out", str(out), "--width", "48", "--height", "48", "--speed", "10", "--fps", "5",
               "--sim", "gps_noise=0.02"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "real-time factor" in text and f"wrote {out}" in text
    assert ("won by" in text or "draw" in text) and out.stat().st_size > 500


def test_cli_sim3d_bad_input(tmp_path, capsys):
    assert main(["sim3d", "--preset", "tiny", "--sim", "cell_size=0.1", "--no-video"]) == 2
    assert "sim.cell_size = 0.1 is not allowed" in capsys.readouterr().err
    assert main(["sim3d", "--preset", "tiny", "--blue", "nobody", "--no-video"]) == 2
    assert "unknown policy 'nobody'" in capsys.readouterr().err
    assert main(["sim3d", "--preset", "tiny", "--out", str(tmp_path / "x.avi")]) == 2
    assert "expected a .mp4 or .gif" in capsys.readouterr().err
    assert main(["sim3d", "--preset", "tiny", "--camera", "nope", "--out", str(tmp_path / "x.gif")]) == 2
    assert "camera 'nope' is not in this world" in capsys.readouterr().err


def test_cli_sim3d_eval_reports_both_worlds(tmp_path, capsys):
    js = tmp_path / "gap.json"
    rc = main(["sim3d-eval", "--preset", "tiny", "--set", "map.bank_size=4", "--max-steps", "6", "--blue", "astar",
               "--red", "patrol", "--games", "3", "--out", str(js)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "| 2d | 3 |" in text and "| 3d | 3 |" in text and "sim-to-sim gap" in text
    rows = json.loads(js.read_text())
    assert [r["world"] for r in rows] == ["2d", "3d"]
    for r in rows:
        assert r["games"] == 3 and len(r["winners"]) == 3
        assert r["win"] + r["draw"] + r["loss"] == pytest.approx(1.0)
        assert r["win_lo"] <= r["win"] <= r["win_hi"]


def test_a_trained_ppo_run_plays_in_3d(tmp_path):
    pytest.importorskip("torch")
    from dataclasses import replace

    from hrlctf.game.config import apply_overrides
    from hrlctf.rl.config import train_preset
    from hrlctf.rl.trainer import Trainer
    from hrlctf.sim3d.match import run_match

    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=4"])
    cfg = replace(cfg, ppo=replace(cfg.ppo, num_envs=2, rollout_steps=8, minibatch=16), total_steps=16)
    Trainer(cfg, tmp_path / "run").train(progress=False)
    game = cfg.game.replace(max_steps=4)
    out, m = run_match(game, str(tmp_path / "run"), "patrol", seed=1)
    assert out.decisions <= 4 and out.winner in (0, 1, 2)
    assert type(m.planner.policies[0]).__name__ == "PolicyPlayer"


def test_with_per_decision_interaction_3d_reproduces_the_2d_games():
    from hrlctf.envs.opponents import make_opponent
    from hrlctf.game.config import MapConfig, preset
    from hrlctf.sim3d.config import SimConfig
    from hrlctf.sim3d.evaluate import sim_to_sim

    cfg = preset("tiny").replace(max_steps=12, map=MapConfig(height=7, width=7, obstacle_density=0.05, bank_size=8))
    rows = sim_to_sim(cfg, lambda c, t: make_opponent("astar", c, t), lambda c, t: make_opponent("roomba", c, t),
                      games=5, seed=20, sim=SimConfig(interaction="decision"))
    r2, r3 = rows
    assert r3["winners"] == r2["winners"] and r3["same_winner"] == 1.0
    assert r3["mean_length"] == r2["mean_length"] and r3["faults"] == 0


def test_cli_without_mujoco_says_how_to_install(monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "mujoco", None)  # as if MuJoCo were not installed
    assert main(["sim3d", "--preset", "tiny", "--no-video"]) == 1
    assert "pip install 'hrlctf[sim3d]'" in capsys.readouterr().err
