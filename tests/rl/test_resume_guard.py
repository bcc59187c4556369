"""``Trainer.resume`` refuses a foreign or broken run: run id, config.toml, counters, tensors, RNG states, the log."""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import apply_overrides, dump_toml  # noqa: E402
from hrlctf.rl.checkpoint import (  # noqa: E402
    CHECKPOINT_FILE,
    CheckpointError,
    load_checkpoint,
    open_run,
    save_checkpoint,
)
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.run_folder import RUN_ID_FILE, read_run_id  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402


def _cfg(*overrides: str):
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", *overrides])
    return replace(cfg, ppo=replace(cfg.ppo, num_envs=2, rollout_steps=8, minibatch=16), total_steps=64)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two tiny runs of one config (different run ids) after two iterations, and one of another map size."""
    base = tmp_path_factory.mktemp("guard")
    out = {}
    for name, cfg in (("a", _cfg()), ("b", _cfg()), ("big", _cfg("game.map.height=9", "game.map.width=9"))):
        out[name] = base / name
        Trainer(cfg, out[name]).train(progress=False, max_iterations=2)
    return out


@pytest.fixture
def run(runs, tmp_path) -> Path:
    """A fresh copy of run ``a``."""
    folder = tmp_path / "run"
    shutil.copytree(runs["a"], folder)
    return folder


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in ("config.toml", "progress.csv", RUN_ID_FILE) if (folder / n).exists()}


def _refused(folder: Path, *parts: str) -> str:
    before = _snapshot(folder)
    with pytest.raises(CheckpointError) as e:
        Trainer.resume(folder)
    msg = str(e.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, msg
    assert _snapshot(folder) == before, "a refused resume changed the run folder"
    return msg


def test_a_foreign_runs_checkpoint_is_refused_naming_the_differing_keys(runs, run):
    shutil.copyfile(runs["big"] / CHECKPOINT_FILE, run / CHECKPOINT_FILE)
    msg = _refused(run, "belongs to run", read_run_id(runs["big"]))
    ck = load_checkpoint(run / CHECKPOINT_FILE)
    del ck["run_id"]  # a checkpoint from before run ids: checked by its config
    save_checkpoint(ck, run / CHECKPOINT_FILE)
    msg = _refused(run, "game.map.height: 7 in config.toml, 9 in checkpoint.pt",
                   "game.map.width: 7 in config.toml, 9 in checkpoint.pt")
    assert "is not this run's" in msg


def test_a_checkpoint_of_the_same_config_but_another_run_is_refused(runs, run):
    shutil.copyfile(runs["b"] / CHECKPOINT_FILE, run / CHECKPOINT_FILE)
    _refused(run, read_run_id(runs["b"]), read_run_id(runs["a"]))
    (run / RUN_ID_FILE).unlink()
    _refused(run, f"the folder has no {RUN_ID_FILE}")


def test_a_run_from_before_run_ids_resumes_and_gets_one(run):
    ck = load_checkpoint(run / CHECKPOINT_FILE)
    del ck["run_id"]
    save_checkpoint(ck, run / CHECKPOINT_FILE)
    (run / RUN_ID_FILE).unlink()
    config = (run / "config.toml").read_bytes()
    tr = Trainer.resume(run)
    assert tr.iteration == 2 and read_run_id(run) == tr.run_id
    tr.train(progress=False, max_iterations=1)
    assert load_checkpoint(run / CHECKPOINT_FILE)["run_id"] == tr.run_id
    assert (run / "config.toml").read_bytes() == config
    assert Trainer.resume(run).iteration == 3
    ck = load_checkpoint(run / CHECKPOINT_FILE)
    del ck["run_id"]  # its checkpoint from before run ids again: the folder keeps the id it got
    save_checkpoint(ck, run / CHECKPOINT_FILE)
    assert Trainer.resume(run).run_id == tr.run_id == read_run_id(run)


def test_resume_keeps_config_toml_and_truncates_progress_csv(run):
    config = (run / "config.toml").read_bytes()
    log = (run / "progress.csv").read_bytes()
    tr = Trainer.resume(run)
    tr.train(progress=False, max_iterations=1)  # iteration 3 is logged, the checkpoint lands
    third = (run / "progress.csv").read_bytes()
    assert third.startswith(log) and len(third) > len(log)
    ck = load_checkpoint(run / CHECKPOINT_FILE)
    ck["iteration"], ck["global_step"] = 2, 32  # as if the process died before iteration 3's checkpoint
    save_checkpoint(ck, run / CHECKPOINT_FILE)
    with open(run / "progress.csv", "ab") as f:
        f.write(b"4,64,1")  # and a row torn by the kill
    assert Trainer.resume(run).iteration == 2
    assert (run / "progress.csv").read_bytes() == log  # truncated, never rewritten
    assert (run / "config.toml").read_bytes() == config


def test_a_log_of_other_columns_or_malformed_rows_is_refused(run):
    lines = (run / "progress.csv").read_text().splitlines(keepends=True)
    (run / "progress.csv").write_text("iteration,global_step,episodes,a,b\r\n" + "".join(lines[1:]))
    _refused(run, "progress.csv", "not this run's")
    (run / "progress.csv").write_text(lines[0] + "x,y\r\n" + "".join(lines[1:]))
    _refused(run, "progress.csv", "line 2")


def test_an_extended_budget_in_config_toml_is_kept(runs, run):
    cfg = Trainer.resume(run).cfg
    (run / "config.toml").write_text(dump_toml(replace(cfg, total_steps=256, keep_checkpoints=3)))
    tr = Trainer.resume(run)  # hrlctf train --resume --steps 256 --keep 3, killed before its first checkpoint
    assert tr.cfg.total_steps == 256 and tr.cfg.keep_checkpoints == 3
    (run / "config.toml").write_text(dump_toml(replace(cfg, seed=7)))
    _refused(run, "seed: 7 in config.toml, 0 in checkpoint.pt")
    (run / "config.toml").unlink()
    with pytest.raises(CheckpointError, match="has no config.toml"):
        Trainer.resume(run)


def test_leftover_temporary_files_are_removed(run):
    left = [run / f"{CHECKPOINT_FILE}.k2j3.tmp", run / f"{CHECKPOINT_FILE}.zz.tmp"]
    for f in left:
        f.write_bytes(b"PK half")
    Trainer.resume(run)
    assert not any(f.exists() for f in left)


def _key(d, k: str):
    return int(k) if isinstance(d, list) or (k.isdigit() and int(k) in d) else k


def _set(path: str, value):
    """A change of checkpoint entry ``path`` (keys joined by ``/``): deleted (KeyError), ``value(old)``, ``value``."""
    def change(ck: dict) -> None:
        *head, last = path.split("/")
        d = ck
        for k in head:
            d = d[_key(d, k)]
        k = _key(d, last)
        if value is KeyError:
            del d[k]
        else:
            d[k] = value(d[k]) if callable(value) else value
    return change


def _nan(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t.view(-1)[0] = math.nan
    return t


BROKEN = {
    "iteration < 0": (_set("iteration", -1), "iteration"),
    "iteration float": (_set("iteration", 2.0), "iteration"),
    "iteration bool": (_set("iteration", True), "iteration"),
    "global_step < 0": (_set("global_step", -16), "global_step"),
    "global_step beyond the budget": (_set("global_step", 10**9), "beyond the run's budget"),
    "episodes < 0": (_set("episodes", -1), "episodes"),
    "episodes string": (_set("episodes", "3"), "episodes"),
    "no optimizer": (_set("optimizer", KeyError), "optimizer"),
    "no torch_rng": (_set("torch_rng", KeyError), "torch_rng"),
    "no env": (_set("env", KeyError), "env"),
    "no obs": (_set("obs", KeyError), "obs"),
    "weight shape": (_set("model/actor.weight", lambda t: t[:, :-1]), "model.actor.weight"),
    "weight dtype": (_set("model/actor.weight", lambda t: t.double()), "model.actor.weight"),
    "NaN weight": (_set("model/actor.bias", _nan), "model.actor.bias"),
    "inf weight": (_set("model/critic.weight", lambda t: t.fill_(math.inf)), "model.critic.weight"),
    "missing weight": (_set("model/actor.bias", KeyError), "model"),
    "NaN Adam moment": (_set("optimizer/state/0/exp_avg", _nan), "optimizer.state.0.exp_avg"),
    "Adam moment shape": (_set("optimizer/state/1/exp_avg_sq", lambda t: t[:1]), "optimizer.state.1.exp_avg_sq"),
    "NaN learning rate": (_set("optimizer/param_groups/0/lr", math.nan), "optimizer.param_groups[0].lr"),
    "Adam of other params": (_set("optimizer/param_groups/0/params", [0, 1]), "optimizer.param_groups[0]"),
    "torch_rng short": (_set("torch_rng", lambda t: t[:100]), "torch_rng"),
    "torch_rng dtype": (_set("torch_rng", lambda t: t.float()), "torch_rng"),
    "sample_rng list": (_set("sample_rng", [1, 2, 3]), "sample_rng"),
    "numpy_rng garbage": (_set("numpy_rng", "{not json"), "numpy_rng"),
    "numpy_rng other state": (_set("numpy_rng", '{"bit_generator": "MT19937", "state": 3}'), "numpy_rng"),
    "obs shape": (_set("obs", lambda t: t[:1]), "obs"),
    "ep_return dtype": (_set("ep_return", lambda t: t.float()), "ep_return"),
    "env not a dict": (_set("env", [1, 2]), "env"),
    "env inner missing": (_set("env/game", KeyError), "env"),
    "env tensor shape": (_set("env/game/pos", lambda t: t[:1]), "env"),
    "net shape": (_set("net/n_actions", 7), "network"),
    "net junk": (_set("net", "junk"), "net is 'junk'"),
    "net obs_shape": (_set("net/obs_shape", [9, 13]), "net is"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_contents_are_refused_in_one_line_naming_the_file_and_the_entry(run, case):
    change, named = BROKEN[case]
    file = run / CHECKPOINT_FILE
    ck = load_checkpoint(file)
    change(ck)
    save_checkpoint(ck, file)
    _refused(run, str(file), named)


def test_play_and_eval_refuse_nan_weights_too(run):
    """``open_run`` (the door of play, eval, export, libraries) checks the network entry and the weights."""
    file = run / CHECKPOINT_FILE
    ck = load_checkpoint(file)
    ck["model"]["actor.bias"] = _nan(ck["model"]["actor.bias"])
    save_checkpoint(ck, file)
    with pytest.raises(CheckpointError, match=r"model\.actor\.bias holds NaN"):
        open_run(run)
