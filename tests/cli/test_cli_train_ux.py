"""``hrlctf train``'s budget (rounded up, said so), a finished run's resume, ``--seed``, the checkpoint history
(``--keep``), and the smaller items: help texts, a closed pipe, garbage checkpoints."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from dataclasses import replace

import pytest

torch = pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402
from hrlctf.cli.training import KEEP_CHECKPOINTS, REPRODUCE_TARGETS  # noqa: E402
from hrlctf.envs.opponents import OPPONENTS  # noqa: E402
from hrlctf.game.config import load_toml  # noqa: E402
from hrlctf.rl.checkpoint import history, history_file, keep_history, open_run, save_checkpoint  # noqa: E402
from hrlctf.rl.config import TrainConfig, train_preset  # noqa: E402
from hrlctf.rl.pretrained import PRETRAINED  # noqa: E402
from hrlctf.rl.trainer import KEEP_CHECKPOINTS as TRAINER_KEEP  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

# 2 games x 8 steps = 16 steps per iteration, a checkpoint every iteration
SMALL = ["--preset", "tiny", "--set", "ppo.num_envs=2", "--set", "ppo.rollout_steps=8", "--set", "ppo.minibatch=16",
         "--set", "checkpoint_every=1", "--set", "game.map.bank_size=8", "--no-progress"]


def test_train_rounds_the_budget_up_and_says_so(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *SMALL, "--steps", "40", "--out", str(out), "--seed", "7", "--keep", "2"]) == 0
    text = capsys.readouterr().out
    assert "48 steps (40 rounded up to 3 whole iterations of 16" in text
    assert "done: step 48, iteration 3" in text
    cfg = load_toml(out / "config.toml", base=TrainConfig())
    assert cfg.seed == 7 and cfg.total_steps == 40
    # the history: the newest two of the three periodic checkpoints, each openable and playable
    assert [p.name for p in history(out)] == ["step-000000000032.pt", "step-000000000048.pt"]
    assert open_run(history(out)[0]).data["global_step"] == 32
    assert main(["play", "--preset", "tiny", "--blue", str(history(out)[0]), "--red", "stay",
                 "--out", str(tmp_path / "m.gif"), "--set", "map.bank_size=8"]) == 0
    capsys.readouterr()

    # a finished run says so instead of doing nothing
    assert main(["train", "--out", str(out), "--resume", "--no-progress"]) == 0
    assert capsys.readouterr().out.strip() == f"{out} already finished at step 48; pass --steps to extend"
    assert main(["train", "--out", str(out), "--resume", "--steps", "48", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--steps 48 is not allowed" in err and "already at step 48" in err
    assert main(["train", "--out", str(out), "--resume", "--steps", "50", "--no-progress", "--keep", "0"]) == 0
    assert "resuming" in capsys.readouterr().out and open_run(out).data["global_step"] == 64
    assert history(out) == [], "--keep 0 keeps no history"
    assert main(["train", "--out", str(out), "--resume", "--seed", "3"]) == 2
    assert "drop --preset/--config/--set/--seed" in capsys.readouterr().err


def test_keep_is_saved_with_the_run_and_survives_resume(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *SMALL, "--steps", "16", "--out", str(out), "--keep", "1"]) == 0
    assert load_toml(out / "config.toml", base=TrainConfig()).keep_checkpoints == 1
    # resumed without --keep: the run's saved setting holds (1 history file, not the default's several)
    assert main(["train", "--out", str(out), "--resume", "--steps", "48", "--no-progress"]) == 0
    assert [p.name for p in history(out)] == ["step-000000000048.pt"]
    capsys.readouterr()


def test_train_refuses_bad_keep_and_seed(tmp_path, capsys):
    assert main(["train", *SMALL, "--keep", "-1", "--out", str(tmp_path / "a")]) == 2
    assert "--keep -1 is not allowed; expected an integer >= 0" in capsys.readouterr().err
    assert main(["train", *SMALL, "--seed", "-1", "--out", str(tmp_path / "b")]) == 2
    assert "seed" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_the_trainer_reaches_at_least_total_steps():
    base = train_preset("tiny")
    ppo = replace(base.ppo, num_envs=2, rollout_steps=8, minibatch=16)
    cfg = replace(base, ppo=ppo, total_steps=17, tensorboard=False)
    tr = Trainer(cfg)
    assert tr.planned_steps == 32
    tr.train(progress=False)
    assert tr.global_step == 32 and tr.iteration == 2
    assert tr.planned_steps == 32 and tr.train(progress=False) == []  # finished: nothing more
    exact = Trainer(replace(cfg, total_steps=16))
    exact.train(progress=False)
    assert exact.global_step == 16
    assert KEEP_CHECKPOINTS == TRAINER_KEEP


def test_keep_history_keeps_the_newest(tmp_path):
    for step in (1, 2, 3):
        save_checkpoint({"step": step}, tmp_path / "checkpoint.pt")
        keep_history(tmp_path, step, keep=2)
    assert history(tmp_path) == [history_file(tmp_path, 2), history_file(tmp_path, 3)]
    assert torch.load(history_file(tmp_path, 2), weights_only=True) == {"step": 2}  # its own copy, not a link to
    assert not list((tmp_path / "checkpoints").glob("*.tmp"))                      # the current checkpoint
    keep_history(tmp_path, 4, keep=0)
    assert history(tmp_path) == []
    with pytest.raises(ValueError, match="keep -1 is not allowed"):
        keep_history(tmp_path, 5, keep=-1)


def test_play_help_lists_the_player_names(capsys):
    assert main(["play", "--help"]) == 0
    text = capsys.readouterr().out
    for name in [*OPPONENTS, *PRETRAINED]:
        assert name in text
    assert "run folder" in text and ".pt" in text and "random,patrol:2" in text


def test_reproduce_help_says_the_default_duration_and_lists_the_targets(capsys):
    from hrlctf.experiments.adaptation import TARGETS

    assert REPRODUCE_TARGETS == tuple(TARGETS)
    assert main(["reproduce", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "quick (the default: about 35-45 minutes on a 2-core CPU" in text
    assert ", ".join(TARGETS) in text


def test_a_closed_pipe_exits_quietly(tmp_path):
    read, write = os.pipe()
    os.close(read)  # the reader (head -1) has gone before hrlctf writes
    try:
        proc = subprocess.run([sys.executable, "-m", "hrlctf.cli", "config", "--preset", "tiny"], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=120, cwd=tmp_path)
    finally:
        os.close(write)
    assert proc.returncode == 0 and proc.stderr == ""


def test_a_garbage_checkpoint_is_refused_without_torchs_unsafe_advice(tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint" * 64)
    pickled = tmp_path / "object.pt"
    pickled.write_bytes(pickle.dumps(OSError("an object"), protocol=4))
    for path in (junk, pickled):
        assert main(["eval", str(path), "--games", "1"]) == 2
        err = capsys.readouterr().err
        assert "is corrupt or truncated, or not an hrlctf checkpoint" in err and len(err.strip().splitlines()) == 1
        assert "weights_only" not in err and "Warning" not in err
