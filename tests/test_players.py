"""Players by name (``hrlctf.players``): every shipped name plays in 2D and in 3D, trained files are read once."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from hrlctf import players
from hrlctf.envs.match import play_match
from hrlctf.envs.opponents import OPPONENTS
from hrlctf.game.config import apply_overrides, preset
from hrlctf.players import as_player, known_policies, open_policies, open_policy, policy_path, resolve_policy
from hrlctf.rl.pretrained import PRETRAINED, pretrained_path


def _short(cfg, steps: int):
    return apply_overrides(cfg, ["map.bank_size=8", f"max_steps={steps}"])


def test_every_heuristic_and_a_mixture_play_by_name():
    cfg = _short(preset("tiny"), 3)
    for name in [*OPPONENTS, "random,patrol:2", "Defense"]:
        res = play_match(cfg, resolve_policy(name, cfg, 0), resolve_policy("stay", cfg, 1), seed=1, render=False)
        assert res.winner in (0, 1, 2) and 1 <= res.steps <= 3, name
        assert policy_path(name) is None and open_policy(name).game is None


def test_unknown_names_and_bad_objects_say_what_is_allowed():
    cfg = preset("tiny")
    with pytest.raises(ValueError, match=r"unknown policy 'nosuch' for --red; known policies: .*astar.*hrl, "
                                         r"hrl-fixed, ppo, runs/<run>"):
        resolve_policy("nosuch", cfg, 1)
    with pytest.raises(ValueError, match="opponent weight 'x'"):  # a heuristic with a bad weight, not unknown
        resolve_policy("patrol:x", cfg, 0)
    with pytest.raises(ValueError, match=r"has no seed\(\) method"):
        as_player(object(), cfg, 0)
    assert set(OPPONENTS) | set(PRETRAINED) <= set(known_policies())


needs_torch = pytest.mark.skipif(importlib.util.find_spec("torch") is None, reason="needs the rl extra (PyTorch)")


@needs_torch
@pytest.mark.parametrize("name", list(PRETRAINED))
def test_every_shipped_name_plays_in_2d_on_either_side(name):
    policy = open_policy(name)
    assert policy_path(name) == pretrained_path(name) and policy.game is not None
    cfg = _short(policy.game, 4)
    for team in (0, 1):
        me, other = resolve_policy(name, cfg, team), resolve_policy("random", cfg, 1 - team)
        res = play_match(cfg, *((me, other) if team == 0 else (other, me)), seed=2, render=False)
        assert res.winner in (0, 1, 2) and 1 <= res.steps <= 4
    det = resolve_policy(name, cfg, 0, deterministic=True)
    assert det.deterministic and not resolve_policy(name, cfg, 0).deterministic


@needs_torch
@pytest.mark.parametrize("name", list(PRETRAINED))
def test_every_shipped_name_plays_in_3d(name):
    pytest.importorskip("mujoco", reason="the sim3d extra is not installed")
    from hrlctf.sim3d.match import run_match

    cfg = _short(open_policy(name).game, 2)
    out, m = run_match(cfg, name, "astar", seed=1)
    assert out.winner in (0, 1, 2) and 1 <= out.decisions <= 2
    assert type(m.planner.policies[0]).__name__ == "PolicyPlayer"


@needs_torch
def test_a_trained_policy_is_read_once_for_all_its_players(monkeypatch):
    from hrlctf.rl import policy as policy_mod

    opened: list[Path] = []
    real = policy_mod.open_run
    monkeypatch.setattr(policy_mod, "open_run", lambda p: opened.append(Path(p)) or real(p))
    policy = open_policy("ppo")
    cfg = _short(policy.game, 2)
    made = [policy(cfg, t) for t in (0, 1, 0)]
    assert opened == [pretrained_path("ppo")] and len({id(p) for p in made}) == 3
    assert as_player(policy, cfg, 1).team == 1 and len(opened) == 1
    blue, red, other = open_policies("ppo", "ppo", "astar")  # the same name on both sides: read once
    assert blue is red and other.trained is None and len(opened) == 2


@needs_torch
def test_eval_reads_the_policy_once(monkeypatch, tmp_path, capsys):
    from hrlctf.cli import main
    from hrlctf.rl import policy as policy_mod

    opened: list[Path] = []
    real = policy_mod.open_run
    monkeypatch.setattr(policy_mod, "open_run", lambda p: opened.append(Path(p)) or real(p))
    assert main(["eval", "ppo", "--opponents", "stay,random,patrol", "--games", "2", "--out", str(tmp_path)]) == 0
    assert "| patrol | 2 |" in capsys.readouterr().out
    assert opened == [pretrained_path("ppo")]


@needs_torch
def test_run_folders_and_policy_files_resolve(tmp_path):
    from hrlctf.rl.checkpoint import CHECKPOINT_FILE
    from hrlctf.rl.pretrained import export_policy

    run = tmp_path / "run"
    run.mkdir()
    (run / CHECKPOINT_FILE).write_bytes(pretrained_path("ppo").read_bytes())
    file = export_policy(run, tmp_path / "p.pt")
    for name in (run, str(run), file):
        assert policy_path(str(name)) == Path(name)
        cfg = _short(open_policy(name).game, 2)
        assert isinstance(players.resolve_policy(name, cfg, 0).act(_state(cfg)), np.ndarray)
    (tmp_path / "empty").mkdir()
    assert policy_path(str(tmp_path / "empty")) is None  # a folder without a checkpoint is no policy


def _state(cfg):
    from hrlctf.game.engine import Engine

    return Engine(cfg).new_state(1, seeds=0)
