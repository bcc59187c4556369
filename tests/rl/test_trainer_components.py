"""The trainer's components on their own: rollout statistics, kickstarting, after-death rules, the PPO loop
helpers and the progress log."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import apply_overrides  # noqa: E402
from hrlctf.rl.after_death import dead_take_team_values, stream_ends  # noqa: E402
from hrlctf.rl.checkpoint import CheckpointError  # noqa: E402
from hrlctf.rl.config import PPOConfig, train_preset  # noqa: E402
from hrlctf.rl.kickstart import Kickstart  # noqa: E402
from hrlctf.rl.ppo import PPOLoss, action_log_probs, ppo_epochs, schedule_lr  # noqa: E402
from hrlctf.rl.progress_log import ProgressLog  # noqa: E402
from hrlctf.rl.rollout import RolloutBuffers  # noqa: E402
from hrlctf.rl.rollout_stats import EST_FIELDS, HC_FIELDS, RolloutStats  # noqa: E402
from hrlctf.rl.teacher import TEACHER_FIELDS, TeacherConfig  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402


def _info(idx, winner, length, team_reward, opponents=()):
    return {"final_idx": np.asarray(idx, np.int64), "winner": np.asarray(winner),
            "team_reward": np.asarray(team_reward), "episode_length": np.asarray(length),
            "final_opponent": np.asarray(opponents, dtype=object)}


def test_rollout_stats_count_episodes_per_opponent_and_carry_running_returns():
    st = RolloutStats(team=0, num_envs=3, opponent_names=("stay", "astar"))
    assert st.fields == ("win_stay", "win_astar", *EST_FIELDS)
    st.end_step(_info([], [2, 2, 2], [1, 1, 1], [1.0, 2.0, 3.0]))
    # games 0 and 2 end: blue wins game 0 (against stay), red wins game 2 (against astar)
    st.end_step(_info([0, 2], [0, 2, 1], [5, 1, 7], [1.0, 0.0, -1.0], ["stay", "astar"]))
    st.add_time(0.5, 1.5)
    out = st.result()
    assert out["episodes_in_rollout"] == 2 and out["win_rate"] == 0.5 and out["loss_rate"] == 0.5
    assert out["draw_rate"] == 0.0 and out["episode_length"] == 6.0 and out["episode_return"] == 2.0
    assert out["win_stay"] == 1.0 and out["win_astar"] == 0.0
    assert (out["time_policy_s"], out["time_env_s"]) == (0.5, 1.5)
    assert all(math.isnan(out[f]) for f in EST_FIELDS)  # nothing earned
    saved = st.state_dict()
    np.testing.assert_array_equal(saved["ep_return"].numpy(), [0.0, 2.0, 0.0])  # game 1 still runs
    st.begin()
    assert math.isnan(st.result()["win_rate"])
    again = RolloutStats(team=0, num_envs=3, opponent_names=("stay", "astar"))
    again.load_state_dict(saved)
    np.testing.assert_array_equal(again.ep_return, [0.0, 2.0, 0.0])


def test_rollout_stats_of_an_hc_log_option_usage():
    st = RolloutStats(team=1, num_envs=2, opponent_names=("stay",), options=["attack", "scout"])
    assert st.fields == ("win_stay", *HC_FIELDS, "use_attack", "use_scout")
    alive = np.array([True, True, False, True])
    st.record_decisions(torch.tensor([0, 1, 1, 1]), torch.tensor([True, False, True, True]), alive,
                        torch.tensor([0.2, 0.4, 9.0, 0.6]))
    out = st.result()
    assert out["hc_switch_rate"] == pytest.approx(2 / 3) and out["hc_segment_length"] == pytest.approx(1.5)
    assert out["hc_uncertainty"] == pytest.approx(0.4)
    assert out["use_attack"] == pytest.approx(1 / 3) and out["use_scout"] == pytest.approx(2 / 3)


def _kickstart(**teacher) -> tuple[Kickstart, Trainer]:
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=4", "ppo.num_envs=2", "ppo.rollout_steps=3"])
    tr = Trainer(cfg, None)
    ks = Kickstart(TeacherConfig(policy="stay", **teacher), cfg.game, tr.base.team, 2, tr.n_agents, 3, 0,
                   tr.device)
    return ks, tr


def test_kickstart_records_advice_and_adds_its_weighted_cross_entropy():
    ks, tr = _kickstart(coef=2.0, early_steps=1, early_coef=0.5)
    assert ks.fields == TEACHER_FIELDS
    early = []
    for t in range(3):
        early.append(np.repeat(tr.base.state.t < 1, tr.n_agents))  # a game's first step only
        ks.advise(t, tr.base.state)
        tr.env.step(np.zeros((2, tr.n_agents), np.int64))
    assert (ks.advice == 0).all()  # a teacher that stays
    np.testing.assert_array_equal(ks.early.numpy(), early)
    assert ks.early[0].all() and not ks.early[1, 0]
    logits = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0, 0.0]])
    logp_all, _, _ = action_log_probs(logits, torch.zeros(2, dtype=torch.int64))
    ks.begin_update(0)
    term = ks.loss(torch.tensor([0, 2]), logits, logp_all)  # sample 0: early (weight 0.5), sample 2: late (2.0)
    assert term.item() == pytest.approx((0.5 * -logp_all[0, 0] + 2.0 * -logp_all[1, 0]).item() / 2)
    out = ks.update_stats()
    assert out["teacher_coef"] == 2.0 and out["teacher_agreement"] == 0.5
    assert out["teacher_agreement_early"] == 1.0 and out["teacher_agreement_late"] == 0.0
    assert math.isnan(out["teacher_agreement_sitter"])
    with pytest.raises(CheckpointError, match="teacher"):
        ks.load_state_dict({})


def test_a_kickstart_with_zero_weights_adds_no_term():
    ks, _ = _kickstart(coef=0.0)
    logits = torch.zeros((1, 5))
    ks.begin_update(0)
    assert ks.loss(torch.tensor([0]), logits, torch.log_softmax(logits, -1)) is None


def test_after_death_rules():
    game_over = np.array([False, True])
    died = np.array([[True, False], [False, False]])
    np.testing.assert_array_equal(stream_ends(game_over, died, False), [[True, False], [True, True]])
    np.testing.assert_array_equal(stream_ends(game_over, died, True), [[False, False], [True, True]])
    v = dead_take_team_values(torch.tensor([1.0, 3.0, 5.0, 7.0]), np.array([False, True, False, False]), 2)
    assert v.tolist() == [3.0, 3.0, 0.0, 0.0]  # nobody alive in game 1: 0


def test_ppo_epochs_stop_past_target_kl_and_the_linear_schedule():
    net = torch.nn.Linear(1, 1)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    calls = []

    def loss_of(mb):
        calls.append(mb.tolist())
        total = net(torch.ones((len(mb), 1))).mean()
        return PPOLoss(total, 0.0, 0.0, 0.0, 1.0, 0.0)

    ppo = PPOConfig(epochs=3, minibatch=2, target_kl=0.5)
    stats = ppo_epochs(np.arange(5), loss_of, opt, lambda: None, ppo, np.random.default_rng(0))
    assert len(calls) == 1 and stats["approx_kl"] == [1.0]  # the first minibatch is past target_kl
    calls.clear()
    ppo_epochs(np.arange(5), loss_of, opt, lambda: None, PPOConfig(epochs=2, minibatch=2), np.random.default_rng(0))
    assert len(calls) == 6 and sorted(sum(calls[:3], [])) == list(range(5))
    schedule_lr(opt, 1.0, "linear", 25, 100)
    assert opt.param_groups[0]["lr"] == 0.75
    schedule_lr(opt, 1.0, "constant", 50, 100)
    assert opt.param_groups[0]["lr"] == 0.75


def test_rollout_buffers_allocate_and_the_trainer_names_them():
    buf = RolloutBuffers.allocate(3, 4, 2, (6, 5, 5))
    assert buf.act.shape == (3, 4) and buf.act.dtype == torch.int64 and buf.start.all() and not buf.mask.any()
    tr = Trainer(apply_overrides(train_preset("tiny"), ["game.map.bank_size=4", "ppo.num_envs=2"]), None)
    assert tr.buf_rew is tr.rollout.rew and tr.buf_obs is tr.rollout.obs
    assert tr.sub_opt is None and tr.teacher is None and tr.kickstart is None and tr.tuner is None


def test_progress_log_truncates_to_the_checkpoints_iteration(tmp_path):
    log = ProgressLog(tmp_path, ("iteration", "global_step", "episodes", "x"), tensorboard=False)
    log.truncate(0)  # no file yet: a header
    for i in (1, 2, 3):
        log.write({"iteration": i, "global_step": 10 * i, "episodes": i, "x": float("nan")})
    log.truncate(2)
    with open(tmp_path / "progress.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["iteration", "global_step", "episodes", "x"] and [r[0] for r in rows[1:]] == ["1", "2"]
