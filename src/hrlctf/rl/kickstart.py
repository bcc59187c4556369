"""The trainer's kickstarting component: records a scripted teacher's advice in the rollout and adds the
distillation term to the PPO loss (the method: :mod:`hrlctf.rl.teacher`).

:class:`Kickstart` owns the :class:`~hrlctf.rl.teacher.Teacher`, the per-sample buffers of its advice, the loss
term, the log columns (:data:`~hrlctf.rl.teacher.TEACHER_FIELDS`) and the teacher's checkpoint state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..envs.vector import state_from_tensors, state_to_tensors
from ..game.config import GameConfig
from ..game.state import GameState
from .checkpoint import CheckpointError
from .ppo import mean_stats
from .teacher import TEACHER_FIELDS, Teacher, TeacherConfig

__all__ = ["Kickstart"]


class Kickstart:
    """Kickstarting of a flat PPO run with ``n_games`` games of ``n_agents`` agents each, over ``steps``-step
    rollouts, as ``team``; the loss term is computed on ``device``.

    In the rollout, :meth:`advise` at every step (before the env steps). In the update, :meth:`begin_update`,
    then :meth:`loss` per minibatch, then :meth:`update_stats`.
    """

    #: The log columns.
    fields = TEACHER_FIELDS

    def __init__(self, cfg: TeacherConfig, game: GameConfig, team: int, n_games: int, n_agents: int, steps: int,
                 seed: int, device: torch.device) -> None:
        self.cfg = cfg
        self.n_agents = int(n_agents)
        self.device = device
        self.teacher = Teacher(cfg, game, team, n_games, seed)
        t, b = steps, n_games * n_agents
        #: The teacher's action per sample.
        self.advice = torch.zeros((t, b), dtype=torch.int64)
        #: Whether the sample was taken in a game's first ``teacher.early_steps`` steps.
        self.early = torch.zeros((t, b), dtype=torch.bool)
        #: Whether the sample is the teacher's flag sitter's.
        self.sitter = torch.zeros((t, b), dtype=torch.bool)
        self.begin_update(0)

    def advise(self, t: int, state: GameState) -> None:
        """Record step ``t``'s advice in ``state``, the state the policy acts in."""
        self.advice[t] = torch.from_numpy(self.teacher.actions(state).reshape(-1))
        self.early[t] = torch.from_numpy(np.repeat(self.cfg.early(state.t), self.n_agents))
        if self.cfg.sitter_coef > 0:
            self.sitter[t] = torch.from_numpy(self.teacher.sitters(state).reshape(-1))

    def begin_update(self, global_step: int) -> None:
        """Start an update after ``global_step`` game steps: the weights of the iteration, fresh statistics."""
        self.coef = self.cfg.coef_at(global_step)
        self.early_coef = float(self.cfg.early_coef)
        self.sitter_coef = float(self.cfg.sitter_coef)
        self._stats: dict[str, list[float]] = {"teacher_ce": [], "teacher_agreement": []}
        self._agree_phase = np.zeros((3, 2))  # [late, early, sitter] x [agreeing samples, samples]

    def loss(self, mb: torch.Tensor, logits: torch.Tensor, logp_all: torch.Tensor) -> torch.Tensor | None:
        """The distillation term of minibatch ``mb`` (flat sample indices) given the policy's ``logits`` and
        log-probabilities there, or None when every weight is 0 (a zero weight would add exact zeros)."""
        advice = self.advice.reshape(-1)[mb].to(self.device)
        early = self.early.reshape(-1)[mb].to(self.device)
        ce_i = -logp_all.gather(1, advice[:, None]).squeeze(1)
        weight = torch.where(early, self.early_coef, self.coef)
        sitter = self.sitter.reshape(-1)[mb].to(self.device)
        if self.sitter_coef > 0.0:
            weight = torch.where(sitter, self.sitter_coef, weight)
        term = (weight * ce_i).mean() if self.coef > 0.0 or self.early_coef > 0.0 or self.sitter_coef > 0.0 else None
        agree = logits.argmax(-1) == advice
        self._stats["teacher_ce"].append(ce_i.mean().item())
        self._stats["teacher_agreement"].append(agree.float().mean().item())
        for k, sel in enumerate((~early, early, sitter)):
            self._agree_phase[k] += (int((agree & sel).sum()), int(sel.sum()))
        return term

    def update_stats(self) -> dict[str, float]:
        """The update's log columns (:attr:`fields`)."""
        out = {"teacher_coef": self.coef}
        out.update(mean_stats(self._stats))
        for k, name in enumerate(("teacher_agreement_late", "teacher_agreement_early", "teacher_agreement_sitter")):
            n = self._agree_phase[k]
            out[name] = float(n[0] / n[1]) if n[1] else float("nan")
        return out

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint entries: ``teacher`` (the heuristic's memory and random streams)."""
        return {"teacher": state_to_tensors(self.teacher.get_state())}

    def load_state_dict(self, ck: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s entries from a checkpoint; :class:`CheckpointError` naming the teacher if
        they are missing or are another heuristic's."""
        if "teacher" not in ck:
            raise CheckpointError(f"the checkpoint holds no teacher state but this config is kickstarted by "
                                  f"teacher.policy = {self.cfg.policy!r}")
        try:
            self.teacher.set_state(state_from_tensors(ck["teacher"]))
        except ValueError as e:
            raise CheckpointError(f"the checkpoint's teacher does not fit teacher.policy = "
                                  f"{self.cfg.policy!r}: {e}") from None
