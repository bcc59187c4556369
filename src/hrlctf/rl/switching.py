"""When the hierarchical controller (HC) may pick a new sub-policy: pluggable switching rules.

A rule keeps per-agent state over a batch of ``N`` games x ``A`` agents. Each step the caller passes the
HC's option probabilities ``(N, A, K)`` to :meth:`SwitchRule.step`, which returns a boolean ``(N, A)``
array: where it is true the HC samples a new option (it may equal the old one) and a new segment begins;
elsewhere the running sub-policy keeps acting. :meth:`SwitchRule.reset` starts new episodes for the games
in a mask, so per-episode state (counters, thresholds) never leaks from one episode into the next.

Three rules (thesis §4.2):

``every``
    a decision every step (the HC is an ordinary per-step policy over options).
``fixed``
    a decision every ``n`` steps, counted per agent from the start of its episode: steps 0, n, 2n, ...
    (the published code shared one counter across agents and never reset it per episode -- a defect).
``confidence``
    thesis Algorithm 6 in the published code's form. The HC's *uncertainty* is
    ``u = mean_k(-p_k ln p_k)`` = the entropy of its option distribution divided by ``K`` (lower = more
    confident). Per agent a threshold ``theta`` starts each episode at ``theta_init = 1.0`` (above any
    possible ``u`` for K <= 20, since ``u <= ln(K) / K <= 0.37``, so the first step always switches). Each
    step: if ``u < theta`` the HC switches and ``theta = u`` ("set new threshold"); otherwise
    ``theta = max(theta + c_delta, c_floor)`` ("modify threshold": the bar relaxes by ``c_delta`` per step
    until the HC's current confidence clears it).

How the thesis's two parameters map onto this code: the thesis states the rule in terms of *confidence*
(switch when confidence >= threshold). Confidence here is ``-u``, so a confidence threshold ``-theta``.
The thesis's ``c_delta`` is ``c_delta`` (the per-step relaxation, default 0.01). The thesis's ``c_max``,
the most confidence the rule may ever demand before a switch, is ``-c_floor`` in confidence units, i.e. a
floor ``c_floor`` on ``theta`` (default 0.10): however confident the HC was at its last switch, after one
step without a switch the bar is at most that demanding. Both defaults are the values of every published
trial.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..game.config import ConfigError

__all__ = ["HCConfig", "SwitchRule", "EveryStep", "FixedStep", "Confidence", "make_rule", "uncertainty", "RULES"]


def uncertainty(probs: np.ndarray) -> np.ndarray:
    """``mean_k(-p_k ln p_k)`` over the last axis (0 ln 0 = 0): the entropy divided by the option count."""
    p = np.asarray(probs, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return terms.mean(axis=-1)


class SwitchRule(ABC):
    """Per-agent switching state for ``N`` games x ``A`` agents (call :meth:`allocate` first)."""

    name: str = ""

    def allocate(self, n_games: int, n_agents: int) -> None:
        """Size the per-agent state and start every game's episode."""
        self.shape = (int(n_games), int(n_agents))
        self._alloc()
        self.reset(None)

    @abstractmethod
    def _alloc(self) -> None: ...

    @abstractmethod
    def reset(self, mask: np.ndarray | None) -> None:
        """Start new episodes in the games where ``mask`` (N,) is true (all games when None)."""

    @abstractmethod
    def step(self, probs: np.ndarray) -> np.ndarray:
        """Advance one step given the HC's option probabilities ``(N, A, K)``; returns ``switch (N, A)``."""

    def get_state(self) -> dict[str, Any]:
        """The rule's mutable state (arrays are copies), for exact resume."""
        return {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output."""
        for k, v in state.items():
            setattr(self, k, np.array(v, copy=True))

    def _mask(self, mask: np.ndarray | None) -> np.ndarray | slice:
        if mask is None:
            return slice(None)
        mask = np.asarray(mask, bool)
        if mask.shape != (self.shape[0],):
            raise ValueError(f"mask has shape {mask.shape}; expected ({self.shape[0]},)")
        return mask


class EveryStep(SwitchRule):
    """A new decision every step."""

    name = "every"

    def _alloc(self) -> None:
        pass

    def reset(self, mask: np.ndarray | None) -> None:
        """Nothing to reset."""

    def step(self, probs: np.ndarray) -> np.ndarray:
        """All true."""
        return np.ones(self.shape, bool)


class FixedStep(SwitchRule):
    """A new decision every ``n`` steps of each agent's episode (steps 0, n, 2n, ...)."""

    name = "fixed"

    def __init__(self, n: int = 4) -> None:
        if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 10_000):
            raise ConfigError(f"hc.fixed_steps = {n!r} is not allowed; expected an integer in 1..10000")
        self.n = n

    def _alloc(self) -> None:
        self.count = np.zeros(self.shape, np.int64)

    def reset(self, mask: np.ndarray | None) -> None:
        """Restart the step counters of the masked games."""
        self.count[self._mask(mask)] = 0

    def step(self, probs: np.ndarray) -> np.ndarray:
        """True where the agent's step count is a multiple of ``n``; then count the step."""
        out = self.count % self.n == 0
        self.count += 1
        return out


