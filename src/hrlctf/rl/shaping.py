"""Potential-based reward shaping (Ng, Harada & Russell 1999) for the CTF game.

A shaped reward ``r + gamma * Phi(s') - Phi(s)`` leaves the optimal policies of the game unchanged, because
over an episode the shaping terms telescope to ``-Phi(s_0)`` (a constant of the start state) when
``Phi`` is zero at terminal states; it only changes how fast PPO finds them. The potential here has two
parts, both measured in path lengths (4-neighbour BFS around obstacles) and normalised by ``H + W``:

``attack``
    per agent: ``-attack * d(agent, enemy flag) / (H + W)`` for a living ground agent (air units cannot
    capture, so their attack term is 0). Walking towards the enemy flag earns about ``attack / (H + W)``
    per cell.
``defend``
    per team, given to each living agent: ``-defend * (1 - d_min / (H + W))`` where ``d_min`` is the path
    length from the team's own flag to the nearest living enemy ground unit (``H + W`` when there is none).
    Keeping enemies away from the own flag, or eliminating them, raises it.

A dead agent's potential is 0 when its stream ends at its death (``ppo.after_death = "end"``), as is every
agent's at the end of a game that terminated. When the stream of a dead agent goes on until the game ends
(``ppo.after_death = "team"``, where its value is the mean value of its living teammates), its potential is the
mean potential of its living teammates, so that its shaped return stays consistent with the value it is given;
the stream still ends with potential 0, so the shaping terms still telescope.

A game truncated by the step limit is not terminal: its final state's potential is used, so
the truncation bootstrap stays exact. The trainer logs the unshaped environment return, and evaluation
always plays the unshaped game.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..game.config import require
from ..game.paths import bfs_distances
from ..game.state import GameState

__all__ = ["ShapingConfig", "FlagDistances", "potential", "dead_take_team_mean"]


@dataclass(frozen=True)
class ShapingConfig:
    """Weights of the two potential terms (module docstring); both 0 (the default) turns shaping off.

    ``dead`` is a dead agent's potential: ``"auto"`` is 0 when its stream ends at its death and its living
    teammates' mean when it goes on (``ppo.after_death``); ``"zero"`` and ``"team"`` force one of them (both keep
    the shaping terms telescoping, since every stream ends with potential 0; they differ in what a death earns at
    once: ``"zero"`` pays the dying agent ``-Phi``, a bonus for dying far from the enemy flag under ``attack``).
    """

    attack: float = 0.0
    defend: float = 0.0
    dead: Literal["auto", "zero", "team"] = "auto"

    def validate(self, name: str) -> None:
        """Raise :class:`~hrlctf.game.config.ConfigError` naming ``name.<field>`` for a bad weight."""
        for f in ("attack", "defend"):
            v = getattr(self, f)
            require(isinstance(v, int | float) and not isinstance(v, bool) and 0.0 <= v <= 100.0,
                   f"{name}.{f}", "a number in [0, 100] (0 = off)", v)
        require(self.dead in ("auto", "zero", "team"), f"{name}.dead", "'auto', 'zero' or 'team'", self.dead)

    @property
    def enabled(self) -> bool:
        """Whether any term is on."""
        return self.attack > 0.0 or self.defend > 0.0

    def dead_take_team(self, team_after_death: bool) -> bool:
        """Whether a dead agent's potential is its living teammates' mean, in a run whose dead agents' streams go
        on (``team_after_death``) or not."""
        return self.dead == "team" or (self.dead == "auto" and team_after_death)


class FlagDistances:
    """BFS path lengths from each team's flag over each game's map, cached per map.

    ``fields(state)`` returns ``(N, 2, H, W)`` int32 (unreachable cells: ``H + W``). The cache key is the
    game's ``map_id``, checked against the stored obstacles and flags, so a changed map pool is recomputed.
    """

    def __init__(self) -> None:
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _field(self, obstacles: np.ndarray, flags: np.ndarray, map_id: int) -> np.ndarray:
        hit = self._cache.get(map_id)
        if hit is not None and np.array_equal(hit[0], obstacles) and np.array_equal(hit[1], flags):
            return hit[2]
        h, w = obstacles.shape
        free = (obstacles == 0).astype(np.uint8)
        out = np.empty((2, h, w), np.int32)
        queue = np.empty(h * w, np.int32)
        for t in range(2):
            bfs_distances(free, int(flags[t, 0]), int(flags[t, 1]), out[t], queue)
        out[out < 0] = h + w
        self._cache[map_id] = (obstacles.copy(), flags.copy(), out)
        return out

    def fields(self, state: GameState) -> np.ndarray:
        """``(N, 2, H, W)``: ``[game, team]`` is the distance field from that team's flag."""
        return np.stack([self._field(state.obstacles[i], state.flags[i], int(state.map_id[i]))
                         for i in range(state.n_games)])


def potential(state: GameState, team: int, fields: np.ndarray, cfg: ShapingConfig,
              dead_take_team: bool = False) -> np.ndarray:
    """The potential ``(N, agents)`` float32 of ``team``'s agents (the team's units in layout order).

    A dead agent's potential is 0, or with ``dead_take_team`` the mean over its game's living teammates (0 where
    none lives)."""
    lay = state.layout
    agents = lay.team_units(team)
    enemies = lay.team_units(1 - team)
    enemies = enemies[~lay.is_air[enemies]]
    n = state.n_games
    h, w = state.shape
    scale = float(h + w)
    gi = np.arange(n)[:, None]
    phi = np.zeros((n, agents.size), np.float32)
    if cfg.attack > 0.0:
        pa = state.pos[:, agents].astype(np.intp)
        d = fields[gi, 1 - team, pa[..., 0], pa[..., 1]]
        phi -= np.float32(cfg.attack / scale) * d * ~lay.is_air[agents]
    if cfg.defend > 0.0:
        if enemies.size:
            pe = state.pos[:, enemies].astype(np.intp)
            d = np.where(state.alive[:, enemies], fields[gi, team, pe[..., 0], pe[..., 1]], h + w)
            dmin = np.minimum(d.min(axis=1), h + w)
        else:
            dmin = np.full(n, h + w)
        phi -= np.float32(cfg.defend) * (1.0 - dmin / scale)[:, None].astype(np.float32)
    alive = state.alive[:, agents]
    return dead_take_team_mean(phi, alive) if dead_take_team else phi * alive


def dead_take_team_mean(values: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """``values`` (games, agents) with the dead agents' entries (``~alive``) set to the mean over the game's living
    agents, or to 0 where none lives (``ppo.after_death = "team"``: values and potentials of the dead)."""
    n_alive = alive.sum(axis=1, keepdims=True)
    mean = (values * alive).sum(axis=1, keepdims=True) / np.maximum(n_alive, 1)
    return np.where(alive, values, mean).astype(values.dtype, copy=False)
