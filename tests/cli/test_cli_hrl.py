"""The hierarchy's commands: ``hrlctf train --preset sub-*``, ``hrlctf library``, ``hrlctf reproduce``, and
playing an HC run with ``hrlctf play``."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("scipy")

from hrlctf.cli import main  # noqa: E402
from hrlctf.game import render  # noqa: E402

TINY = ["--preset", "tiny", "--steps", "2048", "--no-progress", "--set", "game.map.bank_size=8"]


def test_library_then_hc_train_then_play(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)
    for name in ("attack", "scout"):
        assert main(["train", *TINY, "--set", f'sub_reward="{name}"', "--out", str(tmp_path / name)]) == 0
    lib = tmp_path / "lib.pt"
    assert main(["library", f"attack={tmp_path / 'attack'}", f"scout={tmp_path / 'scout'}", "--out", str(lib)]) == 0
    out = capsys.readouterr().out
    assert "attack: 1 v 1 against stay, sub-reward attack, 2,048 steps" in out and "2 sub-policies" in out
    assert main(["train", *TINY, "--set", f'hc.library="{lib}"', "--set", 'hc.switching="fixed"',
                 "--out", str(tmp_path / "hc")]) == 0
    gif = tmp_path / "hc.gif"
    assert main(["play", "--preset", "tiny", "--blue", str(tmp_path / "hc"), "--red", "stay", "--seed", "1",
                 "--out", str(gif), "--set", "map.bank_size=8"]) == 0
    assert gif.stat().st_size > 0
    # export: a small policy file (no optimiser or env state) that plays on its training game without --preset
    pol = tmp_path / "hc-policy.pt"
    assert main(["export", str(tmp_path / "hc"), "--out", str(pol)]) == 0
    ck = torch.load(pol, weights_only=True)
    assert "optimizer" not in ck and "env" not in ck and "library" in ck
    assert ck["provenance"]["global_step"] == 2048 and ck["provenance"]["source"] == str(tmp_path / "hc")
    assert pol.stat().st_size < (tmp_path / "hc" / "checkpoint.pt").stat().st_size
    capsys.readouterr()
    assert main(["play", "--blue", str(pol), "--red", "stay", "--seed", "1", "--out", str(gif),
                 "--set", "map.bank_size=8"]) == 0
    assert "(stay)" in capsys.readouterr().out  # it played: on the 20x20 thesis game the policy would not fit
    assert main(["eval", str(pol), "--opponents", "stay", "--games", "4", "--out", str(tmp_path / "ev")]) == 0
    assert (tmp_path / "ev" / "eval.json").exists()


def test_library_and_reproduce_errors(tmp_path, capsys):
    assert main(["library", "attack", "--out", str(tmp_path / "x.pt")]) == 2
    assert "NAME=RUN" in capsys.readouterr().err
    assert main(["reproduce", "--scale", "tiny", "--targets", "upside-down", "--out", str(tmp_path / "r")]) == 2
    assert "targets" in capsys.readouterr().err


def test_reproduce_tiny_subset(tmp_path, capsys):
    assert main(["reproduce", "--scale", "tiny", "--targets", "weak", "--methods", "fixed,ppo", "--replicates", "1",
                 "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "| Weak | - |" in out and "Fixed HC δ" in out and "Baseline PPO δ" in out
    assert (tmp_path / "r" / "report" / "table.csv").exists()
