"""Sub-policies with one shared encoder (thesis §4.1): round-robin multi-task PPO, exact resume, the library."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.networks import ENCODER_PARTS, encoders_equal, encoders_tied  # noqa: E402
from hrlctf.rl.shared_encoder import GROUP_FILE, SharedEncoderTraining  # noqa: E402
from hrlctf.rl.switching import HCConfig  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

SUBS = {"attack": ("patrol",), "scout": ("patrol",), "defend": ("astar",)}


def _cfgs(**over):
    base = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=4", "ppo.rollout_steps=16",
                                                  "ppo.minibatch=32", "net.width=8", "net.hidden=32"])
    return {name: replace(base, sub_reward=name, opponents=opp, seed=10 + i, **over)
            for i, (name, opp) in enumerate(SUBS.items())}


def _params(net, parts):
    return [p for part in parts for p in getattr(net, part).parameters()]


def test_trained_subpolicies_share_encoder_tensors_and_keep_own_heads(tmp_path):
    g = SharedEncoderTraining(_cfgs(total_steps=64 * 3), tmp_path)
    before = [p.detach().clone() for p in _params(g.nets[0], ENCODER_PARTS)]
    assert g.train() == 3 and g.done()
    nets = g.nets
    assert encoders_tied(nets)
    for net in nets[1:]:  # the same tensors, not copies
        assert all(a is b for a, b in zip(_params(net, ENCODER_PARTS), _params(nets[0], ENCODER_PARTS), strict=True))
    after = _params(nets[0], ENCODER_PARTS)
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))  # the encoder trained
    heads = [torch.cat([p.flatten() for p in _params(n, ("actor", "critic"))]) for n in nets]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not torch.equal(heads[i], heads[j])
    # each Adam holds its head and the one encoder: no parameter twice, the encoder's ids in all three
    enc = {id(p) for p in after}
    for tr in g.trainers.values():
        ids = [id(p) for grp in tr.opt.param_groups for p in grp["params"]]
        assert len(ids) == len(set(ids)) and enc <= set(ids)
    # the run folders are ordinary sub-policy runs; their saved encoders are equal
    lib = SubPolicyLibrary.from_runs({n: tmp_path / n for n in SUBS}, shared_encoder=True)
    assert lib.shared_encoder and encoders_tied(lib.nets)
    assert not SubPolicyLibrary.from_runs({n: tmp_path / n for n in SUBS}).shared_encoder


def test_resume_is_exact_and_reties_the_encoder(tmp_path):
    cfgs = _cfgs(total_steps=64 * 4, checkpoint_every=2)
    full = SharedEncoderTraining(cfgs, tmp_path / "full")
    full.train()
    part = SharedEncoderTraining(cfgs, tmp_path / "cut")
    part.train(max_rounds=2)
    del part  # "killed" after the checkpoint of round 2
    resumed = SharedEncoderTraining(cfgs, tmp_path / "cut")
    assert resumed.round == 2 and encoders_tied(resumed.nets)
    resumed.train()
    for name in SUBS:
        a, b = full.trainers[name], resumed.trainers[name]
        assert a.global_step == b.global_step
        sa, sb = a.net.state_dict(), b.net.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
        ra = (tmp_path / "full" / name / "progress.csv").read_text().splitlines()
        rb = (tmp_path / "cut" / name / "progress.csv").read_text().splitlines()
        assert [r.split(",")[:8] for r in ra] == [r.split(",")[:8] for r in rb]  # the logged play, row for row


def test_group_file_of_other_subpolicies_or_broken_tie_is_refused(tmp_path):
    cfgs = _cfgs(total_steps=64)
    SharedEncoderTraining(cfgs, tmp_path).train()
    with pytest.raises(CheckpointError, match="trains sub-policies"):
        SharedEncoderTraining({k: cfgs[k] for k in ("attack", "scout")}, tmp_path)
    data = torch.load(tmp_path / GROUP_FILE, weights_only=False)
    key = next(k for k in data["runs"]["scout"]["model"] if k.startswith("dense"))
    model = data["runs"]["scout"]["model"]  # tied tensors are saved once: replace, do not add in place
    model[key] = model[key] + 1.0
    from hrlctf.rl.checkpoint import save_checkpoint

    save_checkpoint(data, tmp_path / GROUP_FILE)
    with pytest.raises(CheckpointError, match="encoders differ"):
        SharedEncoderTraining(cfgs, tmp_path)
    with pytest.raises(ConfigError, match="one network config"):
        SharedEncoderTraining({**cfgs, "scout": replace(cfgs["scout"], net=replace(cfgs["scout"].net, width=4))},
                              tmp_path / "other")


def test_library_round_trips_and_encodes_once(tmp_path):
    g = SharedEncoderTraining(_cfgs(total_steps=64), tmp_path)
    g.train()
    lib = SubPolicyLibrary.from_runs({n: tmp_path / n for n in SUBS}, shared_encoder=True)
    back = SubPolicyLibrary.load(lib.save(tmp_path / "library.pt"))
    assert back.shared_encoder and encoders_tied(back.nets) and encoders_equal(back.nets + lib.nets)
    for a, b in zip(lib.nets, back.nets, strict=True):
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    separate = SubPolicyLibrary.from_runs({n: tmp_path / n for n in SUBS})
    obs = torch.randint(0, 2, (64, *lib.obs_shape), dtype=torch.uint8)
    options = torch.arange(64) % 3
    calls = []
    hook = back.nets[0].pre.register_forward_hook(lambda *a: calls.append(1))
    acts = back.act_with_stats(obs, options, torch.Generator().manual_seed(0))
    hook.remove()
    assert len(calls) == 1  # one encoder pass for all three heads
    ref = separate.act_with_stats(obs, options, torch.Generator().manual_seed(0))
    assert torch.equal(acts[0], ref[0])
    for x, y in zip(acts[1:], ref[1:], strict=True):
        assert torch.allclose(x, y, atol=1e-5)
    assert torch.allclose(back.values(obs, options), separate.values(obs, options), atol=1e-5)
    # an HC trains on the shared library; fine-tuning gives its optimiser each shared tensor once
    hc = Trainer(replace(_cfgs()["attack"], sub_reward="", opponents=("stay",),
                         hc=HCConfig(library=str(tmp_path / "library.pt"), finetune=True)), tmp_path / "hc")
    hc.train(progress=False, max_iterations=1)
    ids = [id(p) for grp in hc.tuner.opt.param_groups for p in grp["params"]]
    assert len(ids) == len(set(ids))
    assert encoders_tied(hc.hier.library.nets)


def test_short_tiny_training_improves_the_attack_and_scout_subrewards(tmp_path):
    """Round-robin training of the three tiny partial games raises the scout and attack sub-rewards over their
    random start, while the defend head trains beside them on the same encoder.

    The defend sub-reward (-1 at the defender's elimination, +-1 at the end) does not rise measurably within 64
    rounds on the tiny map (z = 1.4 when measured), so only the other two are asserted; the defend head's
    training is checked by its parameters moving.

    A sub-reward's samples are its per-game, per-step values (8 games x 32 steps a round). The first 8 of 64
    rounds (the random start, 2048 samples) are compared with the second half (rounds 32-63, 8192 samples): the
    second half's mean must beat the first's by 3 standard errors of the difference (Welch:
    sqrt(var_first / n_first + var_last / n_last)), a one-sided 0.13 % false-pass rate if training did nothing.
    Measured: attack 5.8, scout 8.9. The attack sub-reward rises within the first ten rounds and then stays
    noisy, so a comparison of the last few rounds with the first few (z 1.6 at 96 rounds) tests the noise of
    the last window rather than the learning. Training runs on one thread, so the result does not depend on the
    thread count other tests left behind."""
    base = _cfgs(total_steps=10**9)
    cfgs = {n: apply_overrides(c, ["ppo.num_envs=8", "ppo.rollout_steps=32", "ppo.lr=2e-3"]) for n, c in base.items()}
    g = SharedEncoderTraining(cfgs, tmp_path)
    vals: dict[str, list[np.ndarray]] = {n: [] for n in cfgs}
    for n, tr in g.trainers.items():
        fn = tr._sub_reward

        def counting(step, fn=fn, n=n):
            r = fn(step)
            vals[n].append(np.asarray(r, dtype=np.float64)[:, 0].copy())
            return r

        tr._sub_reward = counting
    rounds, per_round = 64, 8 * 32
    head0 = {k: v.clone() for k, v in g.trainers["defend"].net.state_dict().items()
             if k.split(".")[0] not in ENCODER_PARTS}  # the defend head's own parameters
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: the same arithmetic whatever ran before in this process
    try:
        g.train(max_rounds=rounds)
    finally:
        torch.set_num_threads(before)
    head1 = g.trainers["defend"].net.state_dict()
    assert any(not torch.equal(v, head1[k]) for k, v in head0.items())
    gains = {}
    for n in ("attack", "scout"):
        v = np.concatenate(vals[n])
        first, last = v[:8 * per_round], v[rounds // 2 * per_round:]
        assert v.size == rounds * per_round
        se = np.sqrt(first.var(ddof=1) / first.size + last.var(ddof=1) / last.size)
        gains[n] = (last.mean() - first.mean()) / se
    assert gains["scout"] > 3 and gains["attack"] > 3, gains


def test_reproduction_trains_its_subpolicies_on_one_encoder_by_default(tmp_path):
    from hrlctf.experiments.reproduce import _train_shared, scale_config

    assert scale_config("quick").shared_encoder and scale_config("tiny").shared_encoder
    with pytest.raises(ConfigError, match="shared_encoder"):
        scale_config("tiny", shared_encoder="yes")
    cfg = scale_config("tiny", sub_steps=64)
    _train_shared(cfg, tmp_path)
    names = ("attack", "scout", "defend")
    assert all((tmp_path / n / "done.json").exists() for n in names)
    lib = SubPolicyLibrary.from_runs({n: tmp_path / n for n in names}, shared_encoder=True)
    assert lib.shared_encoder
    stamp = (tmp_path / GROUP_FILE).stat().st_mtime_ns
    _train_shared(cfg, tmp_path)  # finished: not rebuilt
    assert (tmp_path / GROUP_FILE).stat().st_mtime_ns == stamp
