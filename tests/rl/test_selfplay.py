"""Self-play against frozen past snapshots of the learner (``TrainConfig.self_play``), on the tiny preset."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402
from hrlctf.envs.vector import CTFVectorEnv  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hrlctf.rl.config import SelfPlayConfig, train_preset  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.networks import build_network  # noqa: E402
from hrlctf.rl.policy import PolicyPlayer  # noqa: E402
from hrlctf.rl.switching import HCConfig  # noqa: E402
from hrlctf.rl.trainer import CSV_FIELDS, EST_FIELDS, Trainer  # noqa: E402

TIMING = {"steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s", "time_update_s"}


def tiny(*overrides: str, **top) -> object:
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=8", "ppo.rollout_steps=16",
                                                 "ppo.minibatch=64", *overrides])
    return replace(cfg, **top)


def finished_opponents(tr: Trainer) -> tuple[list[str], list[str]]:
    """Spy on the trainer's env: (the opponents of finished episodes, the opponents drawn for new ones)."""
    ended: list[str] = []
    drawn: list[str] = list(tr.base.opponent.current_names())
    step = tr.env.step

    def spy(actions):
        out = step(actions)
        info = out[4]
        ended.extend(info.get("final_opponent", ()))
        drawn.extend(tr.base.opponent.current_names()[info["final_idx"]])  # same-step autoreset: the next episode
        return out

    tr.env.step = spy
    return ended, drawn


