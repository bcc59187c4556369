"""Kickstarting (``TrainConfig.teacher``): the advice, the distillation loss, its schedule, resume and bad input."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.envs.opponents import make_opponent  # noqa: E402
from hrlctf.envs.vector import CTFVectorEnv  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides, preset  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.teacher import TEACHER_FIELDS, Teacher, TeacherConfig  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

TIMING = {"steps_per_s", "agent_samples_per_s", "time_env_s", "time_policy_s", "time_update_s"}


def tiny(teacher: TeacherConfig | None = None, **run) -> object:
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=16"])
    cfg = replace(cfg, ppo=replace(cfg.ppo, num_envs=8, rollout_steps=16, minibatch=64), **run)
    return replace(cfg, teacher=teacher) if teacher is not None else cfg


@pytest.mark.parametrize("team", ["blue", "red"])
def test_following_the_advice_plays_like_the_teacher(team):
    """The advice is in the learner's canonical frame: played as the learner's actions, A*'s advice captures
    the flag against a team that stays, for blue and for red (whose frame is rotated)."""
    cfg = preset("thesis").replace(max_steps=60)
    cfg = apply_overrides(cfg, ["map.bank_size=16"])
    env = CTFVectorEnv(cfg, num_envs=32, team=team, opponent="stay", seed=3)
    env.reset(seed=3)
    teacher = Teacher(TeacherConfig(policy="astar"), env.config, env.team, 32, seed=0)
    wins = games = 0
    while games < 32:
        _, _, _, _, info = env.step(teacher.actions(env.state))
        idx = info["final_idx"]
        wins += int((info["winner"][idx] == env.team).sum())
        games += idx.size
    assert wins >= 0.8 * games, (wins, games)  # A* against stay captures > 0.6 of 96 games in 200 steps


@pytest.mark.parametrize("ties", ["random", "first"])
def test_advice_is_the_heuristics_action_and_restores_exactly(ties):
    cfg = apply_overrides(preset("thesis"), ["map.bank_size=16"])
    env = CTFVectorEnv(cfg, num_envs=6, team="red", opponent="random", seed=1)
    env.reset(seed=1)
    teacher = Teacher(TeacherConfig(policy="defend-astar", ties=ties), env.config, env.team, 6, seed=4)
    assert teacher.player.ties == teacher.player.defend.ties == teacher.player.attack.ties == ties
    twin = make_opponent("defend-astar", env.config, env.team).break_ties(ties)
    twin.set_state(teacher.get_state())
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.integers(0, 5, (6, 4)))
        advice = teacher.actions(env.state)
        world = twin.act(env.state)
        assert advice.dtype == np.int64 and advice.shape == (6, 4)
        rot = np.array([0, 3, 4, 1, 2])  # red's canonical frame is the world rotated by 180 degrees
        np.testing.assert_array_equal(advice, rot[world])
    saved = teacher.get_state()
    ref = [teacher.actions(env.state) for _ in range(3)]
    teacher.set_state(saved)
    for r in ref:
        np.testing.assert_array_equal(teacher.actions(env.state), r)


def test_the_weight_decays_linearly_to_zero():
    assert TeacherConfig().coef_at(0) == 0.0  # no teacher
    cfg = TeacherConfig(policy="astar", coef=2.0, decay_steps=1000)
    assert [cfg.coef_at(s) for s in (0, 250, 1000, 5000)] == [2.0, 1.5, 0.0, 0.0]
    assert TeacherConfig(policy="astar", coef=0.5).coef_at(10**9) == 0.5  # decay_steps 0: constant


def _rows(p: Path) -> list[dict[str, str]]:
    with open(p / "progress.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_a_zero_weight_teacher_changes_nothing_and_its_columns_are_logged(tmp_path):
    plain = Trainer(tiny(total_steps=4 * 128), tmp_path / "plain")
    plain.train(progress=False)
    kick = Trainer(tiny(TeacherConfig(policy="astar", coef=0.0), total_steps=4 * 128), tmp_path / "kick")
    kick.train(progress=False)
    for a, b in zip(plain.net.state_dict().values(), kick.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)  # the advice never touches the game or the trainer's random streams
    rows_p, rows_k = _rows(tmp_path / "plain"), _rows(tmp_path / "kick")
    assert len(rows_k) == 4 and all(k in rows_k[0] for k in TEACHER_FIELDS)
    for rp, rk in zip(rows_p, rows_k, strict=True):
        assert rp == {k: v for k, v in rk.items() if k not in TEACHER_FIELDS}
        assert float(rk["teacher_coef"]) == 0.0 and 0.0 <= float(rk["teacher_agreement"]) <= 1.0


def test_the_distillation_loss_makes_the_policy_follow_the_teacher():
    """A teacher that always stays, weighted heavily: the policy learns to stay, where the same run with weight 0
    learns to move (to capture), so the loss really is applied and really is the advice's."""
    last = {}
    for coef in (0.0, 5.0):
        rows = Trainer(tiny(TeacherConfig(policy="stay", coef=coef), total_steps=30 * 128)).train(progress=False)
        assert all(r["teacher_coef"] == coef for r in rows)
        last[coef] = rows[-3:]
    assert max(r["teacher_agreement"] for r in last[0.0]) < 0.5, [r["teacher_agreement"] for r in last[0.0]]
    assert min(r["teacher_agreement"] for r in last[5.0]) > 0.95, [r["teacher_agreement"] for r in last[5.0]]
    assert max(r["teacher_ce"] for r in last[5.0]) < 0.3 < min(r["teacher_ce"] for r in last[0.0])


