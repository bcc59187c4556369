"""The defend sub-reward pays a defender for holding out, not for dying (issue 20 item 2)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from hrlctf.envs.opponents import make_opponent
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import apply_overrides
from hrlctf.rl.config import train_preset
from hrlctf.rl.subrewards import StepInfo, defend
from hrlctf.rl.trainer import Trainer


def _step(died, captured, term, trunc, final_idx, final_alive, team=0):
    """A StepInfo of games of 2 blue (units 0, 1) v 2 red (units 2, 3)."""
    n = len(term)
    info = {"died": np.array(died, bool), "captured_by": np.array(captured, np.int16), "final_idx": np.array(
        final_idx, np.int64), "final_state": SimpleNamespace(alive=np.array(final_alive, bool).reshape(-1, 4))}
    agents, enemies = (np.array([0, 1]), np.array([2, 3])) if team == 0 else (np.array([2, 3]), np.array([0, 1]))
    return StepInfo(team, agents, enemies, np.zeros(2, bool), np.zeros((n, 2), np.float32), np.array(term),
                    np.array(trunc), info)


def test_defend_per_agent():
    # game 0 runs on, blue unit 1 dies; game 1 ends in time with blue 0 alive, blue 1 dead earlier;
    # game 2 ends: blue 0 dies in the last step, blue 1 alive; game 3 ends with blue's flag taken by red unit 2
    step = _step(died=[[0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]],
                 captured=[[-1, -1], [-1, -1], [-1, -1], [2, -1]],
                 term=[False, False, True, True], trunc=[False, True, False, False], final_idx=[1, 2, 3],
                 final_alive=[[1, 0, 1, 1], [0, 1, 1, 1], [1, 1, 1, 1]])
    assert defend(step).tolist() == [[0.0, -1.0], [1.0, 0.0], [-1.0, 1.0], [-1.0, -1.0]]
    # a death in the same step as the flag is lost counts once
    step = _step(died=[[1, 0, 0, 0]], captured=[[3, -1]], term=[True], trunc=[False], final_idx=[0],
                 final_alive=[[0, 1, 1, 1]])
    assert defend(step).tolist() == [[-1.0, -1.0]]


def test_defend_needs_the_final_states():
    step = _step(died=[[0, 0, 0, 0]], captured=[[-1, -1]], term=[True], trunc=[False], final_idx=[0],
                 final_alive=[[1, 1, 1, 1]])
    del step.info["final_state"], step.info["final_idx"]
    with pytest.raises(ValueError, match="final_idx"):
        defend(step)


# ------------------------------------------------------------------ real games, the trainer's reward path


def _recorder(trainer: Trainer) -> list[tuple[np.ndarray, ...]]:
    """Record, per step of ``trainer``'s env, which games ended, who was alive at the end and who died."""
    log: list[tuple[np.ndarray, ...]] = []
    base, inner = trainer.base, trainer.env.step

    def step(actions):
        out = inner(actions)
        info = out[4]
        idx = info["final_idx"]
        alive = info["final_state"].alive[:, base.agents] if idx.size else np.zeros((0, base.n_agents), bool)
        log.append((idx.copy(), alive.copy(), info["captured_by"][idx, base.team] >= 0,
                    info["died"][:, base.agents].copy()))
        return out

    trainer.env.step = step
    return log


def _defend_trainers(extra: list[str]) -> tuple[Trainer, Trainer, list]:
    """Two trainers on the defend partial game (A* attackers) with the env rewards set to 0, one training on the
    env reward, one on the defend sub-reward alone: the same actions, so their rewards differ by the sub-reward
    (the truncation bootstrap is the same in both)."""
    cfg = apply_overrides(train_preset("sub-defend"), [
        "game.map.bank_size=16", "game.max_steps=12", "ppo.num_envs=16", "ppo.rollout_steps=72",
        "game.rewards.capture=0", "game.rewards.flag_lost=0", "game.rewards.kill=0", *extra])
    plain = Trainer(replace(cfg, sub_reward=""), None)
    mixed = Trainer(replace(cfg, sub_reward_weight=1.0), None)
    log = _recorder(mixed)
    plain.collect()
    mixed.collect()
    assert (plain.buf_act == mixed.buf_act).all()
    return plain, mixed, log