def rows(p: Path) -> list[dict[str, str]]:
    with open(p / "progress.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_weight_one_plays_only_past_selves_and_logs_win_self(tmp_path):
    cfg = tiny("self_play.weight=1.0", "self_play.snapshot_every=1")
    tr = Trainer(cfg, tmp_path / "run")
    ended, _ = finished_opponents(tr)
    tr.train(progress=False, max_iterations=3)
    assert len(ended) > 10 and set(ended) == {"self"}
    with open(tmp_path / "run" / "progress.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == (*CSV_FIELDS, "win_stay", "win_self", *EST_FIELDS)
    for r in rows(tmp_path / "run"):
        assert r["win_stay"] == "nan" and r["win_self"] == r["win_rate"]  # every game against a snapshot
    assert tr.self_play.pool.tags == [0, 1, 2, 3]  # the initial network, then one per iteration


def test_weight_half_draws_self_in_half_the_episodes_and_forwards_only_its_games():
    cfg = tiny("self_play.weight=0.5", "ppo.num_envs=32", "game.max_steps=8")
    tr = Trainer(cfg, None)
    ended, drawn = finished_opponents(tr)
    calls: list[int] = []
    net0 = tr.self_play.pool.net(0)
    net0.register_forward_hook(lambda m, inp, out: calls.append(inp[0].shape[0]))
    orig_act = tr.base.opponent.act
    active: list[int] = []

    def count(state):
        active.append(int(((tr.base.opponent.current_names() == "self") & ~state.done).sum()))
        return orig_act(state)

    tr.base.opponent.act = count
    for _ in range(8):
        tr.collect()
    n = len(drawn)
    share = sum(d == "self" for d in drawn) / n
    assert n >= 300 and abs(share - 0.5) <= 4 * math.sqrt(0.25 / n), (share, n)  # 4 binomial sd
    assert set(ended) == {"self", "stay"}
    # one forward of the (single) snapshot per step that has snapshot games, over exactly those games' agents
    assert calls == [a * tr.n_agents for a in active if a]


def test_the_snapshot_opponent_plays_the_frozen_weights_until_the_next_snapshot():
    cfg = tiny("self_play.weight=1.0", "self_play.pool_size=1", "self_play.deterministic=true", "game.max_steps=12")
    tr = Trainer(cfg, None)
    sp = tr.self_play

    def reference(tag: int) -> PolicyPlayer:  # a PolicyPlayer from the snapshot's weights, built from scratch
        net = build_network(cfg.net, tr.obs_shape, tr.n_outputs)
        net.load_state_dict(sp.pool.state_dict()["snapshots"][str(tag)])
        return PolicyPlayer(net, cfg, cfg.game, 1, deterministic=True)

    initial = {k: v.clone() for k, v in tr.net.state_dict().items()}
    refs = {0: reference(0)}
    orig_act = tr.base.opponent.act
    checked = differ = 0

    def compare(state):
        nonlocal checked, differ
        got = orig_act(state)
        want = {tag: ref.act(state) for tag, ref in refs.items()}  # every reference sees every step
        for i, tag in enumerate(sp.opponent.current):
            np.testing.assert_array_equal(got[i], want[int(tag)][i])
            checked += 1
        old, *new = want.values()
        differ += sum(int((old != w).any()) for w in new)
        return got

    tr.base.opponent.act = compare
    tr.collect()
    with torch.no_grad():  # the learner changes; the opponent must not
        for p in tr.net.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    tr.collect()
    assert (sp.opponent.current == 0).all() and sp.pool.tags == [0]
    for k, v in sp.pool.state_dict()["snapshots"]["0"].items():
        assert torch.equal(v, initial[k]), k
    tag = cfg.self_play.snapshot_every
    assert sp.after_iteration(tr.net, tag)  # the next snapshot: each game switches at its next episode
    refs[tag] = reference(tag)
    assert sp.pool.tags == [tag] and sp.pool.kept == [0, tag]  # 0 stays playable until its last episode ends
    tr.collect()
    tr.collect()
    assert checked == 4 * cfg.ppo.rollout_steps * cfg.ppo.num_envs and differ > 0
    assert (sp.opponent.current == tag).all()  # every game restarted (12-step games) ...
    assert sp.pool.kept == [tag]  # ... and snapshot 0 was dropped


def test_the_pool_keeps_the_newest_pool_size_snapshots_every_snapshot_every_iterations():
    cfg = tiny("self_play.weight=0.5", "self_play.snapshot_every=2", "self_play.pool_size=2", "ppo.num_envs=4")
    tr = Trainer(cfg, None)
    taken = {0: {k: v.clone() for k, v in tr.net.state_dict().items()}}
    for it in range(1, 8):
        tr.iterate()
        if it % 2 == 0:
            taken[it] = {k: v.clone() for k, v in tr.net.state_dict().items()}
        want = [t for t in range(0, it + 1, 2)][-2:]
        assert tr.self_play.pool.tags == want, it
        assert set(tr.self_play.pool.kept) <= set(want) | set(tr.self_play.opponent.current.tolist())
    snaps = tr.self_play.state_dict()["snapshots"]
    for t in tr.self_play.pool.kept:
        for k, v in snaps[str(t)].items():
            assert v.device.type == "cpu" and torch.equal(v, taken[t][k]), (t, k)
    assert not torch.equal(snaps["6"]["actor.weight"], taken[0]["actor.weight"])


def trace(tr: Trainer) -> list[tuple[torch.Tensor, ...]]:
    """Every call of the snapshot player's network from now on: (input frames, logits, the HC's options before)."""
    log: list[tuple[torch.Tensor, ...]] = []
    player = tr.self_play.opponent.player

    def hook(module, inp, out):
        opts = player.hier.options.clone() if player.hier is not None else torch.zeros(0)
        log.append((inp[0].clone(), out[0].clone(), opts))

    tr.self_play.opponent._dispatch.register_forward_hook(hook)
    return log


def same_trace(a: list[tuple[torch.Tensor, ...]], b: list[tuple[torch.Tensor, ...]]) -> None:
    assert len(a) == len(b) > 0
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert all(torch.equal(u, v) for u, v in zip(x, y, strict=True)), f"call {k} after the resume differs"


@pytest.mark.parametrize("fog", [False, True], ids=["full", "fog"])
def test_self_play_resume_is_exact(tmp_path, fog):
    # fog: short sight, so the observations depend on the episode's memory of what was seen
    over = ["game.obs.full=false", "game.obs.fog_memory=true", "game.blue.ground.vision=1.5",
            "game.red.ground.vision=1.5"] if fog else []
    # 15-step rollouts: the checkpoint falls mid-way through the frame stack's ring
    cfg = tiny("self_play.weight=0.5", "self_play.snapshot_every=1", "self_play.pool_size=2", "ppo.num_envs=4",
               "ppo.rollout_steps=15", *over, frame_stack=2, total_steps=10**6, checkpoint_every=3)
    straight = Trainer(cfg, tmp_path / "a")
    log_a = trace(straight)
    straight.train(progress=False, max_iterations=3)
    after_three = len(log_a)
    straight.train(progress=False, max_iterations=2)
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=3)  # checkpoint after iteration 3: snapshot 1 has left the pool
    ck = tmp_path / "b" / "checkpoint.pt"
    saved = load_checkpoint(ck)
    assert saved["self_play"]["tags"] == [2, 3]
    at_three = ck.read_bytes()
    run.train(progress=False, max_iterations=1)  # iteration 4 is logged, then the process dies
    ck.write_bytes(at_three)
    again = Trainer.resume(tmp_path / "b")
    assert again.iteration == 3 and again.self_play.pool.tags == [2, 3]
    log_b = trace(again)
    again.train(progress=False, max_iterations=2)
    # the snapshots saw the same frames (frame stack, fog memory) and gave the same logits at every step
    same_trace(log_a[after_three:], log_b)
    for (k, a), b in zip(straight.net.state_dict().items(), again.net.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert straight.self_play.pool.kept == again.self_play.pool.kept
    for t in straight.self_play.pool.kept:
        for k, v in straight.self_play.pool.net(t).state_dict().items():
            assert torch.equal(v, again.self_play.pool.net(t).state_dict()[k]), (t, k)
    a, b = rows(tmp_path / "a"), rows(tmp_path / "b")
    assert len(a) == 5 and a == b
    assert any(r["win_self"] != "nan" for r in a)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("subpolicies")
    runs = {}
    for i, name in enumerate(("attack", "scout")):
        Trainer(tiny("ppo.num_envs=4", sub_reward=name, seed=i), root / name).train(progress=False, max_iterations=1)
        runs[name] = root / name
    return SubPolicyLibrary.from_runs(runs).save(root / "library.pt")


def test_hc_self_play_plays_hc_snapshots_and_resumes_exactly(library, tmp_path):
    cfg = tiny("self_play.weight=0.7", "self_play.snapshot_every=1", "ppo.num_envs=4",
               hc=HCConfig(library=str(library)), total_steps=10**6, checkpoint_every=2)
    straight = Trainer(cfg, tmp_path / "a")
    assert straight.self_play.pool.n_actions == 2  # the snapshots are controllers over the run's library
    assert straight.self_play.opponent.player.library is straight.hier.library
    log_a = trace(straight)
    straight.train(progress=False, max_iterations=2)
    after_two = len(log_a)
    straight.train(progress=False, max_iterations=1)
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=2)
    again = Trainer.resume(tmp_path / "b")
    log_b = trace(again)
    again.train(progress=False, max_iterations=1)
    same_trace(log_a[after_two:], log_b)  # frames, HC logits and the options the controller held
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    assert any(r["win_self"] != "nan" for r in rows(tmp_path / "a"))


def test_bad_self_play_settings_are_refused_naming_the_field(tmp_path):
    base = train_preset("tiny")
    for item, field in [("self_play.weight=-0.1", "self_play.weight"), ("self_play.weight=1.5", "self_play.weight"),
                        ('self_play.weight="half"', "self_play.weight"),
                        ("self_play.snapshot_every=0", "self_play.snapshot_every"),
                        ("self_play.pool_size=0", "self_play.pool_size"),
                        ("self_play.pool_size=2.5", "self_play.pool_size"),
                        ("self_play.deterministic=1", "self_play.deterministic"),
                        ("self_play.nosuch=1", "self_play.nosuch")]:
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            apply_overrides(base, [item])
    with pytest.raises(ConfigError, match=r"self_play\.weight = 2 .*\[0, 1\]"):
        SelfPlayConfig(weight=2).validate("self_play")
    with pytest.raises(ConfigError, match=r"self_play\.deterministic"):
        replace(base, self_play=SelfPlayConfig(weight=0.5, deterministic="yes"))
    cfg = tiny("self_play.weight=0.5", "ppo.num_envs=2")
    env = CTFVectorEnv(cfg.game, num_envs=2, team="blue", opponent="stay")
    with pytest.raises(ConfigError, match=r"self_play\.weight = 0\.5 needs the trainer's own"):
        Trainer(cfg, None, env=env)
    # a checkpoint of a run without self-play cannot feed one with it
    Trainer(tiny("ppo.num_envs=2", total_steps=32), tmp_path / "plain").train(progress=False)
    with pytest.raises(CheckpointError, match="no self-play snapshots"):
        Trainer(cfg, None).load_state_dict(load_checkpoint(tmp_path / "plain" / "checkpoint.pt"))
    assert cfg.self_play.enabled and not base.self_play.enabled  # off by default


def test_cli_trains_and_resumes_with_self_play(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--preset", "tiny", "--steps", "2048", "--out", str(out), "--no-progress",
                 "--set", "self_play.weight=0.5", "--set", "self_play.snapshot_every=1",
                 "--set", "game.map.bank_size=8"]) == 0
    text = (out / "config.toml").read_text()
    assert "[self_play]" in text and "weight = 0.5" in text
    assert load_checkpoint(out / "checkpoint.pt")["self_play"]["tags"] == [0, 1, 2]
    assert main(["train", "--out", str(out), "--resume", "--steps", "3072", "--no-progress"]) == 0
    assert "resuming" in capsys.readouterr().out
    got = rows(out)
    assert len(got) == 3 and "win_self" in got[0] and any(r["win_self"] != "nan" for r in got)
