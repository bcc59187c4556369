"""``open_run``: the one way to open a run folder, a checkpoint file or an exported policy file, and its errors."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import to_dict  # noqa: E402
from hrlctf.rl.checkpoint import (  # noqa: E402
    CHECKPOINT_FILE,
    CheckpointError,
    checkpoint_file,
    has_checkpoint,
    load_checkpoint,
    open_run,
    save_checkpoint,
)
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.networks import build_network  # noqa: E402
from hrlctf.rl.pretrained import export_policy  # noqa: E402

SHAPE = (4, 7, 7)


def _checkpoint(**extra) -> dict:
    cfg = train_preset("tiny")
    net = build_network(cfg.net, SHAPE, 5)
    return {"format": "hrlctf-ppo", "format_version": 1, "config": to_dict(cfg),
            "net": {"obs_shape": list(SHAPE), "n_actions": 5, "n_agents": 1}, "model": net.state_dict(),
            "global_step": 64, "iteration": 2, "optimizer": {"state": {}, "param_groups": []}, **extra}


@pytest.fixture
def run(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    save_checkpoint(_checkpoint(), folder / CHECKPOINT_FILE)
    return folder


def test_a_run_folder_a_checkpoint_file_and_an_exported_policy_open_alike(run, tmp_path):
    policy = export_policy(run, tmp_path / "policy.pt")
    nets = []
    for path in (run, run / CHECKPOINT_FILE, policy):
        r = open_run(path)
        assert r.path == Path(path) and r.file == checkpoint_file(path)
        assert r.config == train_preset("tiny") and r.obs_shape == SHAPE and r.n_actions == 5
        assert r.library_state is None  # flat PPO
        nets.append(r.network())
    for a, b in zip(nets[0].state_dict().values(), nets[2].state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert "optimizer" in open_run(run).data and "optimizer" not in open_run(policy).data


def test_finding_run_folders(run, tmp_path):
    assert has_checkpoint(run) and not has_checkpoint(tmp_path) and not has_checkpoint(tmp_path / "nowhere")
    assert checkpoint_file(run) == run / CHECKPOINT_FILE
    assert checkpoint_file(tmp_path / "x.pt") == tmp_path / "x.pt"


def test_a_missing_run_names_the_path_and_what_was_expected(tmp_path):
    with pytest.raises(CheckpointError, match=r"'.*nowhere' has no checkpoint: it does not exist; expected a run "
                                              r"folder of hrlctf train \(holding checkpoint.pt\)"):
        open_run(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=r"run '.*empty' has no checkpoint \(.*empty/checkpoint.pt does "
                                              r"not exist\); expected a run folder"):
        open_run(tmp_path / "empty")
    with pytest.raises(CheckpointError, match="the 2D run '.*empty' has no checkpoint"):
        open_run(tmp_path / "empty", what="the 2D run")


def test_garbage_truncated_and_foreign_files_are_refused(run, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"'.*junk.pt' is corrupt or truncated, or not an hrlctf checkpoint"):
        open_run(junk)
    data = (run / CHECKPOINT_FILE).read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        open_run(tmp_path / "cut.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds a list, not a checkpoint dict"):
        open_run(tmp_path / "list.pt")
    torch.save({"format": "hrlctf-ppo"}, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="lacks format_version, config, net, model; not an hrlctf checkpoint"):
        open_run(tmp_path / "partial.pt")
    save_checkpoint(_checkpoint(format="hrlctf-subpolicies"), tmp_path / "lib.pt")
    with pytest.raises(CheckpointError, match="has format 'hrlctf-subpolicies'; expected 'hrlctf-ppo'"):
        open_run(tmp_path / "lib.pt")


def test_a_wrong_version_or_config_is_refused(tmp_path):
    save_checkpoint(_checkpoint(format_version=2), tmp_path / "v2.pt")
    with pytest.raises(CheckpointError, match=r"'.*v2.pt' has format_version 2; this hrlctf reads version 1"):
        open_run(tmp_path / "v2.pt")
    bad = _checkpoint()
    bad["config"]["ppo"]["lr"] = -1.0
    save_checkpoint(bad, tmp_path / "cfg.pt")
    with pytest.raises(CheckpointError, match=r"'.*cfg.pt' has an invalid config: .*ppo.lr"):
        open_run(tmp_path / "cfg.pt")


def test_weights_of_another_network_are_refused(tmp_path):
    ck = _checkpoint()
    ck["net"]["obs_shape"] = [6, 7, 7]  # the weights were made for 4 channels
    save_checkpoint(ck, tmp_path / "odd.pt")
    r = open_run(tmp_path / "odd.pt")
    with pytest.raises(CheckpointError, match=r"'.*odd.pt' does not fit net\.compact"):
        r.network()


def test_saving_is_atomic_and_loading_never_unpickles(tmp_path):
    path = save_checkpoint({"format": "x", "format_version": 1}, tmp_path / "a" / "c.pt")
    assert list(path.parent.iterdir()) == [path]  # no temporary file left behind
    assert load_checkpoint(path, kind="x") == {"format": "x", "format_version": 1}
    torch.save({"format": "x", "format_version": 1, "obj": Path("x")}, tmp_path / "evil.pt")  # a pickled object
    with pytest.raises(CheckpointError, match="corrupt or truncated, or not an hrlctf checkpoint"):
        load_checkpoint(tmp_path / "evil.pt", kind="x")
