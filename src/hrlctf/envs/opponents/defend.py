"""``defend``: guards the own flag from inside the own territory (guard cells, chasing intruders)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ...game.config import GameConfig
from ...game.paths import bfs_distances
from ...game.state import GameState
from .base import _MapOpponent
from .grid import (
    _INF,
    _build_occ,
    _claim,
    _descend,
    _go_home,
    _greedy,
    _inb,
    _nearest_intruder,
    _nearest_seen_d2,
    _seen_intruder,
    _unit,
)
from .kernels import drivers


@njit(cache=True)
def _guard_fields(mask, obstacles, territory, flags, team, fields, tfree, dist, queue, gcells, guard, sit):
    """Guard cells around the own flag and, per defender slot ``g``, the BFS field ``guard[i, g]`` to
    its cell through own-territory free cells.

    Guard cells are the own-territory cells nearest the flag by path through own territory (the
    flag itself excluded), nearer the enemy flag first, then row-major; slot ``g`` takes the
    ``g``-th (cyclically when there are fewer cells than defenders; the flag when there are none).
    With ``sit`` slot 0 is the flag cell itself and the others take the guard cells in that order.
    """
    n, h, w = obstacles.shape
    g_n = guard.shape[1]
    hw = h * w
    big = np.int64(hw + 1)
    for i in range(n):
        if not mask[i] or g_n == 0:
            continue
        for r in range(h):
            for c in range(w):
                tfree[i, r, c] = 1 if (obstacles[i, r, c] == 0 and territory[i, r, c] == team) else 0
        fr = flags[i, team, 0]
        fc = flags[i, team, 1]
        bfs_distances(tfree[i], fr, fc, dist[i], queue[i])
        last = np.int64(-1)
        n_cand = 0
        for g in range(g_n):
            if sit and g == 0:
                gcells[i, 0] = np.int64(fr) * w + fc
                n_cand += 1
                continue
            best = np.int64(-1)
            for r in range(h):
                for c in range(w):
                    d = dist[i, r, c]
                    if d <= 0:
                        continue
                    e = np.int64(fields[i, 1 - team, r, c])
                    e = e if e >= 0 else np.int64(hw)
                    key = (np.int64(d) * big + e) * hw + r * w + c
                    if key > last and (best < 0 or key < best):
                        best = key
            if best < 0:
                break
            last = best
            gcells[i, g] = best % hw
            n_cand += 1
        for g in range(g_n):
            if n_cand == 0:
                gr = np.int64(fr)
                gc = np.int64(fc)
            else:
                cell = np.int64(gcells[i, g % n_cand])
                gr = cell // w
                gc = cell % w
            bfs_distances(tfree[i], gr, gc, guard[i, g], queue[i])


@njit(cache=True)
def _defend_game(i, board, buf, rng, out):
    """``defend``'s moves for game ``i`` (:class:`DefendOpponent`)."""
    (obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full, occ, fields,
     free, dist, queue) = board
    guard, nearest, sit, keep, tfree, chase = buf
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    nu = pos.shape[1]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    fr = flags[i, team, 0]
    fc = flags[i, team, 1]
    n_intr = 0
    for v in range(nu):
        if _seen_intruder(i, v, pos, alive, unit_team, is_air, team, vis, full, territory, h, w):
            n_intr += 1
    n_def = 0
    for k in range(units.shape[0]):
        if alive[i, units[k]] and not is_air[units[k]]:
            n_def += 1
    if n_intr > 0 and n_def > 0:
        for r in range(h):
            for c in range(w):
                tfree[i, r, c] = 1 if (obstacles[i, r, c] == 0 and territory[i, r, c] == team) else 0
                chase[i, r, c] = -1
        for v in range(nu):
            if not _seen_intruder(i, v, pos, alive, unit_team, is_air, team, vis, full, territory, h, w):
                continue
            bfs_distances(tfree[i], pos[i, v, 0], pos[i, v, 1], dist[i], queue[i])
            for r in range(h):
                for c in range(w):
                    d = dist[i, r, c]
                    if d >= 0 and (chase[i, r, c] < 0 or d < chase[i, r, c]):
                        chase[i, r, c] = d
    slots = np.empty(units.shape[0], np.int64)
    g = 0
    for k in range(units.shape[0]):
        slots[k] = g
        if not is_air[units[k]]:
            g += 1
    if nearest:
        # guard slots in priority order (nearest the flag first), each to the nearest unassigned living
        # ground unit by path through the own territory (units outside it last; ties: the lower index)
        taken = np.zeros(units.shape[0], np.bool_)
        for s in range(guard.shape[1]):
            best = -1
            bd = np.int64(_INF)
            for k in range(units.shape[0]):
                u = units[k]
                if taken[k] or is_air[u] or not alive[i, u] or not _inb(pos[i, u, 0], pos[i, u, 1], h, w):
                    continue
                d = np.int64(guard[i, s, pos[i, u, 0], pos[i, u, 1]])
                if d < 0:
                    d = np.int64(_INF) - 1
                if best < 0 or d < bd:
                    best = k
                    bd = d
            if best < 0:
                break
            taken[best] = True
            slots[best] = s
    for k in range(units.shape[0]):
        out[i, k] = 0
        u, r, c, sp, air, ok = _unit(i, k, units, pos, alive, speed, is_air, h, w)
        if not ok:
            continue
        slot = slots[k]
        a = 0
        if territory[i, r, c] != team:
            # outside own territory (not by its own doing): head home
            a = _go_home(i, r, c, sp, air, fr, fc, obstacles, territory, team, occ, fields, rng)
        elif air:
            # UAVs hover over the nearest seen intruder (vision for the team), else over the flag
            tr = np.int64(fr)
            tc = np.int64(fc)
            bd, tr, tc = _nearest_intruder(
                i, r, c, _INF, tr, tc, pos, alive, unit_team, is_air, team, vis, full, territory, h, w
            )
            a = _greedy(i, r, c, tr, tc, sp, True, obstacles, territory, team, True, occ, rng)
        else:
            if _nearest_seen_d2(i, r, c, pos, alive, unit_team, is_air, team, vis, full, h, w) <= 2:  # engaged
                a = 0
            elif n_intr > 0 and chase[i, r, c] > 0 and not (sit and slot == 0) and not keep[i]:
                a = _descend(
                    i,
                    r,
                    c,
                    sp,
                    False,
                    chase[i],
                    np.int64(chase[i, r, c]),
                    obstacles,
                    territory,
                    team,
                    True,
                    occ,
                    False,
                    rng,
                )
            elif slot < guard.shape[1] and guard[i, slot, r, c] > 0:
                a = _descend(
                    i,
                    r,
                    c,
                    sp,
                    False,
                    guard[i, slot],
                    np.int64(guard[i, slot, r, c]),
                    obstacles,
                    territory,
                    team,
                    True,
                    occ,
                    True,
                    rng,
                )
            elif slot < guard.shape[1] and guard[i, slot, r, c] < 0:
                s = np.int64(fields[i, team, r, c])
                cur = s if s >= 0 else np.int64(_INF)
                a = _descend(i, r, c, sp, False, fields[i, team], cur, obstacles, territory, team, True, occ, True, rng)
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


