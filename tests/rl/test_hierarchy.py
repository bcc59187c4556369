"""The sub-policy library and the hierarchical controller's training loop, on the tiny preset."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.evaluate import evaluate  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.policy import load_player  # noqa: E402
from hrlctf.rl.switching import HCConfig  # noqa: E402
from hrlctf.rl.trainer import HC_FIELDS, Trainer  # noqa: E402


def _tiny(**over):
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=4", "ppo.rollout_steps=16",
                                                 "ppo.minibatch=32"])
    return replace(cfg, **over)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("subpolicies")
    runs = {}
    for i, name in enumerate(("attack", "scout")):
        cfg = _tiny(sub_reward=name, seed=i)
        Trainer(cfg, root / name).train(progress=False, max_iterations=1)
        runs[name] = root / name
    lib = SubPolicyLibrary.from_runs(runs)
    path = lib.save(root / "library.pt")
    return path


def test_library_round_trip_and_metadata(library):
    lib = SubPolicyLibrary.load(library)
    assert lib.names == ["attack", "scout"] and len(lib) == 2
    assert lib.meta[0]["sub_reward"] == "attack" and lib.meta[1]["steps"] == 64
    obs = torch.randint(0, 2, (6, *lib.obs_shape), dtype=torch.uint8)
    opts = torch.tensor([0, 1, 0, 1, 1, 0])
    again = SubPolicyLibrary.load(library)
    a = lib.act(obs, opts, torch.Generator().manual_seed(3))
    b = again.act(obs, opts, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)  # the same weights: the same sampled actions
    with torch.no_grad():
        want = lib.nets[1](obs[opts == 1])[0].argmax(-1)
    assert torch.equal(lib.act(obs, opts, torch.Generator(), deterministic=True)[opts == 1], want)


def test_hc_trains_on_decisions_only_with_fixed_steps(library, tmp_path):
    cfg = _tiny(hc=HCConfig(library=str(library), switching="fixed", fixed_steps=4))
    tr = Trainer(cfg, tmp_path / "hc")
    assert tr.n_outputs == 2
    rows = tr.train(progress=False, max_iterations=2)
    starts = tr.buf_start.numpy()
    # every agent decides on its episode's steps 0, 4, 8, ...: at most one decision in any 4 steps unless a new
    # episode started in between
    ep_start = np.zeros_like(starts)
    ep_start[1:] = tr.buf_done.numpy()[:-1] > 0
    for b in range(starts.shape[1]):
        t_dec = np.flatnonzero(starts[:, b])
        for t0, t1 in zip(t_dec[:-1], t_dec[1:], strict=True):
            assert t1 - t0 >= 4 or ep_start[t0 + 1:t1 + 1, b].any()
    r = rows[-1]
    assert set(HC_FIELDS) <= set(r) and 0 < r["hc_switch_rate"] <= 1
    assert r["use_attack"] + r["use_scout"] == pytest.approx(1.0)
    with open(tmp_path / "hc" / "progress.csv", newline="") as f:
        header = next(csv.reader(f))
    assert header[-5:] == [*HC_FIELDS, "use_attack", "use_scout"]


def test_confidence_hc_resumes_exactly_and_plays(library, tmp_path):
    cfg = replace(_tiny(hc=HCConfig(library=str(library))), checkpoint_every=1, total_steps=10**6)
    straight = Trainer(cfg, tmp_path / "a")
    straight.train(progress=False, max_iterations=3)
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=1)
    library.rename(library.with_suffix(".gone"))  # resuming needs only the library embedded in the checkpoint
    try:
        again = Trainer.resume(tmp_path / "b")
    finally:
        library.with_suffix(".gone").rename(library)
    again.train(progress=False, max_iterations=2)
    for a, b in zip(straight.net.state_dict().values(), again.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(straight.hier.options, again.hier.options)
    # the run folder is self-contained: it plays with the library embedded in its checkpoint
    library.rename(library.with_suffix(".moved"))
    try:
        rows = evaluate(lambda c, t: load_player(tmp_path / "a", c, t), cfg.game, ["stay"], 20, seed=5)
    finally:
        library.with_suffix(".moved").rename(library)
    assert rows[0]["games"] == 20 and rows[0]["win"] + rows[0]["draw"] + rows[0]["loss"] == pytest.approx(1.0)


def test_library_mismatches_are_refused(library, tmp_path):
    with pytest.raises(ConfigError, match="frame_stack"):
        Trainer(_tiny(frame_stack=2, hc=HCConfig(library=str(library))), None)
    bad = tmp_path / "bad.pt"
    data = SubPolicyLibrary.load(library).state_dict()
    data["env_version"] = 99
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match="game version"):
        SubPolicyLibrary.load(bad)
    with pytest.raises(CheckpointError, match="not a sub-policy library"):
        SubPolicyLibrary.from_state_dict({"format": "x"})
    with pytest.raises(CheckpointError, match="does not exist"):
        SubPolicyLibrary.load(tmp_path / "missing.pt")
    with pytest.raises(ConfigError, match="hc.switching"):
        HCConfig(switching="sometimes").validate()
