"""Sub-rewards for training sub-policies (thesis Table 4.1), and how users add their own.

A sub-reward is a function ``fn(step: StepInfo) -> (N, A) array`` called once per batched env step with what
that step produced. The trainer trains on ``weight * fn(step) + (1 - weight) * env_reward`` (the published
code used 0.8 / 0.2; ``TrainConfig.sub_reward_weight``). ``TrainConfig.sub_reward`` names it: one of the
built-ins below, or ``"package.module:function"`` for a user's own function (imported on use, so a user adds a
sub-policy without touching library code).

Built-ins (``attack`` and ``scout`` are team-level: every agent of the team gets the same value):

``attack``
    ``+1`` per enemy ground unit eliminated in the step.
``scout``
    ``+1`` when the team captures the enemy flag.
``defend``
    per agent: ``-1`` in the step the agent is eliminated; at the end of an episode, to each agent alive then,
    ``-1`` if the team's own flag was captured, else ``+1``. So an agent's defend return is ``+1`` if it held out
    with the flag and ``-1`` otherwise (flag lost or agent eliminated, counted once): a defender that dies has not
    defended the flag (thesis Table 4.1: "Defend flag (+1)"), and dying is no better than losing the flag. The
    penalty comes in the death step, so it reaches an agent whose sample stream ends there
    (``ppo.after_death = "end"``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..game.config import ConfigError

__all__ = ["StepInfo", "SubReward", "SUB_REWARDS", "resolve_sub_reward", "attack", "scout", "defend"]


@dataclass(frozen=True)
class StepInfo:
    """One batched env step as a sub-reward sees it.

    ``team``: 0 blue / 1 red; ``agents`` / ``enemies``: unit indices (layout order) of the controlled team and of
    the other; ``env_reward`` (N, A) the environment's agent rewards; ``terminated`` / ``truncated`` (N,);
    ``info`` the vector env's info dict (``died`` (N, U), ``captured_by`` (N, 2), ``winner``, and, for the games
    that ended in the step, ``final_idx`` with their ``final_state``: :meth:`alive_at_end`).
    """

    team: int
    agents: np.ndarray
    enemies: np.ndarray
    enemy_is_air: np.ndarray
    env_reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, Any]

    def team_value(self, per_game: np.ndarray) -> np.ndarray:
        """Broadcast a per-game value (N,) to every agent: (N, A) float32."""
        return np.repeat(np.asarray(per_game, np.float32)[:, None], self.agents.size, axis=1)

    def alive_at_end(self) -> np.ndarray:
        """(N, A) bool: for each game that ended in this step, whether each agent was alive at its end (from
        ``info["final_idx"]`` and ``info["final_state"].alive``, the state the game ended in); False for games
        still running. A ``ValueError`` if a game ended and ``info`` lacks them."""
        out = np.zeros((self.terminated.shape[0], self.agents.size), np.bool_)
        if not (np.asarray(self.terminated) | np.asarray(self.truncated)).any():
            return out
        idx, final = self.info.get("final_idx"), self.info.get("final_state")
        if idx is None or (len(idx) and final is None):
            raise ValueError("info has no 'final_idx' / 'final_state' (the state each finished game ended in, as "
                             "the vector envs give it); a per-agent end-of-episode sub-reward needs them")
        idx = np.asarray(idx, np.int64)
        if idx.size:
            out[idx] = np.asarray(final.alive)[:, self.agents]
        return out


SubReward = Callable[[StepInfo], np.ndarray]


def attack(step: StepInfo) -> np.ndarray:
    """``+1`` per enemy ground unit eliminated in this step."""
    died = step.info["died"][:, step.enemies] & ~step.enemy_is_air
    return step.team_value(died.sum(axis=1))


def scout(step: StepInfo) -> np.ndarray:
    """``+1`` when the team captures the enemy flag."""
    return step.team_value(step.info["captured_by"][:, 1 - step.team] >= 0)


def defend(step: StepInfo) -> np.ndarray:
    """``-1`` to an agent in the step it is eliminated; at an episode's end, to each agent alive then, ``-1`` if the
    own flag was captured, otherwise ``+1``."""
    died = step.info["died"][:, step.agents]
    lost = step.info["captured_by"][:, step.team] >= 0
    at_end = (step.terminated | step.truncated)[:, None] & step.alive_at_end()
    out = np.where(at_end, np.where(lost[:, None], -1.0, 1.0), np.where(died, -1.0, 0.0))
    return out.astype(np.float32)


#: The built-in sub-rewards by name.
SUB_REWARDS: dict[str, SubReward] = {"attack": attack, "scout": scout, "defend": defend}


def resolve_sub_reward(spec: str) -> SubReward | None:
    """The sub-reward named ``spec``: ``""`` (none), a built-in name, or ``"module:function"``."""
    if spec == "":
        return None
    if spec in SUB_REWARDS:
        return SUB_REWARDS[spec]
    if ":" not in spec:
        raise ConfigError(f"sub_reward = {spec!r} is not allowed; expected '', one of "
                          f"{', '.join(SUB_REWARDS)}, or 'package.module:function'")
    mod_name, _, fn_name = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(mod_name), fn_name)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"sub_reward = {spec!r} cannot be loaded: {e}") from None
    if not callable(fn):
        raise ConfigError(f"sub_reward = {spec!r} is not a function")
    return fn
