"""Target environments, win-rate curves, convergence and online adaptation runs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.experiments.adaptation import TARGETS, adapt_run, target_game, win_curve  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides, preset  # noqa: E402
from hrlctf.rl.checkpoint import load_checkpoint  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402


def test_eight_targets_change_the_enemy_as_the_thesis_defines():
    src = preset("thesis")
    assert len(TARGETS) == 8
    want = {  # (red decisions per step, red period, red bias, blue bias); speed stays 1 (issue 20 item 4)
        "weak-fast": (2, 1, 0.0, 1.0), "fast": (2, 1, 0.0, 0.0), "strong-fast": (2, 1, 1.0, 0.0),
        "weak": (1, 1, 0.0, 1.0), "strong": (1, 1, 1.0, 0.0),
        "weak-slow": (1, 2, 0.0, 1.0), "slow": (1, 2, 0.0, 0.0), "strong-slow": (1, 2, 1.0, 0.0),
    }
    for name, (dec, per, rb, bb) in want.items():
        g = target_game(src, name)
        assert (g.red.ground.decisions, g.red.ground.period, g.red.strength_bias, g.blue.strength_bias) == (
            dec, per, rb, bb)
        assert g.red.ground.speed == 1
        assert g.blue.ground == src.blue.ground and g.map == src.map
    with pytest.raises(ConfigError, match="target"):
        target_game(src, "same")


def _write_progress(path, episodes, win_rates):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "episodes", "win_rate"])
        for i, (e, r) in enumerate(zip(episodes, win_rates, strict=True), 1):
            w.writerow([i, e, r])


def test_win_curve_is_a_moving_window_over_episodes(tmp_path):
    p = tmp_path / "progress.csv"
    # iterations of 4 episodes each: 0 wins, 4 wins, 2 wins, then one with no episode (NaN), then 4 wins
    _write_progress(p, [4, 8, 12, 12, 16], [0.0, 1.0, 0.5, float("nan"), 1.0])
    x, y = win_curve(p, window=8, every=4)
    np.testing.assert_array_equal(x, [8, 12, 16])
    np.testing.assert_allclose(y, [4 / 8, 6 / 8, 6 / 8])
    with pytest.raises(ValueError, match="at least window"):
        win_curve(p, window=100)


def test_adaptation_run_starts_from_the_source_and_skips_when_done(tmp_path):
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=8", "ppo.rollout_steps=16",
                                                 "checkpoint_every=1"])
    Trainer(cfg, tmp_path / "src").train(progress=False, max_iterations=2)
    src = load_checkpoint(tmp_path / "src" / "checkpoint.pt")
    out = adapt_run(tmp_path / "src", "strong", tmp_path / "strong", episodes=0)
    ck = load_checkpoint(out / "checkpoint.pt")
    for k, v in src["model"].items():  # no episode asked for: the source's network unchanged in the target
        assert torch.equal(v, ck["model"][k])
    assert ck["config"]["game"]["red"]["strength_bias"] == 1.0
    out = adapt_run(tmp_path / "src", "slow", tmp_path / "slow", episodes=30)
    done = json.loads((out / "done.json").read_text())
    assert done["episodes"] >= 30 and done["target"] == "slow"
    stamp = (out / "checkpoint.pt").stat().st_mtime_ns
    adapt_run(tmp_path / "src", "slow", tmp_path / "slow", episodes=30)  # finished: skipped
    assert (out / "checkpoint.pt").stat().st_mtime_ns == stamp
    x, y = win_curve(out / "progress.csv", window=10, every=5)
    assert x.size >= 1 and ((0 <= y) & (y <= 1)).all()
