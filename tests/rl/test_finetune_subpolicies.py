"""Fine-tuning the sub-policies during HC training and adaptation (``hc.finetune``), on the tiny preset."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import load_checkpoint  # noqa: E402
from hrlctf.rl.config import SelfPlayConfig, train_preset  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.policy import load_player  # noqa: E402
from hrlctf.rl.switching import HCConfig  # noqa: E402
from hrlctf.rl.trainer import FT_FIELDS, HC_FIELDS, Trainer  # noqa: E402

#: Log columns that measure wall-clock time (they differ between otherwise identical runs).
TIMING = {"steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s", "time_update_s"}


def _tiny(**over):
    # 12-step games: the 16-step rollouts hold truncations, so the sub-policies' own bootstrap is exercised
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=4", "ppo.rollout_steps=16",
                                                 "ppo.minibatch=32", "game.max_steps=12"])
    return replace(cfg, **over)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("subpolicies")
    runs = {}
    for i, name in enumerate(("attack", "scout")):
        Trainer(_tiny(sub_reward=name, seed=i), root / name).train(progress=False, max_iterations=1)
        runs[name] = root / name
    return SubPolicyLibrary.from_runs(runs).save(root / "library.pt")


def _weights(lib: SubPolicyLibrary) -> list[dict[str, torch.Tensor]]:
    return [{k: v.detach().clone() for k, v in n.state_dict().items()} for n in lib.nets]


def _same(a: list[dict[str, torch.Tensor]], b: list[dict[str, torch.Tensor]]) -> bool:
    return all(torch.equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_act_with_stats_draws_as_act_and_reports_logp_and_value(library):
    lib = SubPolicyLibrary.load(library)
    obs = torch.randint(0, 2, (9, *lib.obs_shape), dtype=torch.uint8)
    opts = torch.tensor([0, 1, 1, 0, 1, 0, 0, 1, 1])
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    a = lib.act(obs, opts, g1)
    b, logp, value = lib.act_with_stats(obs, opts, g2)
    assert torch.equal(a, b) and torch.equal(g1.get_state(), g2.get_state())  # the same draws, the same stream
    with torch.no_grad():
        for k, net in enumerate(lib.nets):
            logits, v = net(obs[opts == k])
            want = torch.log_softmax(logits, -1).gather(1, b[opts == k][:, None]).squeeze(1)
            assert torch.allclose(logp[opts == k], want) and torch.allclose(value[opts == k], v)
            assert torch.allclose(lib.values(obs, opts)[opts == k], v)


def test_finetune_off_keeps_the_subpolicies_and_the_run_as_before(library, tmp_path):
    before = _weights(SubPolicyLibrary.load(library))
    absent = Trainer(_tiny(hc=HCConfig(library=str(library))), tmp_path / "absent")
    absent.train(progress=False, max_iterations=2)
    off = Trainer(_tiny(hc=HCConfig(library=str(library), finetune=False)), tmp_path / "off")
    off.train(progress=False, max_iterations=2)
    assert _same(_weights(absent.hier.library), before) and _same(_weights(off.hier.library), before)
    assert all(not q.requires_grad for n in off.hier.library.nets for q in n.parameters())
    assert _rows(tmp_path / "absent" / "progress.csv") == _rows(tmp_path / "off" / "progress.csv")
    for a, b in zip(absent.net.state_dict().values(), off.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    header = next(csv.reader(open(tmp_path / "off" / "progress.csv")))
    assert header[-5:] == [*HC_FIELDS, "use_attack", "use_scout"] and not set(FT_FIELDS) & set(header)
    assert "sub_optimizer" not in load_checkpoint(tmp_path / "off" / "checkpoint.pt")
    # with fine-tuning on, the rollout draws the same actions and the HC's own update comes first: after one
    # iteration the HC and the logged play are those of the run without it; only the sub-policies moved
    on = Trainer(_tiny(hc=HCConfig(library=str(library), finetune=True)), tmp_path / "on")
    on.train(progress=False, max_iterations=1)
    first = Trainer(_tiny(hc=HCConfig(library=str(library))), None)
    first.train(progress=False, max_iterations=1)
    for a, b in zip(first.net.state_dict().values(), on.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(first.buf_act, on.buf_act) and torch.equal(first.buf_rew, on.buf_rew)
    assert not _same(_weights(on.hier.library), before)


def test_finetune_on_trains_logs_resumes_exactly_and_plays_the_tuned_weights(library, tmp_path):
    before = _weights(SubPolicyLibrary.load(library))
    cfg = replace(_tiny(hc=HCConfig(library=str(library), finetune=True, finetune_lr=1e-3)), checkpoint_every=1,
                  total_steps=10**6)
    straight = Trainer(cfg, tmp_path / "a")
    assert straight.sub_opt.param_groups[0]["lr"] == 1e-3
    rows = straight.train(progress=False, max_iterations=3)
    tuned = _weights(straight.hier.library)
    assert not any(torch.equal(x[k], y[k]) for x, y in zip(tuned, before, strict=True) for k in x)
    assert (straight.buf_sub_boot != 0).any()  # truncations bootstrapped from the sub-policies' own critics
    for r in rows:
        for f in FT_FIELDS:
            assert r[f] == r[f], f  # logged, not NaN
        assert r["sub_entropy"] > 0 and r["sub_value_loss"] >= 0
    header = next(csv.reader(open(tmp_path / "a" / "progress.csv")))
    assert header[-len(FT_FIELDS):] == list(FT_FIELDS)
    # kill and resume: the same rows, HC, sub-policies and optimiser states as the straight run
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=1)
    library.rename(library.with_suffix(".gone"))  # resuming needs only what the checkpoint embeds
    try:
        again = Trainer.resume(tmp_path / "b")
    finally:
        library.with_suffix(".gone").rename(library)
    again.train(progress=False, max_iterations=2)
    assert _rows(tmp_path / "a" / "progress.csv") == _rows(tmp_path / "b" / "progress.csv")
    for a, b in zip(straight.net.state_dict().values(), again.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert _same(_weights(again.hier.library), tuned)
    sa, sb = straight.sub_opt.state_dict()["state"], again.sub_opt.state_dict()["state"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])
    # the checkpoint embeds the tuned weights (not the library file's), and a player plays with them
    ck = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert "sub_optimizer" in ck
    assert _same([p["model"] for p in ck["library"]["policies"]], tuned)
    player = load_player(tmp_path / "a", None, 0)
    assert _same(_weights(player.library), tuned)


def test_bad_finetune_settings_are_refused(library):
    with pytest.raises(ConfigError, match="hc.finetune "):
        HCConfig(library="x.pt", finetune="yes").validate()
    with pytest.raises(ConfigError, match="hc.finetune_lr"):
        HCConfig(library="x.pt", finetune=True, finetune_lr=-1.0).validate()
    with pytest.raises(ConfigError, match="hc.finetune_lr"):
        HCConfig(library="x.pt", finetune=True, finetune_lr=True).validate()
    with pytest.raises(ConfigError, match="hc.finetune = true .* hc.library"):
        HCConfig(finetune=True).validate()
    with pytest.raises(ConfigError, match="hc.deterministic_subpolicies"):
        HCConfig(library="x.pt", finetune=True, deterministic_subpolicies=True).validate()
    with pytest.raises(ConfigError, match="hc.finetune"):
        apply_overrides(train_preset("tiny"), ["hc.finetune=1"])
    with pytest.raises(ConfigError, match="self_play.weight"):
        Trainer(_tiny(hc=HCConfig(library=str(library), finetune=True), self_play=SelfPlayConfig(weight=0.5)), None)


def test_tiny_reproduction_with_the_finetuned_method(tmp_path):
    pytest.importorskip("scipy")
    from hrlctf.experiments.reproduce import DEFAULT_METHODS, reproduce, scale_config, source_config

    assert scale_config("tiny").methods == DEFAULT_METHODS == ("confidence", "fixed", "ppo")
    with pytest.raises(ConfigError, match="no source runs"):
        source_config(scale_config("tiny"), "confidence-ft", tmp_path / "library.pt", 0)
    cfg = scale_config("tiny", targets=("weak",), methods=("confidence", "confidence-ft"), replicates=1)
    rep = reproduce(cfg, tmp_path / "r", log=lambda _: None)
    out = tmp_path / "r"
    assert sorted(p.name for p in (out / "source").iterdir()) == ["confidence-r0"]  # the HC's source, shared
    ft = out / "adapt" / "confidence-ft" / "weak" / "r0"
    assert json.loads((ft / "done.json").read_text())["source"] == str(out / "source" / "confidence-r0")
    assert "finetune = true" in (ft / "config.toml").read_text()
    assert "finetune = false" in (out / "adapt" / "confidence" / "weak" / "r0" / "config.toml").read_text()
    ft_rows = list(csv.DictReader(open(ft / "progress.csv")))
    assert ft_rows and all(r["sub_policy_loss"] not in ("", "nan") for r in ft_rows)
    row = rep["rows"][0]
    assert row["target"] == "weak" and row["confidence"]["replicates"] == row["confidence-ft"]["replicates"] == 1
    table = (out / "report" / "table.md").read_text()
    assert "Confidence HC δ" in table and "Confidence HC + fine-tuned subs δ" in table and "| Weak | - |" in table
    with open(out / "report" / "table.csv") as f:
        head, line = f.read().splitlines()
    assert "confidence-ft_delta" in head.split(",") and len(head.split(",")) == len(line.split(","))
    assert (out / "report" / "fig4_5_delta_heatmaps.png").exists()


def test_finetune_with_after_death_team_values_the_dead_by_their_teammates(library, tmp_path):
    cfg = apply_overrides(_tiny(hc=HCConfig(library=str(library), finetune=True)), [
        "game.blue.n_ground=2", "game.red.n_ground=2", "game.territory_bias=2.0", 'opponents=["astar"]',
        'ppo.after_death="team"'])
    tr = Trainer(cfg, None)
    rows = tr.train(progress=False, max_iterations=2)
    assert all(r["sub_value_loss"] == r["sub_value_loss"] for r in rows)
    alive = tr.buf_mask.numpy().reshape(cfg.ppo.rollout_steps, cfg.ppo.num_envs, 2)
    sub_val = tr.buf_sub_val.numpy().reshape(alive.shape)
    one_dead = alive.sum(2) == 1
    assert one_dead.any(), "the rollout must hold a game with one of the two blue units dead"
    living = np.where(alive, sub_val, 0.0).sum(2)
    np.testing.assert_allclose(sub_val[one_dead], np.repeat(living[one_dead][:, None], 2, 1), rtol=1e-5)