_DEFEND = drivers(_defend_game)


class DefendArgs(NamedTuple):
    """``defend``'s settings and per-game data: the guard fields, whether guard cells go to the nearest
    defenders and slot 0 sits on the flag, (N,) whether the defenders hold their cells this step instead of
    chasing, the own-territory free grid and the chase field."""

    guard: np.ndarray
    nearest: bool
    sit: bool
    keep: np.ndarray
    tfree: np.ndarray
    chase: np.ndarray


class DefendOpponent(_MapOpponent):
    """Guards the own flag and never leaves the own territory.

    Ground units that see an enemy ground unit inside the own territory move toward the nearest one
    by BFS distance through the own territory (holding still once one is within attack reach);
    otherwise each returns to its own guard cell next to the own flag (defenders spread over
    different cells, the enemy side first). UAVs hover over the nearest seen intruder, else over the
    own flag. A unit found outside the own territory walks home.

    ``assign`` says which defender takes which guard cell: ``"index"`` (default) gives the ``g``-th ground
    unit the ``g``-th cell for the whole episode; ``"nearest"`` re-assigns every step, the cells in priority
    order (nearest the flag first), each to the nearest unassigned living ground unit, so the survivors close
    the gaps the dead leave, and a unit's role follows from where everyone stands -- what a learner with
    shared weights sees (the unit index it does not).

    ``sit`` (default False; needs ``assign = "nearest"``) makes guard slot 0 the flag cell itself: its
    defender, the one nearest the flag, stands on the own flag and never chases; since ground units block
    each other, no enemy can capture while it lives (it fights there with the territory bias).

    ``chase_after`` (default 0): the step from which defenders chase intruders; before it each stays on (or
    walks to) its guard cell, holding still once an enemy is within reach, so the intruders meet the whole
    defence next to the flag instead of defenders strung out along their path.
    """

    random_only_on_ties = True
    name = "defend"
    ASSIGN = ("index", "nearest")

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, assign: str = "index",
                 sit: bool = False, chase_after: int = 0) -> None:
        super().__init__(cfg, team, parallel)
        if assign not in self.ASSIGN:
            raise ValueError(f"assign = {assign!r} is not allowed; expected one of {', '.join(self.ASSIGN)}")
        if not isinstance(sit, bool):
            raise ValueError(f"sit = {sit!r} is not allowed; expected true or false")
        if not isinstance(chase_after, int) or isinstance(chase_after, bool) or chase_after < 0:
            raise ValueError(f"chase_after = {chase_after!r} is not allowed; expected an integer >= 0")
        self.chase_after = chase_after
        if sit and assign != "nearest":
            # by index the sitter may spawn far away and find the flag walled in by the other guards
            raise ValueError("sit = true needs assign = 'nearest' (the defender nearest the flag sits on it)")
        self.assign = assign
        self.sit = sit

    def sitter(self, state: GameState) -> np.ndarray:
        """(N,) the index (in the team's unit order) of the defender of guard slot 0 (the flag's, with ``sit``):
        with ``assign = "nearest"`` the living ground unit nearest the own flag by path through the own
        territory, with ``"index"`` the first ground unit; -1 where it is dead (or none is alive). Call
        after :meth:`act` in the same step (it reads the per-map guard fields)."""
        n = state.n_games
        ok = state.alive[:, self.units] & ~self._unit_air[None, :]
        if not ok.shape[1] or not self._guard.shape[1]:  # no ground units
            return np.full(n, -1, np.int64)
        if self.assign == "index":
            first = int(np.flatnonzero(~self._unit_air)[0])
            return np.where(ok[:, first], first, -1)
        pos = state.pos[:, self.units].astype(np.intp)
        d = self._guard[:, 0][np.arange(n)[:, None], pos[..., 0], pos[..., 1]].astype(np.int64)
        d = np.where(d < 0, 1 << 30, d)  # outside the own territory: last, as in the kernel
        k = np.argmin(np.where(ok, d, 1 << 40), axis=1)  # ties: the lower index, as in the kernel
        return np.where(ok.any(axis=1), k, -1)

    def _alloc(self, n: int, h: int, w: int) -> None:
        g = int((~self._unit_air).sum())
        self._guard = np.full((n, g, h, w), -1, np.int32)
        self._gcells = np.zeros((n, g), np.int32)
        self._chase = np.full((n, h, w), -1, np.int32)
        self._tfree = np.zeros((n, h, w), np.uint8)

    def _on_map(self, state: GameState, changed: np.ndarray) -> None:
        _guard_fields(
            changed,
            state.obstacles,
            state.territory,
            state.flags,
            self.team,
            self._fields,
            self._tfree,
            self._dist,
            self._queue,
            self._gcells,
            self._guard,
            self.sit,
        )

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        keep = np.asarray(state.t) < self.chase_after
        args = DefendArgs(self._guard, self.assign == "nearest", self.sit, keep, self._tfree, self._chase)
        self._drive(_DEFEND, state, active, args, self._tie_stream(), out)
