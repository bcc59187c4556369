"""Kickstarting: PPO with a distillation loss towards a scripted teacher (Schmitt et al. 2018, "Kickstarting
Deep Reinforcement Learning").

A teacher is one of the heuristic players of :mod:`hrlctf.envs.opponents` playing the *learner's* team. At every
rollout step it says what it would do in the state the learner's policy is in (on the learner's own states, as
in DAgger, not on the teacher's), and the PPO loss gains the term

    coef(step) * mean over the living agents' samples of -log pi(a_teacher | s)

the cross-entropy from the teacher's (one-hot) action distribution to the policy's. ``coef`` decays linearly to 0
over ``decay_steps`` game steps (``0``: it stays constant), so the policy starts from the teacher's play and PPO's
own objective takes over: the policy is free to become better than its teacher. The teacher never acts in the
game; only its advice is recorded.

With ``early_steps`` > 0 the samples taken in a game's first ``early_steps`` steps are weighted by ``early_coef``
instead, a constant that does not decay: where a teacher is much better than what PPO finds in one phase of the
game (``watch-raid``'s defence against A*'s rush in the first 20 steps), the policy keeps following it there
while it is free to leave it elsewhere. The loss term is then the mean over the living agents' samples of
``w * -log pi(a_teacher | s)``, with ``w`` = ``early_coef`` or ``coef(step)``.

With ``sitter_coef`` > 0 (for a teacher that puts one defender on its own flag: ``guard-raid``, ``watch-raid``)
the samples of the unit the teacher would send to sit on the flag get that weight instead, in the steps it has
a sitter. That is one sample in four of a game's opening, and the one the learner has to pick out from where
its team stands (the unit nearest the flag by path) while its teammates raid or guard (measured in
docs/performance.md, Learning).

Configuration: :class:`TeacherConfig` (``TrainConfig.teacher``); off by default. Only flat PPO runs take a
teacher: an HC's outputs are options, which a heuristic does not choose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..envs.opponents import OPPONENTS, TIES, first_ties_allowed, make_opponent, opponent_name, sitter_teams
from ..game.config import ConfigError, GameConfig, require
from ..game.observe import to_canonical_actions
from ..game.state import GameState

__all__ = ["TeacherConfig", "Teacher", "TEACHER_FIELDS"]

#: Extra log columns of a kickstarted run: the distillation weight of the iteration, the cross-entropy from the
#: teacher's actions to the policy, how often the policy's most likely action is the teacher's, and that
#: agreement on the samples of the games' first ``early_steps`` steps and on the others (NaN where there are none:
#: with ``early_steps`` 0 every sample is a late one), and on the samples of the teacher's sitter (NaN without
#: ``sitter_coef``).
TEACHER_FIELDS = ("teacher_coef", "teacher_ce", "teacher_agreement", "teacher_agreement_early",
                  "teacher_agreement_late", "teacher_agreement_sitter")


@dataclass(frozen=True)
class TeacherConfig:
    """A scripted teacher for kickstarting (module docstring).

    ``policy``: a heuristic of :data:`hrlctf.envs.opponents.OPPONENTS` (``""``: no teacher, the default);
    ``coef``: the distillation loss's weight at the start; ``decay_steps``: game steps over which that weight
    falls linearly to 0 (``0``: it stays at ``coef``); ``early_steps``: the first steps of every game whose
    samples are weighted by the constant ``early_coef`` instead (``0``: none, the default); ``ties``: how the
    teacher breaks ties between equally good moves (:meth:`hrlctf.envs.opponents.Opponent.break_ties`):
    ``"random"`` (default, as it plays) or ``"first"``, which makes its advice a function of the state the
    learner sees, so one state never gets two answers (for the heuristics that draw random numbers only on ties);
    ``sitter_coef``: the weight of the samples of the unit the teacher sends to sit on its own flag, while it has
    one (``0``: off, the default; only for the teachers of :func:`~hrlctf.envs.opponents.sitter_teams`).
    """

    policy: str = ""
    coef: float = 1.0
    decay_steps: int = 0
    early_steps: int = 0
    early_coef: float = 0.0
    ties: str = "random"
    sitter_coef: float = 0.0

    @property
    def enabled(self) -> bool:
        """Whether a teacher is set."""
        return bool(self.policy)

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first bad field."""
        if self.policy:
            try:
                canon = opponent_name(self.policy)
            except ValueError:
                canon = None
            if canon is None or ":" in self.policy or "," in self.policy:
                raise ConfigError(f"{name}.policy = {self.policy!r} is not allowed; expected '' (off) or one of "
                                  f"{', '.join(OPPONENTS)}")
        require(isinstance(self.coef, int | float) and not isinstance(self.coef, bool) and 0.0 <= self.coef <= 100.0,
               f"{name}.coef", "a number in [0, 100]", self.coef)
        require(isinstance(self.decay_steps, int) and not isinstance(self.decay_steps, bool)
               and 0 <= self.decay_steps <= 10**13, f"{name}.decay_steps",
               "an integer >= 0 (game steps; 0 = no decay)", self.decay_steps)
        require(isinstance(self.early_steps, int) and not isinstance(self.early_steps, bool)
               and 0 <= self.early_steps <= 10**6, f"{name}.early_steps",
               "an integer in [0, 1000000] (steps of a game; 0 = off)", self.early_steps)
        require(isinstance(self.early_coef, int | float) and not isinstance(self.early_coef, bool)
               and 0.0 <= self.early_coef <= 100.0, f"{name}.early_coef", "a number in [0, 100]", self.early_coef)
        require(self.ties in TIES, f"{name}.ties", " or ".join(repr(t) for t in TIES), self.ties)
        if self.ties == "first" and self.policy and not OPPONENTS[opponent_name(self.policy)].random_only_on_ties:
            raise ConfigError(f"{name}.ties = 'first' is not allowed with {name}.policy = {self.policy!r}, which "
                              f"draws random moves, not only tie-breaks; allowed policies: "
                              f"{', '.join(first_ties_allowed())}")
        require(isinstance(self.sitter_coef, int | float) and not isinstance(self.sitter_coef, bool)
               and 0.0 <= self.sitter_coef <= 100.0, f"{name}.sitter_coef", "a number in [0, 100]",
               self.sitter_coef)
        if self.sitter_coef > 0 and not (self.policy and OPPONENTS[opponent_name(self.policy)].has_sitter):
            raise ConfigError(f"{name}.sitter_coef = {self.sitter_coef!r} needs a teacher that puts a defender on "
                              f"its flag, but {name}.policy = {self.policy!r}; allowed policies: "
                              f"{', '.join(sitter_teams())}")

    def coef_at(self, global_step: int) -> float:
        """The distillation weight after ``global_step`` game steps (0 when no teacher is set)."""
        if not self.enabled:
            return 0.0
        if self.decay_steps == 0:
            return float(self.coef)
        return float(self.coef) * max(0.0, 1.0 - global_step / self.decay_steps)

    def early(self, t: np.ndarray) -> np.ndarray:
        """Whether samples taken at game steps ``t`` get the constant ``early_coef`` (``t < early_steps``)."""
        return np.asarray(t) < self.early_steps