def test_trainer_pays_a_dying_defender_less_than_one_that_holds_out():
    plain, mixed, log = _defend_trainers([])
    sub = (mixed.buf_rew - plain.buf_rew).numpy()  # (steps, games): 1 defender per game
    died, held, lost = [], [], []
    for t, (idx, alive, flag_lost, _) in enumerate(log):
        for k, g in enumerate(idx):
            (lost if flag_lost[k] else held if alive[k, 0] else died).append((t, sub[t, g]))
    assert len(died) >= 5 and len(held) >= 5, (len(died), len(held), len(lost))
    # the death step is the game's last (the lone defender's elimination ends it): -1 there, +1 for holding out
    assert max(v for _, v in died) < min(v for _, v in held)
    np.testing.assert_allclose([v for _, v in died], -1.0, atol=1e-6)
    np.testing.assert_allclose([v for _, v in held], 1.0, atol=1e-6)
    np.testing.assert_allclose([v for _, v in lost], -1.0, atol=1e-6)


def test_trainer_gives_a_defender_eliminated_mid_game_no_end_reward():
    # two defenders whose streams go on after death (after_death = "team"): one that dies at step k gets -1 at k and
    # nothing at the end, while its teammate that holds out gets +1 there
    plain, mixed, log = _defend_trainers(["game.blue.n_ground=2", "ppo.after_death=team"])
    sub = (mixed.buf_rew - plain.buf_rew).numpy().reshape(len(log), -1, 2)
    dead_before = np.zeros(sub.shape[1:], bool)  # (games, agents): died earlier in the running episode
    n_dead_end = n_held_end = 0
    for t, (idx, alive, flag_lost, died) in enumerate(log):
        np.testing.assert_allclose(sub[t][died], -1.0, atol=1e-6)
        np.testing.assert_allclose(sub[t][dead_before], 0.0, atol=1e-6)
        for k, g in enumerate(idx):
            for a in range(2):
                if alive[k, a]:
                    assert sub[t, g, a] == pytest.approx(-1.0 if flag_lost[k] else 1.0, abs=1e-6)
                    n_held_end += not flag_lost[k]
            n_dead_end += int((dead_before[g] & ~flag_lost[k]).any() and alive[k].any())
        dead_before |= died
        dead_before[idx] = False
    assert n_dead_end >= 3 and n_held_end >= 3, (n_dead_end, n_held_end)


# ------------------------------------------------------------------ heuristic defenders, many games


def defend_returns(blue: str, episodes: int, n_envs: int = 64, seed: int = 0,
                   max_steps: int = 25) -> dict[str, np.ndarray]:
    """Per-episode defend return of the ``blue`` heuristic defending alone against 4 A* attackers (the defend
    partial game, cut to ``max_steps``), through the vector env and a StepInfo built as the trainer builds it; split by
    whether the defender was alive at the end ("held") or eliminated ("died")."""
    g = train_preset("sub-defend").game
    g = g.replace(max_steps=max_steps, map=replace(g.map, bank_size=64))
    env = CTFVectorEnv(g, num_envs=n_envs, team="blue", opponent="astar", seed=seed)
    player = make_opponent(blue, g, 0)
    player.seed(np.arange(n_envs) + 1000 + seed)
    env.reset(seed=seed)
    player.reset(env.state)
    ret = np.zeros(n_envs)
    out: dict[str, list[float]] = {"died": [], "held": []}
    while len(out["died"]) + len(out["held"]) < episodes:
        _, rew, term, trunc, info = env.step(player.act(env.state))
        step = StepInfo(env.team, env.agents, env.enemy_units, env.layout.is_air[env.enemy_units], rew, term, trunc,
                        info)
        ret += defend(step)[:, 0]
        idx = info["final_idx"]
        if idx.size:
            alive = info["final_state"].alive[:, env.agents[0]]
            for k, i in enumerate(idx):
                out["held" if alive[k] else "died"].append(ret[i])
            ret[idx] = 0.0
            player.reset(env.state, np.isin(np.arange(n_envs), idx))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("blue, episodes", [("defend", 600), ("stay", 1500)])
def test_heuristic_defenders_that_die_earn_less_than_those_that_hold_out(blue, episodes):
    r = defend_returns(blue, episodes)
    died, held = r["died"], r["held"]
    assert died.size >= 30 and held.size >= 30, (died.size, held.size)
    # Welch's 3-sigma bound from the two samples' sizes and variances: the mean return of those that held out
    # (+1, or -1 when the flag fell while they lived) exceeds that of those eliminated by more than 3 standard errors
    se = np.sqrt(died.var(ddof=1) / died.size + held.var(ddof=1) / held.size)
    assert held.mean() - died.mean() > 3 * se, (held.mean(), died.mean(), se)
