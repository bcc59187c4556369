"""PPO fine-tuning of a 2D-trained policy in the 3D simulation: the batched 3D env and ``finetune``."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import warnings
from dataclasses import replace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: headless rendering
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
torch = pytest.importorskip("torch")

from hrlctf.envs.opponents import make_opponent  # noqa: E402
from hrlctf.envs.vector import CTFVectorEnv, state_from_tensors, state_to_tensors  # noqa: E402
from hrlctf.envs.wrappers import FrameStack  # noqa: E402
from hrlctf.game.config import ConfigError, MapConfig, apply_overrides, preset  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.policy import load_player  # noqa: E402
from hrlctf.rl.switching import HCConfig  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.finetune import finetune, finetune_trainer  # noqa: E402
from hrlctf.sim3d.gym_env import Sim3DEnv  # noqa: E402
from hrlctf.sim3d.match import run_match  # noqa: E402
from hrlctf.sim3d.vector_env import Sim3DVectorEnv, episode_seed  # noqa: E402

GAME = preset("tiny").replace(max_steps=12, map=MapConfig(height=7, width=7, obstacle_density=0.05, bank_size=4))
DECISION = SimConfig(interaction="decision")
OPP = ["random", "patrol"]
ITER = 2 * 8  # decisions per fine-tuning iteration below (num_envs 2, rollout_steps 8)


def _train_cfg(**over):
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=4", "game.max_steps=12"])
    return replace(cfg, ppo=replace(cfg.ppo, num_envs=2, rollout_steps=8, minibatch=16), **{"total_steps": 32, **over})


@pytest.fixture(scope="module")
def run2d(tmp_path_factory):
    """A tiny 2D PPO run (2 iterations)."""
    out = tmp_path_factory.mktemp("ft") / "run2d"
    Trainer(_train_cfg(), out).train(progress=False)
    return out


def _state_arrays(state):
    """The arrays of a GameState but ``episode`` (a per-slot counter: the 2D env counts its construction too)."""
    return {k: v for k, v in vars(state).items() if isinstance(v, np.ndarray) and k != "episode"}


# --------------------------------------------------------------------------------------------- the vector env


def test_vector_env_plays_the_2d_games_with_the_2d_contract():
    """With per-decision interaction, the first episodes are the 2D env's games (same seeds): the same
    observations, rewards, states, winners, lengths and final observations, and finished games restart at once."""
    n = 3
    e3 = Sim3DVectorEnv(GAME, num_envs=n, opponent=OPP, sim=DECISION)
    e2 = CTFVectorEnv(GAME, num_envs=n, opponent=OPP)
    assert e3.single_observation_space == e2.single_observation_space
    assert e3.observation_space == e2.observation_space and e3.action_space == e2.action_space
    assert (e3.num_envs, e3.team) == (n, 0) and np.array_equal(e3.agents, e2.agents)
    assert np.array_equal(e3.enemy_units, e2.enemy_units) and np.array_equal(e3.layout.is_air, e2.layout.is_air)
    o3, _ = e3.reset(seed=3)
    o2, _ = e2.reset(seed=3)
    assert np.array_equal(o3, o2)
    blue = make_opponent("astar", GAME, 0)  # decisive games: blue attacks
    blue.seed(np.arange(n))
    first_done = np.zeros(n, np.bool_)
    ended = []
    for k in range(GAME.max_steps):
        live = ~first_done
        for name, arr in _state_arrays(e2.state).items():  # the batched state is the games' (2D) states
            assert np.array_equal(getattr(e3.state, name)[live], arr[live]), name
        a = blue.act(e2.state)
        o3, r3, te3, tr3, i3 = e3.step(a)
        o2, r2, te2, tr2, i2 = e2.step(a)
        assert o3.shape == (n, *e2.single_observation_space.shape) and o3.dtype == np.uint8
        assert r3.shape == (n, 1) and r3.dtype == np.float32 and i3["died"].shape == (n, 2)
        assert i3["captured_by"].shape == (n, 2) and i3["sim_time"].shape == (n,)
        assert np.array_equal(r3[live], r2[live]) and np.array_equal(te3[live], te2[live])
        assert np.array_equal(tr3[live], tr2[live]) and np.array_equal(i3["team_reward"][live], i2["team_reward"][live])
        for key in ("died", "captured_by", "winner", "reason", "episode_length"):
            assert np.array_equal(i3[key][live], i2[key][live]), key
        idx = i3["final_idx"]
        assert np.array_equal(idx, np.flatnonzero(te3 | tr3))
        new = [j for j, g in enumerate(idx) if not first_done[g]]
        assert {int(g) for g in idx[new]} == {int(g) for g in i2["final_idx"] if not first_done[g]}
        for j in new:
            g = int(idx[j])
            j2 = int(np.flatnonzero(i2["final_idx"] == g)[0])
            assert np.array_equal(i3["final_obs"][j], i2["final_obs"][j2])
            fs3, fs2 = i3["final_state"].take([j]), i2["final_state"].take([j2])
            assert np.array_equal(fs3.pos, fs2.pos) and fs3.winner[0] == fs2.winner[0] and fs3.t[0] == fs2.t[0]
            assert i3["final_opponent"][j] == i2["final_opponent"][j2]
            # same-step autoreset: the returned observation is the next episode's first one (its own seed)
            fresh, _ = Sim3DEnv(GAME, team="blue", opponent=OPP, sim=DECISION).reset(seed=episode_seed(3, g, 1))
            assert np.array_equal(o3[g], fresh) and e3.state.t[g] == 0 and e3.state.episode[g] == 2
            ended.append((k, g, int(i3["winner"][g]), int(i3["episode_length"][g])))
        first_done[idx] = True
        live_now = ~first_done
        assert np.array_equal(o3[live_now], o2[live_now])
        if first_done.all():
            break
    # seed 3: blue captures in game 2, red eliminates blue in game 1, a mutual elimination (draw) in game 0
    assert ended == [(3, 2, 0, 4), (5, 1, 1, 6), (7, 0, 2, 8)]
    for g in range(n):  # the state holds every game's current emulator state
        em = e3.envs[g].match.emulator.state
        assert np.array_equal(e3.state.pos[g], em.pos[0]) and e3.state.t[g] == em.t[0]
    with pytest.raises(ValueError, match="expected \\(3, 1\\)"):
        e3.step(np.zeros((2, 1), np.int64))


def test_vector_env_state_round_trip_replays_exactly(tmp_path):
    """get_state through torch.save / weights_only load and set_state on a new env: both continue identically."""
    def make():
        return FrameStack(Sim3DVectorEnv(GAME, num_envs=2, opponent=OPP), 2)

    rng = np.random.default_rng(0)
    env = make()
    env.reset(seed=11)
    for _ in range(9):  # a game or two have restarted by now: histories of different lengths
        env.step(rng.integers(0, 5, (2, 1)))
    buf = io.BytesIO()
    torch.save(state_to_tensors(env.get_state()), buf)
    buf.seek(0)
    saved = state_from_tensors(torch.load(buf, weights_only=True))
    other = make()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # an exact replay warns about nothing
        other.set_state(saved)
    assert other.unwrapped.total_steps == 9 and np.array_equal(other.unwrapped.state.pos, env.unwrapped.state.pos)
    for _ in range(10):
        a = rng.integers(0, 5, (2, 1))
        x, y = env.step(a), other.step(a)
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) and np.array_equal(x[2], y[2])
        assert np.array_equal(x[4]["winner"], y[4]["winner"])
        assert np.array_equal(x[4]["sim_time"], y[4]["sim_time"])
    # an env built otherwise refuses the state
    with pytest.raises(ValueError, match="num_envs mismatch"):
        FrameStack(Sim3DVectorEnv(GAME, num_envs=3, opponent=OPP), 2).set_state(saved)
    with pytest.raises(ValueError, match="opponent mismatch"):
        FrameStack(Sim3DVectorEnv(GAME, num_envs=2, opponent="random"), 2).set_state(saved)
    with pytest.raises(ValueError, match="sim mismatch .*interaction: state has 'change', env has 'decision'"):
        FrameStack(Sim3DVectorEnv(GAME, num_envs=2, opponent=OPP, sim=DECISION), 2).set_state(saved)
    with pytest.raises(ValueError, match="wrapper stack mismatch"):
        Sim3DVectorEnv(GAME, num_envs=2, opponent=OPP).set_state(saved)
    # a replay that does not reproduce the saved game (as on another machine) warns and goes on
    bad = dict(saved, game={**saved["game"], "pos": saved["game"]["pos"] + 1})
    with pytest.warns(RuntimeWarning, match="did not replay exactly"):
        make().set_state(bad)
    long = dict(saved, actions=[np.zeros((GAME.max_steps + 1, 1), np.int8), saved["actions"][1]])
    with pytest.warns(RuntimeWarning, match="game 0 did not replay as saved .*restarts from its episode seed"):
        fresh = make()
        fresh.set_state(long)
    assert fresh.unwrapped.state.t[0] == 0 and fresh.unwrapped.state.t[1] == saved["game"]["t"][1]


def test_vector_env_bad_input():
    with pytest.raises(ValueError, match="num_envs = 0 is not allowed"):
        Sim3DVectorEnv(GAME, num_envs=0)
    with pytest.raises(TypeError, match="each 3D game builds its own opponent"):
        Sim3DVectorEnv(GAME, num_envs=1, opponent=make_opponent("stay", GAME, 1))
    with pytest.raises(ValueError, match="unknown opponent 'nobody'"):
        Sim3DVectorEnv(GAME, num_envs=1, opponent="nobody")
    with pytest.raises(ConfigError, match="sim.cell_size"):
        Sim3DVectorEnv(GAME, num_envs=1, sim_overrides=["cell_size=0.1"])
    env = Sim3DVectorEnv(GAME, num_envs=1)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros((1, 1), np.int64))
    with pytest.raises(ValueError, match="seed = -1"):
        env.reset(seed=-1)
    cfg = _train_cfg()
    with pytest.raises(ValueError, match="env= plays 1 games"):
        Trainer(cfg, None, env=env)


# --------------------------------------------------------------------------------------------- finetune


def test_finetune_starts_from_the_2d_network_trains_and_plays(run2d, tmp_path):
    out = tmp_path / "ft"
    src = load_checkpoint(run2d / "checkpoint.pt")
    tr = finetune_trainer(run2d, out, steps=2 * ITER, num_envs=2, seed=5, sim_overrides=["gps_noise=0.02"])
    assert isinstance(tr.base, Sim3DVectorEnv) and tr.base.sim.gps_noise == 0.02
    assert tr.global_step == 0 and tr.cfg.total_steps == 2 * ITER and tr.cfg.seed == 5
    for k, v in src["model"].items():  # the 2D run's weights and Adam moments, before any update
        assert torch.equal(tr.net.state_dict()[k], v), k
    moments = src["optimizer"]["state"]
    assert all(torch.equal(tr.opt.state_dict()["state"][i]["exp_avg"], s["exp_avg"]) for i, s in moments.items())
    player = load_player(run2d, None, 0)  # the 2D run as `hrlctf play` loads it: the same outputs on a 3D obs
    x = torch.from_numpy(tr.obs).reshape(-1, *tr.obs_shape)
    with torch.no_grad():
        assert torch.equal(tr.net(x)[0], player.net(x)[0])
    rows = tr.train(progress=False)
    assert [r["global_step"] for r in rows] == [ITER, 2 * ITER]
    assert any(not torch.equal(tr.net.state_dict()[k], v) for k, v in src["model"].items())  # it learned
    # a normal run folder: progress.csv, the sim settings, playable in 2D and 3D
    with open(out / "progress.csv", newline="") as f:
        log = list(csv.DictReader(f))
    assert [int(r["global_step"]) for r in log] == [ITER, 2 * ITER] and all(r["win_stay"] for r in log)
    assert "gps_noise = 0.02" in (out / "sim.toml").read_text()
    assert json.loads((out / "finetune.json").read_text())["source"] == str(run2d)
    res, m = run_match(tr.cfg.game.replace(max_steps=3), str(out), "patrol", seed=2)
    assert type(m.planner.policies[0]).__name__ == "PolicyPlayer" and res.decisions <= 3


def test_interrupted_finetune_resumes_exactly(run2d, tmp_path, monkeypatch):
    args = {"steps": 3 * ITER, "num_envs": 2, "opponents": "random,patrol", "seed": 1}
    ref = finetune(run2d, tmp_path / "ref", **args)  # uninterrupted
    done = json.loads((ref / "done.json").read_text())
    assert done["global_step"] == 3 * ITER and done["iterations"] == 3 and done["source"] == str(run2d)

    real = Trainer.iterate
    calls = []

    class Cut(Exception):
        pass

    def dying(self):
        if len(calls) == 2:
            raise Cut
        calls.append(1)
        return real(self)

    monkeypatch.setattr(Trainer, "iterate", dying)
    out = tmp_path / "cut"
    with pytest.raises(Cut):
        finetune(run2d, out, **args)
    monkeypatch.setattr(Trainer, "iterate", real)
    assert not (out / "done.json").exists()
    assert load_checkpoint(out / "checkpoint.pt")["global_step"] == 2 * ITER
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        finetune(run2d, out, **args)  # resumes: the env's games are replayed to where they were
    with open(out / "progress.csv", newline="") as f:
        log = list(csv.DictReader(f))
    assert [(int(r["iteration"]), int(r["global_step"])) for r in log] == [(1, ITER), (2, 2 * ITER), (3, 3 * ITER)]
    a, b = load_checkpoint(out / "checkpoint.pt"), load_checkpoint(ref / "checkpoint.pt")
    assert a["global_step"] == b["global_step"] == 3 * ITER and a["episodes"] == b["episodes"]
    for k in b["model"]:  # bit for bit the uninterrupted run
        assert torch.equal(a["model"][k], b["model"][k]), k
    # a finished run is skipped; resuming with other arguments says they are ignored
    stamp = (out / "checkpoint.pt").stat().st_mtime_ns
    assert finetune(run2d, out, **args) == out and (out / "checkpoint.pt").stat().st_mtime_ns == stamp
    with pytest.warns(UserWarning, match="ignoring the differing steps"):
        tr = finetune_trainer(run2d, out, **{**args, "steps": 99})
    assert tr.cfg.total_steps == 3 * ITER and tr.global_step == 3 * ITER


def test_finetune_errors(run2d, tmp_path):
    with pytest.raises(CheckpointError, match="has no checkpoint"):
        finetune(tmp_path / "nothing", tmp_path / "o1", steps=16)
    for bad in (0, -5, "16", True):
        with pytest.raises(ValueError, match="steps = .* is not allowed"):
            finetune(run2d, tmp_path / "o2", steps=bad)
    with pytest.raises(ValueError, match="num_envs = 0 is not allowed"):
        finetune(run2d, tmp_path / "o3", steps=16, num_envs=0)
    with pytest.raises(ConfigError, match="sim.cell_size = 0.1 is not allowed"):
        finetune(run2d, tmp_path / "o4", steps=16, sim_overrides=["cell_size=0.1"])
    with pytest.raises(ConfigError, match="opponents contains 'nobody'"):
        finetune(run2d, tmp_path / "o5", steps=16, opponents=["nobody"])
    # a network trained on other observations than the 3D env gives
    ck = load_checkpoint(run2d / "checkpoint.pt")
    ck["net"] = {**ck["net"], "obs_shape": [ck["net"]["obs_shape"][0], 9, 9]}
    (tmp_path / "odd").mkdir()
    torch.save(ck, tmp_path / "odd" / "checkpoint.pt")
    with pytest.raises(ConfigError, match=r"takes observations \(\d+, 9, 9\).*cannot be fine-tuned"):
        finetune(tmp_path / "odd", tmp_path / "o6", steps=16, num_envs=1)
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 7))  # nothing was written
    # a run folder with a checkpoint but no sim settings is not a fine-tuning run
    shutil.copytree(run2d, tmp_path / "plain")
    with pytest.raises(CheckpointError, match="not a 3D fine-tuning run"):
        finetune(run2d, tmp_path / "plain", steps=16)


def test_hc_run_finetunes_with_its_embedded_library(run2d, tmp_path):
    lib = SubPolicyLibrary.from_runs({"a": run2d, "b": run2d}).save(tmp_path / "library.pt")
    hc = tmp_path / "hc2d"
    Trainer(_train_cfg(hc=HCConfig(library=str(lib)), total_steps=16), hc).train(progress=False)
    lib.unlink()  # the fine-tuning needs only the library inside the 2D checkpoint
    out = finetune(hc, tmp_path / "hc3d", steps=ITER, num_envs=2)
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["net"]["n_actions"] == 2 and ck["library"]["names"] == ["a", "b"] and ck["global_step"] == ITER
    with open(out / "progress.csv", newline="") as f:
        assert float(next(csv.DictReader(f))["use_a"]) >= 0.0
    assert load_player(out, None, 0).library is not None


def test_sim3d_finetune_command(tmp_path, capsys):
    from hrlctf.cli import main

    tiny = ["--preset", "tiny", "--steps", "1024", "--no-progress", "--set", "game.map.bank_size=4",
            "--set", "game.max_steps=12", "--set", "ppo.num_envs=8", "--set", "ppo.rollout_steps=16"]
    assert main(["train", *tiny, "--out", str(tmp_path / "2d")]) == 0
    args = ["sim3d-finetune", str(tmp_path / "2d"), "--steps", "32", "--num-envs", "2", "--rollout-steps", "8",
            "--sim", "interaction=decision", "--no-progress", "--out", str(tmp_path / "3d")]
    assert main(args) == 0
    assert "fine-tuned" in capsys.readouterr().out
    with open(tmp_path / "3d" / "progress.csv", newline="") as f:
        assert int(list(csv.DictReader(f))[-1]["global_step"]) == 32
    assert (tmp_path / "3d" / "done.json").exists()
    assert main([*args[:3], "0", *args[4:-1], str(tmp_path / "3d-bad")]) == 2  # --steps 0
    assert "steps" in capsys.readouterr().err
