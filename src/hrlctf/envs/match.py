"""One 2D match of two players on the engine (``hrlctf play``), its result, and the one-line summary of a match.

A player is anything with the heuristics' ``seed / reset / act(state)`` interface (see :mod:`hrlctf.players`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.render import render_frame
from ..game.state import REASONS
from .config import TEAMS

__all__ = ["MatchResult", "play_match", "match_summary", "policy_seed"]


def match_summary(winner: int, reason: str, steps: int, ground_left: tuple[int, int], kills: tuple[int, int],
                  blue: str, red: str) -> str:
    """One line, e.g.

    ``blue (astar) won by capture at step 37 — 3 blue and 1 red ground units left; kills: blue 3, red 1``.
    """
    names = (blue, red)
    if winner in (0, 1):
        head = f"{TEAMS[winner]} ({names[winner]}) won by {reason} at step {steps}"
    else:
        head = f"draw ({blue} vs {red}) by {reason} at step {steps}"
    b, r = ground_left
    return f"{head} — {b} blue and {r} red ground units left; kills: blue {kills[0]}, red {kills[1]}"


@dataclass
class MatchResult:
    """The outcome of :func:`play_match`."""

    winner: int  # 0 blue, 1 red, 2 draw
    reason: str  # "capture", "elimination" or "time limit"
    steps: int
    ground_left: tuple[int, int]  # alive ground units of blue and red at the end
    kills: tuple[int, int]  # enemy units killed by blue and by red
    frames: list[np.ndarray]

    def summary(self, blue: str, red: str) -> str:
        """One line (see :func:`match_summary`) naming the players ``blue`` and ``red``."""
        return match_summary(self.winner, self.reason, self.steps, self.ground_left, self.kills, blue, red)


def policy_seed(seed: int, team: int) -> np.ndarray:
    """Independent (N=1,) int64 seeds for the two sides of a match."""
    s = np.random.SeedSequence([seed, 1 + team]).generate_state(1, np.uint64)[0] >> np.uint64(2)
    return np.array([int(s)], np.int64)


def _options(policies: tuple[Any, Any], sides: tuple[slice, slice]) -> dict[int, tuple[int, str]] | None:
    """``{world unit index: (option index, name)}`` of the players that report their current options."""
    out: dict[int, tuple[int, str]] = {}
    for p, side in zip(policies, sides, strict=True):
        current = getattr(p, "current_options", None)
        opts = current() if callable(current) else None
        if opts:
            out.update({side.start + i: o for i, o in enumerate(opts)})
    return out or None


def _decide(policies: tuple[Any, Any], sides: tuple[slice, slice], actions: np.ndarray, state: Any,
            teams: tuple[int, ...]) -> np.ndarray:
    """Ask the players of ``teams`` for their actions on ``state`` and write them into ``actions`` (returned)."""
    for t in teams:
        a = np.asarray(policies[t].act(state))
        n_side = sides[t].stop - sides[t].start
        if a.shape != (1, n_side):
            raise ValueError(f"the {TEAMS[t]} policy returned actions of shape {a.shape}; expected (1, {n_side})")
        actions[:, sides[t]] = a
    return actions


def play_match(cfg: GameConfig, blue: Any, red: Any, seed: int = 0, render: bool = True, team_view: int | None = 0,
               cell: int = 24) -> MatchResult:
    """Play one game of ``blue`` against ``red`` on an :class:`~hrlctf.game.engine.Engine` (N = 1).

    With ``render``, every state (the initial one and one per step) is drawn with
    :func:`~hrlctf.game.render.render_frame` (``team_view``'s observation beside the map). A player with
    ``current_options()`` (a hierarchical controller, :class:`~hrlctf.rl.policy.PolicyPlayer`) has the
    sub-policy each of its units ran in the step drawn as a coloured ring and letter on the unit. A team with a
    unit type taking several decisions per step (``decisions``) is asked again after each of its decisions, on
    the new state.
    """
    if seed < 0:
        raise ValueError(f"seed = {seed} is not allowed; expected an integer >= 0")
    engine = Engine(cfg)
    state = engine.new_state(1, seeds=seed)
    lay = state.layout
    sides = (lay.team_slice(0), lay.team_slice(1))
    policies = (blue, red)
    mask = np.ones(1, np.bool_)
    for t, p in enumerate(policies):
        p.seed(policy_seed(seed, t))
        p.reset(state, mask)
    actions = np.zeros((1, lay.n_units), np.int8)
    frames = [render_frame(state, 0, team_view, cfg, cell)] if render else []
    kills = [0, 0]
    for _ in range(cfg.max_steps + 1):
        if state.done[0]:
            break
        _decide(policies, sides, actions, state, (0, 1))
        res = engine.step(state, actions, redecide=lambda st, phase: _decide(policies, sides, actions, st,
                                                                             engine.phase_teams(phase)))
        kills[0] += int(res.died[0, sides[1]].sum())
        kills[1] += int(res.died[0, sides[0]].sum())
        if render:
            frames.append(render_frame(state, 0, team_view, cfg, cell, events=res, options=_options(policies, sides)))
    ground = state.alive[0] & ~lay.is_air
    return MatchResult(
        winner=int(state.winner[0]),
        reason=REASONS[int(state.reason[0])],
        steps=int(state.t[0]),
        ground_left=(int(ground[sides[0]].sum()), int(ground[sides[1]].sum())),
        kills=(kills[0], kills[1]),
        frames=frames,
    )
