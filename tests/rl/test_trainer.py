"""The PPO trainer end to end: learning on a tiny game, checkpoints, exact resume, evaluation, CLI."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.evaluate import evaluate, wilson_interval  # noqa: E402
from hrlctf.rl.policy import load_player  # noqa: E402
from hrlctf.rl.trainer import CSV_FIELDS, EST_FIELDS, Trainer  # noqa: E402

TIMING = {"steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s", "time_update_s"}


def tiny(**ppo) -> object:
    cfg = train_preset("tiny")
    cfg = apply_overrides(cfg, ["game.map.bank_size=16"])
    if ppo:
        cfg = replace(cfg, ppo=replace(cfg.ppo, **ppo))
    return cfg


def test_policy_learns_to_capture_on_a_tiny_map():
    torch.set_num_threads(2)
    cfg = replace(tiny(), total_steps=60 * 1024)  # ~60k game steps, ~10 s on 2 cores
    tr = Trainer(cfg, None)
    rows = tr.train(progress=False)
    first = np.nanmean([r["win_rate"] for r in rows[:3]])
    last = np.nanmean([r["win_rate"] for r in rows[-6:]])
    # each mean covers >= 150 episodes: a rise of 0.3 is far outside their sampling noise (sd < 0.05)
    assert last >= 0.5 and last >= first + 0.3, (first, last)


def test_checkpoint_resume_is_exact(tmp_path):
    cfg = replace(tiny(num_envs=4, rollout_steps=16, minibatch=64), frame_stack=2, total_steps=10**6,
                  checkpoint_every=2)
    straight = Trainer(cfg, tmp_path / "a")
    straight.train(progress=False, max_iterations=4)
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=2)  # checkpoint after iteration 2
    ck = tmp_path / "b" / "checkpoint.pt"
    at_two = ck.read_bytes()
    run.train(progress=False, max_iterations=1)  # iteration 3 is logged ...
    ck.write_bytes(at_two)  # ... and the process dies before its checkpoint lands
    again = Trainer.resume(tmp_path / "b")
    assert again.iteration == 2
    again.train(progress=False, max_iterations=2)
    for (k, a), b in zip(straight.net.state_dict().items(), again.net.state_dict().values(), strict=True):
        assert torch.equal(a, b), k

    def rows(p: Path) -> list[dict[str, str]]:
        with open(p / "progress.csv", newline="") as f:
            return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]

    assert len(rows(tmp_path / "a")) == 4
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    with open(tmp_path / "a" / "progress.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == (*CSV_FIELDS, "win_stay", *EST_FIELDS)  # win rate per opponent
    for r in rows(tmp_path / "a"):
        assert r["win_stay"] == r["win_rate"]  # one opponent: its win rate is the rollout's


def test_bad_checkpoints_are_refused(tmp_path):
    cfg = replace(tiny(num_envs=2, rollout_steps=8, minibatch=16), total_steps=16)
    tr = Trainer(cfg, tmp_path / "run")
    tr.train(progress=False)
    ck = tmp_path / "run" / "checkpoint.pt"
    data = ck.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    other = replace(cfg, net=replace(cfg.net, hidden=64))
    t2 = Trainer(other, None)
    with pytest.raises(CheckpointError, match="does not fit"):
        t2.load_state_dict(load_checkpoint(ck))
    wide = replace(cfg, frame_stack=2)
    t3 = Trainer(wide, None)
    with pytest.raises(CheckpointError, match="does not match"):
        t3.load_state_dict(load_checkpoint(ck))


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="ppo.lr"):
        apply_overrides(train_preset("tiny"), ["ppo.lr=-1"])
    with pytest.raises(ConfigError, match="opponents"):
        apply_overrides(train_preset("tiny"), ["opponents=['nosuch']"])
    with pytest.raises(ConfigError, match="per-agent"):
        apply_overrides(train_preset("tiny"), ['game.obs.mode="team"'])
    with pytest.raises(ConfigError, match="ppo.after_death"):
        apply_overrides(train_preset("tiny"), ['ppo.after_death="respawn"'])
    with pytest.raises(ConfigError, match="shaping.dead"):
        apply_overrides(train_preset("tiny"), ['shaping.dead="ghost"'])


def test_wilson_interval_and_evaluation(tmp_path):
    lo, hi = wilson_interval(90, 100)
    assert lo == pytest.approx(0.8256, abs=1e-3) and hi == pytest.approx(0.9448, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    cfg = replace(tiny(num_envs=2, rollout_steps=8, minibatch=16), total_steps=16)
    Trainer(cfg, tmp_path / "run").train(progress=False)
    rows = evaluate(lambda c, t: load_player(tmp_path / "run", c, t), cfg.game, ["stay", "random"], 30)
    for r in rows:
        assert r["games"] == 30 and r["win"] + r["draw"] + r["loss"] == pytest.approx(1.0)
        assert r["win_lo"] <= r["win"] <= r["win_hi"]


def test_cli_train_eval_play_and_resume(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["train", "--preset", "tiny", "--steps", "2048", "--out", str(out), "--no-progress",
            "--set", "game.map.bank_size=8"]
    assert main(args) == 0
    assert (out / "checkpoint.pt").exists() and (out / "config.toml").exists() and (out / "meta.json").exists()
    assert main(args) == 2  # refuses to overwrite a run
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", "--out", str(out), "--resume", "--steps", "3072", "--no-progress"]) == 0
    assert "resuming" in capsys.readouterr().out
    assert "total_steps = 3072" in (out / "config.toml").read_text()
    assert main(["eval", str(out), "--opponents", "stay,random", "--games", "20"]) == 0
    text = capsys.readouterr().out
    assert "| stay | 20 |" in text and (out / "eval.md").exists() and (out / "eval.json").exists()
    sampled = (out / "eval.json").read_text()
    assert main(["eval", str(out), "--opponents", "stay,random", "--games", "20", "--deterministic"]) == 0
    assert "most likely actions" in capsys.readouterr().out
    assert json.loads((out / "eval-deterministic.json").read_text())[0]["games"] == 20
    assert (out / "eval.json").read_text() == sampled, "the greedy evaluation keeps the sampled one's files"
    gif = tmp_path / "m.gif"
    assert main(["play", "--preset", "tiny", "--blue", str(out), "--red", "stay", "--out", str(gif),
                 "--set", "map.bank_size=8"]) == 0
    assert gif.exists()
    assert main(["eval", str(tmp_path / "nope"), "--games", "2"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_truncated_games_bootstrap_from_their_final_value_and_terminations_do_not():
    cfg = apply_overrides(tiny(num_envs=8, rollout_steps=15), ["game.max_steps=5"])
    tr = Trainer(cfg, None)
    with torch.no_grad():  # a critic that says 5 everywhere
        tr.net.critic.weight.zero_()
        tr.net.critic.bias.fill_(5.0)
    seen = []
    step = tr.env.step

    def spy(actions):
        out = step(actions)
        # terminated, truncated, env reward, and whether blue's unit died in the step
        seen.append((out[2].copy(), out[3].copy(), out[1].copy(), out[4]["died"][:, 0].copy()))
        return out

    tr.env.step = spy
    tr.collect()
    term = np.stack([s[0] for s in seen])  # (T, N): one agent per game in the tiny game
    trunc = np.stack([s[1] for s in seen])
    env_rew = np.stack([s[2][:, 0] for s in seen])
    assert trunc.any() and term.any(), "the rollout must contain both kinds of ends"
    died = np.stack([s[3] for s in seen])
    rew = tr.buf_rew.numpy()
    alive_end = tr.buf_mask.numpy() & ~died
    expect = env_rew + np.where(trunc & alive_end, cfg.ppo.gamma * 5.0, 0.0)
    np.testing.assert_allclose(rew, expect, atol=1e-5)
    assert (tr.buf_done.numpy().astype(bool)[term | trunc]).all()


def test_tensorboard_logs_are_written(tmp_path):
    cfg = replace(tiny(num_envs=2, rollout_steps=8, minibatch=16), total_steps=32, tensorboard=True)
    Trainer(cfg, tmp_path / "run").train(progress=False)
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))


def test_weighted_and_aliased_opponents_get_filled_win_columns(tmp_path):
    # case, weight and alias, as make_opponent takes them
    cfg = replace(tiny(num_envs=8, rollout_steps=32), opponents=("Random:3", "defense"))
    tr = Trainer(cfg, tmp_path / "w")
    rows = tr.train(progress=False, max_iterations=3)
    assert "win_random" in tr.fields and "win_defend" in tr.fields
    assert not any(f.startswith("win_random:") or f == "win_defense" for f in tr.fields)
    filled = [r for r in rows if not math.isnan(r["win_random"])]
    assert filled and all(0.0 <= r["win_random"] <= 1.0 for r in filled)


def test_bad_opponent_entries_are_refused():
    for bad in ("nobody", "random:x"):
        with pytest.raises(ConfigError, match="opponents contains"):
            replace(tiny(), opponents=(bad,))


def _fights(after_death: str) -> Trainer:
    """3 v 3 on a 9x9 map against A*, 12-step games: deaths, captures and truncations in one rollout."""
    cfg = apply_overrides(tiny(num_envs=16, rollout_steps=24), [
        "game.map.height=9", "game.map.width=9", "game.blue.n_ground=3", "game.red.n_ground=3",
        "game.territory_bias=2.0", "game.max_steps=12", 'opponents=["astar"]', f'ppo.after_death="{after_death}"'])
    return Trainer(cfg, None)


def _spy(tr: Trainer) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    seen: list = []
    step = tr.env.step

    def spy(actions):
        out = step(actions)  # truncated, env reward (N, agents), died (N, agents), game over
        seen.append((out[3].copy(), out[1].copy(), out[4]["died"][:, tr.base.agents].copy(), out[2] | out[3]))
        return out

    tr.env.step = spy
    return seen


def test_after_death_team_values_the_dead_by_their_living_teammates():
    tr = _fights("team")
    with torch.no_grad():  # a critic that says 5 everywhere
        tr.net.critic.weight.zero_()
        tr.net.critic.bias.fill_(5.0)
    seen = _spy(tr)
    tr.collect()
    t_len, n, a_n = len(seen), tr.cfg.ppo.num_envs, tr.n_agents
    trunc = np.stack([s[0] for s in seen])
    env_rew = np.stack([s[1] for s in seen])
    over = np.stack([s[3] for s in seen])
    alive = tr.buf_mask.numpy().reshape(t_len, n, a_n)
    dead_running = ~alive & ~over[:, :, None]
    assert dead_running.any() and trunc.any(), "the rollout must hold dead agents in running games and truncations"
    # a death is no longer the end of a stream: every agent of a game ends exactly when its game does
    done = tr.buf_done.numpy().reshape(t_len, n, a_n).astype(bool)
    np.testing.assert_array_equal(done, np.repeat(over[:, :, None], a_n, 2))
    # the dead keep the team's rewards, and a truncation bootstraps every agent, dead or alive, from the living
    # agents' value (5): a dead agent of a truncated game gets gamma * 5 like its living teammates
    rew = tr.buf_rew.numpy().reshape(t_len, n, a_n)
    survivors = np.stack([(alive[t] & ~seen[t][2]).any(1) for t in range(t_len)])
    expect = env_rew + np.where((trunc & survivors)[:, :, None], tr.cfg.ppo.gamma * 5.0, 0.0)
    np.testing.assert_allclose(rew, expect, atol=1e-5)


def test_after_death_team_gives_the_dead_their_teammates_mean_value_and_end_cuts_the_stream():
    tr = _fights("team")
    tr.collect()
    t_len, n, a_n = tr.cfg.ppo.rollout_steps, tr.cfg.ppo.num_envs, tr.n_agents
    val = tr.buf_val.numpy().reshape(t_len, n, a_n)
    alive = tr.buf_mask.numpy().reshape(t_len, n, a_n)
    some = alive.any(2, keepdims=True) & ~alive
    mean = (val * alive).sum(2, keepdims=True) / np.maximum(alive.sum(2, keepdims=True), 1)
    assert some.any()
    np.testing.assert_allclose(np.broadcast_to(mean, val.shape)[some], val[some], rtol=1e-5)
    end = _fights("end")
    seen = _spy(end)
    end.collect()
    died = np.stack([s[2] for s in seen])
    over = np.stack([s[3] for s in seen])
    done = end.buf_done.numpy().reshape(t_len, n, a_n).astype(bool)
    np.testing.assert_array_equal(done, died | over[:, :, None])
    assert (died & ~over[:, :, None]).any()


@pytest.mark.parametrize("dead", ["auto", "zero", "team"])
def test_dead_agents_potential_follows_shaping_dead(dead):
    tr = _fights("team")
    shaping = replace(tr.cfg.shaping, attack=1.0, dead=dead)
    st = tr.base.state.copy()
    st.alive[0, tr.base.agents[0]] = False  # agent 0 of game 0 is dead, its teammates alive
    phi = tr._potential(st, shaping)
    want = phi[0, 1:].mean() if dead in ("auto", "team") else 0.0
    assert phi[0, 0] == pytest.approx(want) and phi[0, 1] < 0.0


def test_every_training_preset_builds_and_round_trips_through_toml(tmp_path):
    from hrlctf.game.config import dump_toml, load_toml
    from hrlctf.rl.config import TRAIN_PRESETS, TrainConfig

    for name in TRAIN_PRESETS:
        cfg = train_preset(name)
        path = tmp_path / f"{name}.toml"
        path.write_text(dump_toml(cfg))
        assert load_toml(path, base=TrainConfig()) == cfg, name
    tuned = train_preset("thesis-tuned")
    assert tuned.ppo.after_death == "team" and tuned.game.rewards.death == -0.25
    assert tuned.game.map == train_preset("thesis").game.map  # the thesis game, only the training reward differs
