"""When the hierarchical controller (HC) may pick a new sub-policy: pluggable switching rules.

A rule keeps per-agent state over a batch of ``N`` games x ``A`` agents. Each step the caller passes the
HC's option probabilities ``(N, A, K)`` to :meth:`SwitchRule.step`, which returns a boolean ``(N, A)``
array: where it is true the HC samples a new option (it may equal the old one) and a new segment begins;
elsewhere the running sub-policy keeps acting. :meth:`SwitchRule.reset` starts new episodes for the games
in a mask, so per-episode state (counters, thresholds) never leaks from one episode into the next.

Four rules (thesis §4.2):

``every``
    a decision every step (the HC is an ordinary per-step policy over options).
``fixed``
    a decision every ``n`` steps, counted per agent from the start of its episode: steps 0, n, 2n, ...
    (the published code shared one counter across agents and never reset it per episode -- a defect).
``confidence`` (the default)
    thesis §4.2 and Algorithm 6 as the text states them. The HC's *confidence* is
    ``c = 1 - H(p) / ln K`` (:func:`confidence`): one minus the information entropy of its option
    distribution over that of the uniform one, so ``c`` is in [0, 1], 1 when certain and 0 when uniform.
    Per agent a threshold ``theta`` is set to ``c_max`` at the start of each episode ("initialize switching
    threshold") and after every decision ("set new threshold"). Each step: if ``c >= theta`` the HC decides
    (samples an option, possibly the same one) and ``theta = c_max``; otherwise the running option holds and
    ``theta = max(theta - c_delta, 0)`` ("modify threshold"). The first step of an episode always decides
    (each agent needs an option). With ``c_delta = 0`` (the default) the threshold is the thesis's constant
    one: an uncertain HC (``c < c_max``) holds its option, a confident one decides every step, so segments
    are long early in training and shorten as the HC grows confident. ``c_delta > 0`` is the "dynamic
    threshold" the thesis says can be added: a hold lasts at most about ``(c_max - c) / c_delta`` steps.
``confidence-code``
    Algorithm 6 in the published code's form, kept selectable. The HC's *uncertainty* is
    ``u = mean_k(-p_k ln p_k)`` (:func:`uncertainty`: the entropy divided by ``K``; lower = more
    confident). Per agent a threshold ``theta`` starts each episode at ``theta_init = 1.0`` (above any
    possible ``u`` for K <= 20, since ``u <= ln(K) / K <= 0.37``, so the first step always switches). Each
    step: if ``u < theta`` the HC switches and ``theta = u``; otherwise ``theta = max(theta + c_delta,
    c_floor)`` (the bar relaxes by ``c_delta`` per step until the HC's current confidence clears it). Since
    ``theta`` is reset to the current ``u`` at each switch, an HC whose uncertainty merely fluctuates switches
    every one to three steps, whatever its confidence: the opposite of §4.2's "longer trajectories early in
    training when confidence is low". Its parameters are ``hc.code_c_delta`` and ``hc.c_floor`` (defaults
    0.01 and 0.10, the values of every published trial).

How the thesis's two factorial parameters map onto the ``confidence`` rule: ``c_max`` is the confidence the
HC must reach before it may switch (the threshold each segment starts with, ``hc.c_max``), and ``c_delta``
is how much that bar drops per step of a hold (``hc.c_delta``; 0 keeps it constant, as in the thesis's runs).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..game.config import ConfigError

__all__ = ["HCConfig", "SwitchRule", "EveryStep", "FixedStep", "Confidence", "ConfidenceCode", "make_rule",
           "uncertainty", "confidence", "RULES"]


def uncertainty(probs: np.ndarray) -> np.ndarray:
    """``mean_k(-p_k ln p_k)`` over the last axis (0 ln 0 = 0): the entropy divided by the option count."""
    p = np.asarray(probs, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return terms.mean(axis=-1)


def confidence(probs: np.ndarray) -> np.ndarray:
    """``1 - H(p) / ln K`` over the last axis, in [0, 1] (1: one option certain, 0: uniform; 1 when K = 1),
    rounded to 12 decimals so that rounding noise in ``p`` cannot turn a uniform distribution's 0 negative."""
    p = np.asarray(probs, np.float64)
    k = p.shape[-1]
    if k <= 1:
        return np.ones(p.shape[:-1], np.float64)
    c = 1.0 - uncertainty(p) * k / np.log(k)
    return np.clip(np.round(c, 12), 0.0, 1.0)


def _check_unit(field: str, v: Any, lo: float = 0.0, hi: float = 1.0) -> float:
    if not (isinstance(v, int | float) and not isinstance(v, bool) and lo <= v <= hi):
        raise ConfigError(f"hc.{field} = {v!r} is not allowed; expected a number in [{lo:g}, {hi:g}]")
    return float(v)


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
    """Thesis §4.2 / Algorithm 6 (module docstring): decide where the HC's confidence reaches the threshold
    ``theta`` (then ``theta = c_max``), else hold the option and lower ``theta`` by ``c_delta`` (not below 0)."""

    name = "confidence"

    def __init__(self, c_max: float = 0.6, c_delta: float = 0.0) -> None:
        self.c_max = _check_unit("c_max", c_max)
        self.c_delta = _check_unit("c_delta", c_delta)

    def _alloc(self) -> None:
        self.theta = np.zeros(self.shape, np.float64)
        #: Whether the agent's next step is the first of its episode (it always decides).
        self.first = np.zeros(self.shape, np.bool_)
        #: The last step's confidence ``c`` per agent (for logging).
        self.last_c = np.zeros(self.shape, np.float64)

    def reset(self, mask: np.ndarray | None) -> None:
        """Start the masked games' episodes: thresholds at ``c_max``, and a decision on the next step."""
        m = self._mask(mask)
        self.theta[m] = self.c_max
        self.first[m] = True

    def step(self, probs: np.ndarray) -> np.ndarray:
        """Decide where ``c >= theta`` or the episode starts (then ``theta = c_max``); elsewhere
        ``theta = max(theta - c_delta, 0)`` (rounded to 12 decimals, so ``k`` equal steps land exactly)."""
        c = confidence(probs)
        if c.shape != self.shape:
            raise ValueError(f"probs has shape {np.shape(probs)}; expected ({self.shape[0]}, {self.shape[1]}, K)")
        switch = self.first | (c >= self.theta)
        lowered = np.round(np.maximum(self.theta - self.c_delta, 0.0), 12)
        self.theta = np.where(switch, self.c_max, lowered)
        self.first = np.zeros(self.shape, np.bool_)
        self.last_c = c
        return switch


