"""What the trainer logs about a rollout's play: episode results, win rates per opponent, the time spent in the
policy and in the env, an HC's option usage, and a flat policy's sub-reward estimates.

:class:`RolloutStats` is one of the trainer's components: it owns its log columns (:attr:`RolloutStats.fields`),
its counters (reset by :meth:`~RolloutStats.begin` at every rollout), and its checkpoint state (the returns of
the episodes still running, which span rollouts).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .subrewards import SUB_REWARDS, StepInfo

__all__ = ["RolloutStats", "HC_FIELDS", "EST_FIELDS"]

#: Extra log columns of a hierarchical run (plus ``use_<sub-policy>``: the share of agent-steps it acted), per
#: iteration and for every switching rule: ``hc_switch_rate``, the HC's decisions per living agent-step;
#: ``hc_segment_length``, its inverse, the mean length of a segment (living agent-steps per decision; a segment
#: begins at a decision and runs until the agent's next decision, death or episode end; NaN in an iteration
#: without a decision); ``hc_uncertainty``, the mean of ``mean_k(-p_k ln p_k)`` over living agent-steps (the
#: confidence of :class:`~hrlctf.rl.switching.Confidence` is ``1 - K u / ln K``).
HC_FIELDS = ("hc_switch_rate", "hc_segment_length", "hc_uncertainty")
#: Extra log columns of a flat run: ``est_<sub-reward>``, the share of the built-in sub-rewards (attack, scout,
#: defend; positive parts, per game) that the flat policy's play would have earned in the iteration: the thesis's
#: estimate of a flat policy's "sub-policy usage" (Figure 4.7, bottom).
EST_FIELDS = tuple(f"est_{k}" for k in SUB_REWARDS)


class RolloutStats:
    """The rollout statistics of a run playing ``num_envs`` games as ``team`` against ``opponent_names``.

    ``options``: the sub-policy names of an HC run (its option usage is logged), or None for a flat run (its
    sub-reward estimates are logged). Per rollout: :meth:`begin`, then per step :meth:`record_decisions` (HC) or
    :meth:`record_sub_rewards` (flat), :meth:`add_time` and :meth:`end_step`; then :meth:`result`.
    """

    def __init__(self, team: int, num_envs: int, opponent_names: tuple[str, ...],
                 options: list[str] | None = None) -> None:
        self.team = int(team)
        self.opponent_names = opponent_names
        self.options = options
        #: The log columns: ``win_<opponent>``, then the HC's or the flat policy's own.
        self.fields: tuple[str, ...] = tuple(f"win_{o}" for o in opponent_names)
        if options is not None:
            self.fields += HC_FIELDS + tuple(f"use_{k}" for k in options)
        else:
            self.fields += EST_FIELDS
        #: The return so far of each game's running episode.
        self.ep_return = np.zeros(num_envs)
        self.begin()

    def begin(self) -> None:
        """Reset the counters for a new rollout."""
        self.wins = self.draws = self.losses = 0
        self.per_opp = {o: [0, 0] for o in self.opponent_names}  # wins, games
        self.lengths: list[int] = []
        self.returns: list[float] = []
        self.t_env = self.t_pol = 0.0
        self.uses = np.zeros(len(self.options)) if self.options is not None else None
        self.switches = self.alive_steps = 0
        self.unc: list[float] = []
        self.earned = np.zeros(len(SUB_REWARDS))

    def add_time(self, policy_s: float, env_s: float) -> None:
        """Count one step's seconds in the policy and in the env."""
        self.t_pol += policy_s
        self.t_env += env_s

    def record_decisions(self, options: torch.Tensor, starts: torch.Tensor, alive: np.ndarray,
                         uncertainty: torch.Tensor) -> None:
        """An HC step: the options held ``(B,)``, where a decision was taken, which agents live, the HC's
        uncertainty per agent."""
        al = torch.from_numpy(alive)
        self.uses += np.bincount(options[al].numpy(), minlength=len(self.uses))
        self.switches += int((starts & al).sum())
        self.alive_steps += int(al.sum())
        self.unc.append(float(uncertainty[alive].mean()) if alive.any() else float("nan"))

    def record_sub_rewards(self, step: StepInfo) -> None:
        """A flat step: add the positive parts of the built-in sub-rewards it earned."""
        for k, fn in enumerate(SUB_REWARDS.values()):
            self.earned[k] += np.clip(fn(step)[:, 0], 0.0, None).sum()

    def end_step(self, info: dict[str, Any]) -> None:
        """After the env step: add the team's rewards to the running returns and count the episodes that ended
        (``info["final_idx"]``)."""
        self.ep_return += info["team_reward"]
        idx = info["final_idx"]
        if not idx.size:
            return
        team = self.team
        win = info["winner"][idx]
        self.wins += int((win == team).sum())
        self.losses += int((win == 1 - team).sum())
        self.draws += int((win == 2).sum())
        for o, w in zip(info.get("final_opponent", ()), win, strict=False):
            if o in self.per_opp:
                self.per_opp[o][0] += int(w == team)
                self.per_opp[o][1] += 1
        self.lengths += info["episode_length"][idx].tolist()
        self.returns += self.ep_return[idx].tolist()
        self.ep_return[idx] = 0.0

    def result(self) -> dict[str, float]:
        """The rollout's statistics: ``episodes_in_rollout``, the rates, times and :attr:`fields`."""
        eps = self.wins + self.draws + self.losses
        nan = float("nan")
        out = {
            "episodes_in_rollout": eps,
            "win_rate": self.wins / eps if eps else nan,
            "draw_rate": self.draws / eps if eps else nan,
            "loss_rate": self.losses / eps if eps else nan,
            "episode_length": float(np.mean(self.lengths)) if self.lengths else nan,
            "episode_return": float(np.mean(self.returns)) if self.returns else nan,
            "time_env_s": self.t_env,
            "time_policy_s": self.t_pol,
            **{f"win_{o}": (w / g if g else nan) for o, (w, g) in self.per_opp.items()},
        }
        if self.options is not None:
            out.update(self._hc_stats())
        else:
            total = self.earned.sum()
            out.update({f: (e / total if total else nan) for f, e in zip(EST_FIELDS, self.earned, strict=True)})
        return out

    def _hc_stats(self) -> dict[str, float]:
        assert self.options is not None and self.uses is not None
        nan = float("nan")
        rate = self.switches / self.alive_steps if self.alive_steps else nan
        out = {"hc_switch_rate": rate, "hc_segment_length": 1.0 / rate if rate else nan,
               "hc_uncertainty": float(np.nanmean(self.unc)) if self.unc else nan}
        total = self.uses.sum()
        for k, name in enumerate(self.options):
            out[f"use_{name}"] = float(self.uses[k] / total) if total else nan
        return out

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint entries: ``ep_return``."""
        return {"ep_return": torch.from_numpy(self.ep_return.copy())}

    def load_state_dict(self, ck: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s entries from a checkpoint."""
        self.ep_return = ck["ep_return"].numpy().copy()
