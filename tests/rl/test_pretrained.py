"""The policies shipped in the package (``hrlctf play --blue hrl``) and ``export_policy``'s files."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from hrlctf.cli import main  # noqa: E402
from hrlctf.envs.opponents import make_opponent  # noqa: E402
from hrlctf.game import render  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hrlctf.rl.evaluate import evaluate  # noqa: E402
from hrlctf.rl.policy import load_player  # noqa: E402
from hrlctf.rl.pretrained import PRETRAINED, pretrained_path  # noqa: E402


@pytest.mark.parametrize("name", list(PRETRAINED))
def test_shipped_policies_load_and_come_from_the_quick_reproduction(name):
    ck = load_checkpoint(pretrained_path(name))
    assert "optimizer" not in ck and "reproduce --scale quick" in ck["provenance"]["source"]
    assert ck["provenance"]["global_step"] >= 250_000  # the quick scale's source runs train at least that long
    player = load_player(pretrained_path(name), None, 0)
    g = player.train_cfg.game
    assert (g.map.height, g.map.width, g.max_steps, g.blue.n_ground, g.red.n_ground) == (12, 12, 100, 4, 4)
    assert (player.library is not None) == name.startswith("hrl")


def test_the_shipped_hc_has_learned_to_win(tmp_path):
    """Against random red the shipped HC must win far more often than a random blue team does."""
    player = load_player(pretrained_path("hrl"), None, 0)
    cfg = player.train_cfg.game
    games = 64
    hc = evaluate(lambda c, t: load_player(pretrained_path("hrl"), c, t), cfg, ["random"], games, seed=500)[0]
    rnd = evaluate(lambda c, t: make_opponent("random", c, t), cfg, ["random"], games, seed=500)[0]
    p = max(rnd["win"], 1.0 / games)
    assert hc["win"] > rnd["win"] + 4 * math.sqrt(p * (1 - p) / games) + 0.1, (hc["win"], rnd["win"])


def test_play_and_eval_a_shipped_policy_by_name(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)
    gif = tmp_path / "hrl.gif"
    # no --preset: the policy's own game (12x12); the 20x20 thesis game would not fit its network
    assert main(["play", "--blue", "hrl", "--red", "astar", "--seed", "0", "--out", str(gif)]) == 0
    assert "(astar)" in capsys.readouterr().out and gif.stat().st_size > 0
    assert main(["eval", "ppo", "--opponents", "patrol", "--games", "4", "--out", str(tmp_path / "ev")]) == 0
    assert (tmp_path / "ev" / "eval.md").exists()
    assert main(["play", "--preset", "thesis", "--blue", "hrl", "--out", str(gif)]) == 2  # a game it cannot play
    assert "trained on" in capsys.readouterr().err


def test_unknown_shipped_name():
    with pytest.raises(CheckpointError, match="hrl-fixed"):
        pretrained_path("grandmaster")