class ConfidenceCode(SwitchRule):
    """Algorithm 6 in the published code's form (module docstring): switch when the HC's uncertainty drops below
    a threshold that is reset to the uncertainty at each switch and relaxes by ``c_delta`` per step."""

    name = "confidence-code"

    def __init__(self, c_delta: float = 0.01, c_floor: float = 0.10, theta_init: float = 1.0) -> None:
        self.c_delta = _check_unit("code_c_delta", c_delta)
        self.c_floor = _check_unit("c_floor", c_floor)
        self.theta_init = _check_unit("theta_init", theta_init, 0.0, 10.0)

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
RULES: dict[str, type[SwitchRule]] = {"every": EveryStep, "fixed": FixedStep, "confidence": Confidence,
                                      "confidence-code": ConfidenceCode}


def make_rule(name: str, **kwargs: Any) -> SwitchRule:
    """The switching rule ``name`` (a key of :data:`RULES`) with its parameters."""
    if name not in RULES:
        raise ConfigError(f"hc.switching = {name!r} is not allowed; expected one of {', '.join(RULES)}")
    return RULES[name](**kwargs)


#: Each rule's own ``HCConfig`` parameters and their defaults: a parameter of one rule set away from its default
#: under another rule is refused (it would be silently ignored).
_RULE_FIELDS: dict[str, dict[str, float]] = {
    "confidence": {"c_max": 0.6, "c_delta": 0.0},
    "confidence-code": {"code_c_delta": 0.01, "c_floor": 0.10},
}
#: ``hc.c_delta`` of configs written before the ``confidence-code`` rule existed (then the default of every rule):
#: still read under ``fixed`` and ``every`` so that their old checkpoints load.
_LEGACY_C_DELTA = 0.01


@dataclass(frozen=True)
class HCConfig:
    """The hierarchical controller's settings (``TrainConfig.hc``).

    ``library`` is a sub-policy library file (:mod:`hrlctf.rl.hierarchy`); empty means flat PPO (no HC).
    ``switching`` picks the rule (``confidence``, ``confidence-code``, ``fixed``, ``every``); ``fixed_steps`` is
    the fixed rule's ``n``; ``c_max`` / ``c_delta`` the confidence rule's threshold and its per-step decrease,
    ``code_c_delta`` / ``c_floor`` the confidence-code rule's parameters (module docstring). Setting one rule's
    parameter under another rule is a :class:`ConfigError`.
    ``deterministic_subpolicies`` makes the frozen sub-policies take their most likely action.

    ``finetune`` (off by default, as in the thesis) lets the sub-policies learn too: after the HC's own PPO update
    each iteration, a PPO update of the sub-policies on every step they acted, on the env reward
    (:meth:`hrlctf.rl.trainer.Trainer.update`). ``finetune_lr`` is their Adam's learning rate (0: the run's
    ``ppo.lr``). Fine-tuning needs a library and stochastic sub-policies.

    Configs of checkpoints written before ``confidence-code`` existed (``switching = "confidence"``,
    ``c_delta = 0.01``, ``c_floor = 0.1``) load as they are and run today's ``confidence`` rule with
    ``c_delta = 0.01``.
    """

    library: str = ""
    switching: str = "confidence"
    fixed_steps: int = 4
    c_max: float = 0.6
    c_delta: float = 0.0
    code_c_delta: float = 0.01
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
        self._check_rule_fields()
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

    def _check_rule_fields(self) -> None:
        """Refuse a parameter of another rule than ``switching`` set away from its default."""
        for rule, fields in _RULE_FIELDS.items():
            if rule == self.switching:
                continue
            for field, default in fields.items():
                value = getattr(self, field)
                if value == default or (field == "c_delta" and self.switching in ("fixed", "every")
                                        and value == _LEGACY_C_DELTA):
                    continue
                own = _RULE_FIELDS.get(self.switching)
                theirs = f"its parameters are {' and '.join(f'hc.{f}' for f in own)}" if own else "it has none"
                raise ConfigError(f"hc.{field} = {value!r} is not allowed with hc.switching = {self.switching!r}: "
                                  f"hc.{field} belongs to hc.switching = {rule!r} (leave it at {default:g}); "
                                  f"{theirs}")

    def rule(self) -> SwitchRule:
        """A fresh switching rule of this config (call :meth:`SwitchRule.allocate` before use)."""
        if self.switching == "fixed":
            return FixedStep(self.fixed_steps)
        if self.switching == "confidence":
            return Confidence(self.c_max, self.c_delta)
        if self.switching == "confidence-code":
            return ConfidenceCode(self.code_c_delta, self.c_floor)
        return make_rule(self.switching)
