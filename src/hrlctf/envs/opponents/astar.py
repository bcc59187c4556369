"""``astar``: the shortest path to the enemy flag, re-planned every step."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ...game.paths import bfs_distances, bfs_run_distances
from ...game.state import GameState
from .base import _MapOpponent
from .grid import (
    _EN_G,
    _INF,
    _OWN_G,
    _build_occ,
    _claim,
    _descend,
    _follow_static,
    _greedy,
    _inb,
    _min_landing,
    _static_route,
    _unit,
)
from .kernels import drivers


@njit(cache=True)
def _astar_game(i, board, buf, rng, out):
    """``astar``'s moves for game ``i`` (:class:`AStarOpponent`)."""
    (obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full, occ, fields,
     free, dist, queue) = board
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    et = 1 - team
    fr = flags[i, et, 0]
    fc = flags[i, et, 1]
    need = False
    for k in range(units.shape[0]):
        u = units[k]
        if alive[i, u] and not is_air[u]:
            need = True
    if need:
        # Every seen ground unit's cell is blocked. A unit's own cell being blocked too changes
        # nothing for it: its decreasing neighbours' shortest paths never pass through it, so one
        # field per game equals a BFS per unit with its own cell excepted.
        for r in range(h):
            for c in range(w):
                free[i, r, c] = 1 if (obstacles[i, r, c] == 0 and (occ[i, r, c] & (_OWN_G | _EN_G)) == 0) else 0
        if _inb(fr, fc, h, w) and obstacles[i, fr, fc] == 0:
            free[i, fr, fc] = 1
    dyn_ok = False  # dist[i] holds the shared speed-1 dynamic field
    stat_sp = 0  # speed (> 1) whose static run field is in buf.dist2[i]
    for k in range(units.shape[0]):
        out[i, k] = 0
        u, r, c, sp, air, ok = _unit(i, k, units, pos, alive, speed, is_air, h, w)
        if not ok:
            continue
        if air:
            a = _greedy(i, r, c, fr, fc, sp, True, obstacles, territory, team, False, occ, rng)
        elif r == fr and c == fc:
            a = 0
        else:
            if sp == 1:
                if not dyn_ok:
                    bfs_distances(free[i], fr, fc, dist[i], queue[i])
                    dyn_ok = True
                best = _min_landing(i, r, c, sp, False, dist[i], obstacles, occ)
                cur = best + 1
            else:
                # runs of several cells: the shared-field shortcut does not hold (a blocked own cell
                # would stop runs beside it), so one run-graph field per unit, own cell excepted
                free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
                bfs_run_distances(free[i], fr, fc, sp, dist[i], queue[i])
                free[i, r, c] = 0
                dyn_ok = False
                cur = np.int64(dist[i, r, c])
                best = cur - 1 if cur > 0 else np.int64(_INF)
            if best < _INF:
                # move onto a shortest path's next cell; wait if teammates claimed all of them
                a = _descend(i, r, c, sp, False, dist[i], cur, obstacles, territory, team, False, occ, True, rng)
            else:
                # units block every path: follow the static field (into an occupied cell if need be)
                field, stat_sp = _static_route(
                    i, sp, stat_sp, obstacles, fields, et, flags, buf.free2, buf.dist2, queue
                )
                a = _follow_static(i, r, c, sp, field, obstacles, territory, team, occ, rng)
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


_ASTAR = drivers(_astar_game)


class AStarBuffers(NamedTuple):
    """``astar``'s own per-game scratch (the board's ``free`` and ``dist`` hold the dynamic field): the free grid
    and the field of the static run field."""

    free2: np.ndarray
    dist2: np.ndarray


class AStarOpponent(_MapOpponent):
    """Shortest path to the enemy flag, re-planned every step.

    Each step a BFS distance field from the enemy flag is computed over the free cells, with the
    current cells of the other ground units (own, and enemies the team sees) counted as blocked
    (the moving unit's own cell and the flag cell excepted); each ground unit steps to a neighbour
    that decreases the distance (random tie-break from the game's stream; a neighbour a teammate
    already claimed this step is skipped, so the unit waits a step). With uniform step costs BFS
    gives exactly the shortest paths A* finds (A* with an admissible heuristic returns a shortest
    path, and every shortest path is a steepest descent of the BFS field); one field per game
    serves all speed-1 units (:func:`hrlctf.game.paths.bfs_distances`). When units block every
    path, the static (obstacle-only) field is followed instead (stepping behind a unit that may
    move on); when the flag is unreachable the unit stays.

    A unit of speed ``s > 1`` moves ``s`` cells straight per action and cannot stop on a cell with
    free space behind it, so it plans on that move graph instead: the fewest actions to land on
    the flag (:func:`hrlctf.game.paths.bfs_run_distances`, per unit, own cell excepted), choosing the action whose
    landing cell lowers it. UAVs fly straight-line greedy toward the enemy flag.
    """

    random_only_on_ties = True
    name = "astar"

    def _alloc(self, n: int, h: int, w: int) -> None:
        self._free2 = np.zeros((n, h, w), np.uint8)
        self._dist2 = np.zeros((n, h, w), np.int32)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        self._drive(_ASTAR, state, active, AStarBuffers(self._free2, self._dist2), self._tie_stream(), out)