class Teacher:
    """The teacher's advice for the learner's team over a batch of games.

    ``actions(state)`` gives ``(N, team units)`` int64 actions in the team's canonical frame (the frame the
    learner acts in). The heuristic keeps per-game memory and random streams (seeded from ``seed``), saved by
    :meth:`get_state` and restored by :meth:`set_state`, so a resumed run gets the same advice.
    """

    def __init__(self, cfg: TeacherConfig, game: GameConfig, team: int, n_games: int, seed: int) -> None:
        if not cfg.enabled:
            raise ValueError("Teacher needs teacher.policy set")
        self.cfg = cfg
        self.team = int(team)
        self.player = make_opponent(cfg.policy, game, self.team).break_ties(cfg.ties)
        self.player.seed(np.arange(n_games, dtype=np.int64) + (int(seed) + 1) * 1_000_003)

    def actions(self, state: GameState) -> np.ndarray:
        """What the teacher would do in each game now: ``(N, team units)`` canonical-frame int64 actions."""
        world = self.player.act(state)
        return to_canonical_actions(world, self.team).astype(np.int64)

    def sitters(self, state: GameState) -> np.ndarray:
        """``(N, team units)`` whether each unit is the one the teacher sends to sit on its own flag now (all
        False for a teacher without a sitter). Call after :meth:`actions` in the same step."""
        if not self.player.has_sitter:
            return np.zeros((state.n_games, len(self.player.units)), np.bool_)
        return self.player.sitters(state)

    def get_state(self) -> dict[str, Any]:
        """The heuristic's state (copies of its arrays)."""
        return self.player.get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output; ``ValueError`` if it comes from another heuristic."""
        self.player.set_state(state)