def test_the_early_weight_applies_to_a_games_first_steps_only():
    """``early_steps`` 2 with ``early_coef`` 5 and ``coef`` 0: the policy follows a teacher that stays on the
    samples of each game's first two steps, where the same run with ``early_coef`` 0 never stays (it learns to
    move, to capture); the early and late agreements are logged apart."""
    early = {}
    for ec in (0.0, 5.0):
        cfg = tiny(TeacherConfig(policy="stay", coef=0.0, early_steps=2, early_coef=ec), total_steps=30 * 128)
        rows = Trainer(apply_overrides(cfg, ["game.obs.clock=true"])).train(progress=False)
        assert all(r["teacher_coef"] == 0.0 for r in rows)
        early[ec] = float(np.nanmean([r["teacher_agreement_early"] for r in rows[-5:]]))
    assert early[5.0] > 0.95 and early[0.0] < 0.3, early


def test_the_sitter_weight_applies_to_the_teachers_flag_sitter():
    """``watch-raid`` sends its unit nearest the own flag to sit on it through the first 30 steps: on the 1 v 1
    game (games of under 30 steps) the lone unit is that sitter on every step. With only ``sitter_coef`` set the
    policy learns to sit; with it 0 it learns to capture, and the sitter's agreement column stays NaN."""
    agree, sitter = {}, {}
    for sc in (0.0, 5.0):
        cfg = tiny(TeacherConfig(policy="watch-raid", coef=0.0, sitter_coef=sc), total_steps=40 * 128)
        rows = Trainer(cfg).train(progress=False)
        agree[sc] = float(np.mean([r["teacher_agreement"] for r in rows[-5:]]))
        sitter[sc] = [r["teacher_agreement_sitter"] for r in rows[-5:]]
    assert np.isnan(sitter[0.0]).all() and agree[0.0] < 0.3, (agree, sitter)
    assert np.mean(sitter[5.0]) > 0.8 and agree[5.0] > 0.6, (agree, sitter)


def test_the_clock_lets_a_policy_follow_a_rule_of_time():
    """``defend-astar`` holds for its first 20 steps, then attacks. Standing at its guard cell, the board looks the
    same before and after step 20, so only a policy that sees the clock (``game.obs.clock``) can follow both."""
    agree = {}
    for clock in (False, True):
        cfg = tiny(TeacherConfig(policy="defend-astar", coef=5.0), total_steps=40 * 128)
        cfg = apply_overrides(cfg, [f"game.obs.clock={'true' if clock else 'false'}"])
        rows = Trainer(cfg).train(progress=False)
        agree[clock] = float(np.mean([r["teacher_agreement"] for r in rows[-5:]]))
    assert agree[True] > agree[False] + 0.1, agree


def test_kickstarted_runs_resume_exactly(tmp_path):
    cfg = tiny(TeacherConfig(policy="defend-astar", coef=1.0, decay_steps=600), frame_stack=2, total_steps=10**6,
               checkpoint_every=2)
    straight = Trainer(cfg, tmp_path / "a")
    straight.train(progress=False, max_iterations=4)
    run = Trainer(cfg, tmp_path / "b")
    run.train(progress=False, max_iterations=2)
    again = Trainer.resume(tmp_path / "b")
    again.train(progress=False, max_iterations=2)
    for a, b in zip(straight.net.state_dict().values(), again.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    assert [float(r["teacher_coef"]) for r in _rows(tmp_path / "a")] == pytest.approx(
        [1 - 128 / 600, 1 - 256 / 600, 1 - 384 / 600, 1 - 512 / 600])
    # a checkpoint without a teacher's state is refused by a kickstarted config, naming it
    plain = Trainer(tiny(frame_stack=2), tmp_path / "c")
    plain.train(progress=False, max_iterations=1)
    with pytest.raises(CheckpointError, match="teacher"):
        Trainer(cfg).load_state_dict(load_checkpoint(tmp_path / "c" / "checkpoint.pt"))


@pytest.mark.parametrize(("override", "field"), [
    ('teacher.policy="nobody"', "teacher.policy"),
    ('teacher.policy="astar:2"', "teacher.policy"),
    ('teacher.policy="astar,defend"', "teacher.policy"),
    ("teacher.coef=-1", "teacher.coef"),
    ("teacher.decay_steps=-5", "teacher.decay_steps"),
    ("teacher.early_steps=-1", "teacher.early_steps"),
    ("teacher.early_steps=2.5", "teacher.early_steps"),
    ("teacher.early_coef=101", "teacher.early_coef"),
    ('teacher.ties="sometimes"', "teacher.ties"),
    ('teacher.policy="patrol" & teacher.ties="first"', "teacher.ties"),
    ('teacher.policy="watch-raid" & teacher.sitter_coef=-1', "teacher.sitter_coef"),
    ('teacher.policy="watch-raid" & teacher.sitter_coef=true', "teacher.sitter_coef"),
    ('teacher.policy="defend-raid" & teacher.sitter_coef=2', "teacher.sitter_coef"),
    ("teacher.sitter_coef=2", "teacher.sitter_coef"),
])
def test_bad_teacher_settings_name_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        apply_overrides(train_preset("tiny"), override.split(" & "))


def test_a_teacher_is_refused_for_an_hc_run():
    with pytest.raises(ConfigError, match="teacher.policy"):
        apply_overrides(train_preset("tiny"), ['teacher.policy="astar"', 'hc.library="lib.pt"'])
