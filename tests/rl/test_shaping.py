"""Potential-based reward shaping: the potential's values, its use in the trainer, and its config."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.envs.vector import CTFVectorEnv  # noqa: E402
from hrlctf.game.config import ConfigError, GameConfig, MapConfig, TeamConfig, apply_overrides  # noqa: E402
from hrlctf.game.engine import state_from_positions  # noqa: E402
from hrlctf.game.maps import parse_map  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.shaping import FlagDistances, ShapingConfig, potential  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

WALL_7x7 = """
symmetry: rotate
.......
.......
...#...
B..#..R
...#...
.......
.......
"""


def _state(pos, alive=None):
    bank = parse_map(WALL_7x7, "wall")
    cfg = GameConfig(map=MapConfig(height=7, width=7, bank_size=1), blue=TeamConfig(n_ground=2),
                     red=TeamConfig(n_ground=1))
    return state_from_positions(cfg, bank.obstacles[0], bank.territory[0], bank.flags[0], np.array(pos), alive)


def test_attack_potential_is_the_path_length_around_obstacles():
    # blue flag (3,0), red flag (3,6); a wall in column 3 from row 2 to 4
    st = _state([(3, 2), (0, 6), (6, 0)])
    phi = potential(st, 0, FlagDistances().fields(st), ShapingConfig(attack=1.0))
    # (3,2) -> (3,6): up 2 to row 1, across 4 columns, down 2 = 8 cells (Manhattan would say 4)
    assert phi[0, 0] == pytest.approx(-8 / 14)
    assert phi[0, 1] == pytest.approx(-3 / 14)
    red = potential(st, 1, FlagDistances().fields(st), ShapingConfig(attack=1.0))
    assert red[0, 0] == pytest.approx(-3 / 14)  # red unit (6,0) -> blue flag (3,0)


def test_defend_potential_follows_the_nearest_living_enemy_and_dead_agents_get_zero():
    st = _state([(3, 2), (0, 6), (6, 0)], alive=[True, False, True])
    phi = potential(st, 0, FlagDistances().fields(st), ShapingConfig(defend=2.0))
    assert phi[0, 0] == pytest.approx(-2.0 * (1 - 3 / 14))  # red at path length 3 from blue's flag
    assert phi[0, 1] == 0.0  # dead
    st.alive[0, 2] = False  # no enemy left: the defend term is at its maximum, 0
    assert potential(st, 0, FlagDistances().fields(st), ShapingConfig(defend=2.0))[0, 0] == 0.0


def test_dead_agents_take_their_living_teammates_mean_potential_when_their_stream_goes_on():
    st = _state([(3, 2), (0, 6), (6, 0)], alive=[True, False, True])
    phi = potential(st, 0, FlagDistances().fields(st), ShapingConfig(attack=1.0), dead_take_team=True)
    assert phi[0, 0] == pytest.approx(-8 / 14)
    assert phi[0, 1] == pytest.approx(phi[0, 0])  # dead: the mean over the living teammate
    st.alive[0, 0] = False  # nobody alive: 0
    phi = potential(st, 0, FlagDistances().fields(st), ShapingConfig(attack=1.0), dead_take_team=True)
    assert (phi == 0.0).all()


def test_distance_cache_notices_a_different_map_with_the_same_id():
    fd = FlagDistances()
    st = _state([(3, 2), (0, 6), (6, 0)])
    a = fd.fields(st).copy()
    st.obstacles[0, 2:5, 3] = 0  # the wall is gone; the map id (-1) is the same
    b = fd.fields(st)
    assert a[0, 1, 3, 2] == 8 and b[0, 1, 3, 2] == 4


def test_trainer_adds_exactly_gamma_phi_next_minus_phi():
    """Rollout rewards with shaping minus those without = gamma * Phi(s') - Phi(s), replayed independently:
    Phi(s') is 0 after a termination and the final state's potential after a truncation."""
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=4", "game.max_steps=6",
                                                 "ppo.num_envs=4", "ppo.rollout_steps=20"])
    sh = ShapingConfig(attack=1.0, defend=0.5)
    plain = Trainer(cfg, None)
    shaped = Trainer(replace(cfg, shaping=sh), None)
    plain.collect()
    shaped.collect()
    assert (plain.buf_act == shaped.buf_act).all()  # same seed, same network: the same actions
    diff = (shaped.buf_rew - plain.buf_rew).numpy()
    env = CTFVectorEnv(cfg.game, num_envs=4, team="blue", opponent=list(cfg.opponents), seed=cfg.seed)
    env.reset(seed=cfg.seed)
    fd, g = FlagDistances(), cfg.ppo.gamma
    saw_trunc = saw_term = False
    for t in range(cfg.ppo.rollout_steps):
        phi0 = potential(env.state, 0, fd.fields(env.state), sh)
        _, _, term, trunc, info = env.step(shaped.buf_act[t].view(4, -1).numpy())
        phi1 = potential(env.state, 0, fd.fields(env.state), sh)
        idx = info["final_idx"]
        phi1[idx] = 0.0
        if trunc[idx].any():
            fs = info["final_state"].take(np.flatnonzero(trunc[idx]))
            phi1[idx[trunc[idx]]] = potential(fs, 0, fd.fields(fs), sh)
        saw_trunc |= bool(trunc.any())
        saw_term |= bool(term.any())
        m = shaped.buf_mask[t].numpy()
        np.testing.assert_allclose(diff[t][m], (g * phi1 - phi0).reshape(-1)[m], atol=1e-6)
    assert saw_trunc and saw_term  # both end types were exercised


def test_shaping_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="shaping.attack"):
        apply_overrides(train_preset("tiny"), ["shaping.attack=-1"])
    cfg = apply_overrides(train_preset("tiny"), ["shaping.defend=0.5"])
    assert cfg.shaping.defend == 0.5 and cfg.shaping.enabled


def test_sub_rewards_mix_with_the_env_reward():
    """attack: +1 per enemy killed, scout: +1 on capture, defend: +-1 at the end; mixed 0.8 / 0.2."""
    from types import SimpleNamespace

    from hrlctf.rl.subrewards import StepInfo, attack, defend, resolve_sub_reward, scout

    info = {"died": np.array([[False, False, True, True], [False, False, False, False]]),
            "captured_by": np.array([[-1, -1], [-1, 0]], np.int16),  # game 1: blue unit 0 took red's flag
            "final_idx": np.array([0, 1]),  # both games ended; the states they ended in (red died in game 0)
            "final_state": SimpleNamespace(alive=np.array([[True, True, False, False], [True] * 4]))}
    step = StepInfo(0, np.array([0, 1]), np.array([2, 3]), np.array([False, True]), np.zeros((2, 2), np.float32),
                    np.array([False, True]), np.array([True, False]), info)
    assert attack(step).tolist() == [[1.0, 1.0], [0.0, 0.0]]  # the air unit's death does not count
    assert scout(step).tolist() == [[0.0, 0.0], [1.0, 1.0]]
    assert defend(step).tolist() == [[1.0, 1.0], [1.0, 1.0]]
    red = StepInfo(1, np.array([2, 3]), np.array([0, 1]), np.array([False, False]), np.zeros((2, 2), np.float32),
                   np.array([False, True]), np.array([False, False]), info)
    # red's units were eliminated in game 0 (-1 each in that step: issue 20 item 2); red lost its flag in game 1
    assert defend(red).tolist() == [[-1.0, -1.0], [-1.0, -1.0]]
    with pytest.raises(ConfigError, match="sub_reward"):
        resolve_sub_reward("conquer")
    with pytest.raises(ConfigError, match="cannot be loaded"):
        resolve_sub_reward("hrlctf.rl.subrewards:missing")
    assert resolve_sub_reward("hrlctf.rl.subrewards:scout") is scout


def test_trainer_trains_on_the_mixed_sub_reward():
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=4", "ppo.num_envs=4", "ppo.rollout_steps=24"])
    plain = Trainer(cfg, None)
    mixed = Trainer(replace(cfg, sub_reward="defend", sub_reward_weight=0.8), None)
    plain.collect()
    mixed.collect()
    assert (plain.buf_act == mixed.buf_act).all()
    env_r, mix_r = plain.buf_rew.numpy(), mixed.buf_rew.numpy()
    done = plain.buf_done.numpy() > 0
    m = plain.buf_mask.numpy()
    # away from episode ends the defend sub-reward is 0: the mix is 0.2 x the env reward
    np.testing.assert_allclose(mix_r[~done & m], 0.2 * env_r[~done & m], atol=1e-6)
    ends = done & m
    assert ends.any()
    sub = (mix_r[ends] - 0.2 * env_r[ends]) / 0.8
    assert np.isin(np.round(sub, 5), [-1.0, 1.0, 0.0]).all()
