"""``raid``: to the enemy flag around its defenders."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ...game.config import GameConfig
from ...game.paths import bfs_distances
from ...game.state import GameState
from .base import _MapOpponent
from .grid import _DC, _DR, _INF, _build_occ, _claim, _greedy, _inb, _seen_enemy_ground, _unit
from .kernels import drivers


@njit(cache=True)
def _keep_away(i, r, c, obstacles, territory, pos, alive, unit_team, is_air, team, vis, full):
    """The move (stay included) of a ground unit at ``(r, c)`` whose landing cell is farthest (Chebyshev,
    counted up to 3: beyond one enemy step of attack range) from the seen enemy ground units standing in their
    own territory; ties go to a cell of the own territory, then to staying, then to the first in action order.
    Only obstacles and the map edge rule a cell out: a unit in the way blocks the move, which is a stay."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    best = -1
    move = 0
    for a in range(5):
        nr = r + _DR[a]
        nc = c + _DC[a]
        if not _inb(nr, nc, h, w) or obstacles[i, nr, nc] != 0:
            continue
        near = 3
        for v in range(pos.shape[1]):
            if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                continue
            if territory[i, pos[i, v, 0], pos[i, v, 1]] == team:
                continue
            near = min(near, max(abs(nr - pos[i, v, 0]), abs(nc - pos[i, v, 1])))
        score = 4 * near + (2 if territory[i, nr, nc] == team else 0) + (1 if a == 0 else 0)
        if score > best:
            best = score
            move = a
    return move


@njit(cache=True)
def _raid_step(i, r, c, dist, obstacles, territory, pos, alive, unit_team, is_air, team, vis, full):
    """A ground raider's move: to the neighbour that lowers ``dist[i]`` (the blocked field to the enemy flag) most,
    the first such in action order; :func:`_keep_away` when the blocks cut it off from the flag."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    here = dist[i, r, c]
    best = here if here >= 0 else _INF
    move = 0
    for a in range(1, 5):
        nr = r + _DR[a]
        nc = c + _DC[a]
        if _inb(nr, nc, h, w) and 0 <= dist[i, nr, nc] < best:
            best = dist[i, nr, nc]
            move = a
    if best == _INF:
        move = _keep_away(i, r, c, obstacles, territory, pos, alive, unit_team, is_air, team, vis, full)
    return move


@njit(cache=True)
def _raid_game(i, board, buf, rng, out):
    """``raid``'s moves for game ``i``: one BFS field to the enemy flag over the free cells, with every cell within
    ``margin`` (Chebyshev; ``home_margin`` for cells of the own territory) of a seen enemy ground unit standing
    in its own territory blocked (the flag cell stays open); each ground unit steps to the neighbour that lowers
    it most (the first such move in action order). A unit the blocks cut off from the flag steps to the cell
    (staying included) farthest from those enemies, up to 3, the own territory and then staying preferred on
    ties (:func:`_keep_away`). UAVs fly straight-line greedy toward the enemy flag."""
    (obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full, occ, fields,
     free, dist, queue) = board
    margin, home_margin = buf
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    nu = pos.shape[1]
    reach = max(margin, home_margin)
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    for r in range(h):
        for c in range(w):
            free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
    for v in range(nu):
        if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
            continue
        vr = pos[i, v, 0]
        vc = pos[i, v, 1]
        if territory[i, vr, vc] == team:
            continue
        for r in range(max(0, vr - reach), min(h, vr + reach + 1)):
            for c in range(max(0, vc - reach), min(w, vc + reach + 1)):
                d = max(abs(r - vr), abs(c - vc))
                if d <= (home_margin if territory[i, r, c] == team else margin):
                    free[i, r, c] = 0
    tr = flags[i, 1 - team, 0]
    tc = flags[i, 1 - team, 1]
    free[i, tr, tc] = 1
    bfs_distances(free[i], tr, tc, dist[i], queue[i])
    for k in range(units.shape[0]):
        out[i, k] = 0
        u, r, c, sp, air, ok = _unit(i, k, units, pos, alive, speed, is_air, h, w)
        if not ok:
            continue
        if not air:
            out[i, k] = _raid_step(i, r, c, dist, obstacles, territory, pos, alive, unit_team, is_air, team, vis, full)
            continue
        a = _greedy(i, r, c, tr, tc, sp, True, obstacles, territory, team, False, occ, rng)
        _claim(i, r, c, a, sp, True, obstacles, occ)
        out[i, k] = a


_RAID = drivers(_raid_game)


class RaidArgs(NamedTuple):
    """``raid``'s settings: the blocked margins around seen defenders, away and in the own territory."""

    margin: int
    home_margin: int


class RaidOpponent(_MapOpponent):
    """Raids the enemy flag around its defenders: each step a BFS field to the enemy flag over the free cells
    in which every cell within :attr:`margin` (default 2, Chebyshev) of a seen enemy ground unit standing in
    its own territory is blocked, :attr:`home_margin` (default 2) for the cells of the own territory; each
    ground unit steps down it. A unit the blocks cut off keeps away from those enemies (the move whose landing
    cell is farthest from them, up to 3; the own territory, then staying, preferred on ties). In enemy
    territory a lone intruder next to a defender dies (the territory bias), so the detour is worth its steps;
    at home a fight across the border is even (each survives 2/3 under bias 2), so the raider waits out of
    reach for a gap instead; against undefended flags it is A*'s shortest path. UAVs fly straight-line greedy
    toward the enemy flag. A ground unit of speed ``s > 1`` judges only the first cell of each run.

    Its win rates, and what ``home_margin`` and the keep-away move changed: ``docs/performance.md``, "Heuristic
    opponents".
    """

    random_only_on_ties = True
    name = "raid"

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, margin: int = 2,
                 home_margin: int = 2) -> None:
        super().__init__(cfg, team, parallel)
        for key, v in (("margin", margin), ("home_margin", home_margin)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{key} = {v!r} is not allowed; expected an integer >= 0")
        self.margin = margin
        self.home_margin = home_margin

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        self._drive(_RAID, state, active, RaidArgs(self.margin, self.home_margin), self._tie_stream(), out)