class Confidence(SwitchRule):
    """Thesis Algorithm 6 (module docstring): switch when the HC's uncertainty drops below a relaxing threshold."""

    name = "confidence"

    def __init__(self, c_delta: float = 0.01, c_floor: float = 0.10, theta_init: float = 1.0) -> None:
        for field, v, lo, hi in (("c_delta", c_delta, 0.0, 1.0), ("c_floor", c_floor, 0.0, 1.0),
                                 ("theta_init", theta_init, 0.0, 10.0)):
            if not (isinstance(v, int | float) and not isinstance(v, bool) and lo <= v <= hi):
                raise ConfigError(f"hc.{field} = {v!r} is not allowed; expected a number in [{lo}, {hi}]")
        self.c_delta, self.c_floor, self.theta_init = float(c_delta), float(c_floor), float(theta_init)

    def _alloc(self) -> None:
        self.theta = np.zeros(self.shape, np.float64)
        #: The last step's uncertainty ``u`` per agent (for logging).
        self.last_u = np.zeros(self.shape, np.float64)

    def reset(self, mask: np.ndarray | None) -> None:
        """Put the masked games' thresholds back at ``theta_init``."""
        self.theta[self._mask(mask)] = self.theta_init

    def step(self, probs: np.ndarray) -> np.ndarray:
        """Switch where ``u < theta`` (then ``theta = u``); elsewhere ``theta = max(theta + c_delta, c_floor)``."""
        u = uncertainty(probs)
        if u.shape != self.shape:
            raise ValueError(f"probs has shape {np.shape(probs)}; expected ({self.shape[0]}, {self.shape[1]}, K)")
        switch = u < self.theta
        self.theta = np.where(switch, u, np.maximum(self.theta + self.c_delta, self.c_floor))
        self.last_u = u
        return switch


#: Rule names and their classes.
RULES = {"every": EveryStep, "fixed": FixedStep, "confidence": Confidence}


def make_rule(name: str, **kwargs: Any) -> SwitchRule:
    """The switching rule ``name`` (``every``, ``fixed``, ``confidence``) with its parameters."""
    if name not in RULES:
        raise ConfigError(f"hc.switching = {name!r} is not allowed; expected one of {', '.join(RULES)}")
    return RULES[name](**kwargs)


@dataclass(frozen=True)
class HCConfig:
    """The hierarchical controller's settings (``TrainConfig.hc``).

    ``library`` is a sub-policy library file (:mod:`hrlctf.rl.hierarchy`); empty means flat PPO (no HC).
    ``switching`` picks the rule (``confidence``, ``fixed``, ``every``); ``fixed_steps`` is the fixed rule's
    ``n``; ``c_delta`` / ``c_floor`` the confidence rule's parameters (module docstring).
    ``deterministic_subpolicies`` makes the frozen sub-policies take their most likely action.

    ``finetune`` (off by default, as in the thesis) lets the sub-policies learn too: after the HC's own PPO update
    each iteration, a PPO update of the sub-policies on every step they acted, on the env reward
    (:meth:`hrlctf.rl.trainer.Trainer.update`). ``finetune_lr`` is their Adam's learning rate (0: the run's
    ``ppo.lr``). Fine-tuning needs a library and stochastic sub-policies.
    """

    library: str = ""
    switching: str = "confidence"
    fixed_steps: int = 4
    c_delta: float = 0.01
    c_floor: float = 0.10
    deterministic_subpolicies: bool = False
    finetune: bool = False
    finetune_lr: float = 0.0

    @property
    def enabled(self) -> bool:
        """Whether a sub-policy library is set (the run trains an HC)."""
        return self.library != ""

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming ``hc.<field>`` for the first bad field."""
        self.rule()
        if not isinstance(self.finetune, bool):
            raise ConfigError(f"hc.finetune = {self.finetune!r} is not allowed; expected true or false")
        lr = self.finetune_lr
        if not (isinstance(lr, int | float) and not isinstance(lr, bool) and 0.0 <= lr <= 1.0):
            raise ConfigError(f"hc.finetune_lr = {lr!r} is not allowed; expected a number in [0, 1] "
                              "(0 = the run's ppo.lr)")
        if self.finetune and not self.enabled:
            raise ConfigError("hc.finetune = true is not allowed without hc.library: only the sub-policies of a "
                              "hierarchical controller can be fine-tuned")
        if self.finetune and self.deterministic_subpolicies:
            raise ConfigError("hc.finetune = true is not allowed with hc.deterministic_subpolicies = true: PPO "
                              "fine-tuning needs the sub-policies' sampled actions; set one of them to false")

    def rule(self) -> SwitchRule:
        """A fresh switching rule of this config (call :meth:`SwitchRule.allocate` before use)."""
        if self.switching == "fixed":
            return FixedStep(self.fixed_steps)
        if self.switching == "confidence":
            return Confidence(self.c_delta, self.c_floor)
        return make_rule(self.switching)
