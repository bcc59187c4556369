"""``patrol`` and ``roomba``: opponents that keep a heading per unit (per-episode memory)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ...game.rng import randint, uniform
from ...game.state import GameState
from .base import _MapOpponent
from .grid import (
    _INF,
    _REV,
    _approach,
    _build_occ,
    _claim,
    _descend,
    _follow_static,
    _go_home,
    _heading_step,
    _nearest_intruder,
    _nearest_seen_d2,
    _static_route,
    _target,
    _unit,
)
from .kernels import drivers

# patrol: cells at L1 distance <= _BAND from the territory border form the patrol band
_BAND = 2
_P_TURN = 0.05
# roomba: go for the flag within this path distance; chase intruders within sqrt(_CHASE_R2);
# flee in enemy territory from enemies closer than sqrt(_FLEE_R2)
_FLAG_RANGE = 5
_CHASE_R2 = 25
_FLEE_R2 = 9


@njit(cache=True)
def _draw_headings(mask, rng, heading):
    """A uniform heading 1..4 for every unit slot of the games in ``mask``."""
    for i in range(heading.shape[0]):
        if mask[i]:
            for k in range(heading.shape[1]):
                heading[i, k] = 1 + randint(rng, i, 4)


@njit(cache=True)
def _border_fields(mask, territory, team, border):
    """L1 distance (ignoring obstacles) from each cell to the nearest cell not of ``team``'s
    territory (0 on such cells), by the exact two-pass city-block distance transform."""
    n, h, w = territory.shape
    for i in range(n):
        if not mask[i]:
            continue
        for r in range(h):
            for c in range(w):
                b = 0 if territory[i, r, c] != team else _INF
                if r > 0 and border[i, r - 1, c] + 1 < b:
                    b = border[i, r - 1, c] + 1
                if c > 0 and border[i, r, c - 1] + 1 < b:
                    b = border[i, r, c - 1] + 1
                border[i, r, c] = b
        for r in range(h - 1, -1, -1):
            for c in range(w - 1, -1, -1):
                b = border[i, r, c]
                if r < h - 1 and border[i, r + 1, c] + 1 < b:
                    b = border[i, r + 1, c] + 1
                if c < w - 1 and border[i, r, c + 1] + 1 < b:
                    b = border[i, r, c + 1] + 1
                border[i, r, c] = b


@njit(cache=True)
def _patrol_ok(i, r, c, a, sp, air, obstacles, territory, team, occ, border, b_cur):
    """A free run that stays in own territory and lands in the band (or nearer the border)."""
    lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, True, occ, False)
    if tier != 0:
        return False
    b = border[i, lr, lc]
    return b <= _BAND or b < b_cur


@njit(cache=True, inline="always")
def _patrol_turn(i, r, c, b, hd, sp, air, obstacles, territory, team, occ, border, b_cur):
    """Whether direction ``b`` is a turn from heading ``hd`` (neither it nor its reverse) that :func:`_patrol_ok`
    allows."""
    return b != hd and b != _REV[hd] and _patrol_ok(i, r, c, b, sp, air, obstacles, territory, team, occ, border, b_cur)


@njit(cache=True)
def _patrol_game(i, board, buf, rng, out):
    """``patrol``'s moves for game ``i`` (:class:`PatrolOpponent`)."""
    obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full, occ, fields = board[:14]
    border, heading = buf
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    fr = flags[i, team, 0]
    fc = flags[i, team, 1]
    for k in range(units.shape[0]):
        out[i, k] = 0
        u, r, c, sp, air, ok = _unit(i, k, units, pos, alive, speed, is_air, h, w)
        if not ok:
            continue
        a = 0
        if territory[i, r, c] != team:
            # outside own territory (placed there): go home
            a = _go_home(i, r, c, sp, air, fr, fc, obstacles, territory, team, occ, fields, rng)
            _claim(i, r, c, a, sp, air, obstacles, occ)
            out[i, k] = a
            continue
        hd = np.int64(heading[i, k])
        if hd < 1 or hd > 4 or uniform(rng, i) < _P_TURN:
            hd = 1 + randint(rng, i, 4)
        b_cur = border[i, r, c]
        if _patrol_ok(i, r, c, hd, sp, air, obstacles, territory, team, occ, border, b_cur):
            a = hd
        else:
            rev = _REV[hd]
            n = 0
            for b in range(1, 5):
                if _patrol_turn(i, r, c, b, hd, sp, air, obstacles, territory, team, occ, border, b_cur):
                    n += 1
            if n > 0:
                pick = randint(rng, i, n)
                q = 0
                for b in range(1, 5):
                    if _patrol_turn(i, r, c, b, hd, sp, air, obstacles, territory, team, occ, border, b_cur):
                        if q == pick:
                            a = b
                        q += 1
            elif _patrol_ok(i, r, c, rev, sp, air, obstacles, territory, team, occ, border, b_cur):
                a = rev
            else:
                # nothing keeps to the band: any move inside own territory, nearest the border first
                a = _descend(
                    i, r, c, sp, air, border[i], np.int64(_INF) * 2, obstacles, territory, team, True, occ, False, rng
                )
        heading[i, k] = a if a != 0 else hd
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


@njit(cache=True)
def _flee(i, r, c, sp, obstacles, territory, team, occ, pos, alive, unit_team, is_air, vis, full, rng):
    """Stay or the free run whose landing cell is farthest from the nearest seen enemy ground unit."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    pos.shape[1]
    best = np.int64(-1)
    n_best = 0
    pick = 0
    choice = 0
    for pass_ in range(2):
        if pass_ == 1:
            pick = randint(rng, i, n_best) if n_best > 1 else 0
        q = 0
        for b in range(5):
            lr = np.int64(r)
            lc = np.int64(c)
            if b != 0:
                lr, lc, tier = _target(i, r, c, b, sp, False, obstacles, territory, team, False, occ, False)
                if tier != 0:
                    continue
            m = _nearest_seen_d2(i, lr, lc, pos, alive, unit_team, is_air, team, vis, full, h, w)
            if pass_ == 0:
                if m > best:
                    best = m
                    n_best = 1
                elif m == best:
                    n_best += 1
            elif m == best:
                if q == pick:
                    choice = b
                q += 1
    return choice


@njit(cache=True)
def _roomba_game(i, board, buf, rng, out):
    """``roomba``'s moves for game ``i`` (:class:`RoombaOpponent`)."""
    (obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full, occ, fields,
     free, dist, queue) = board
    (heading,) = buf
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    pos.shape[1]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    et = 1 - team
    run_sp = 0  # speed (> 1) whose static run field to the enemy flag is in dist[i]
    for k in range(units.shape[0]):
        out[i, k] = 0
        u, r, c, sp, air, ok = _unit(i, k, units, pos, alive, speed, is_air, h, w)
        if not ok:
            continue
        a = -1  # undecided
        if not air:
            d = np.int64(fields[i, et, r, c])
            if 0 < d <= _FLAG_RANGE:
                # near the enemy flag: shortest path (static field; run field for fast units) to it
                field, run_sp = _static_route(i, sp, run_sp, obstacles, fields, et, flags, free, dist, queue)
                a = _follow_static(i, r, c, sp, field, obstacles, territory, team, occ, rng)
                if a == 0:
                    a = -1
            if a < 0:
                here = territory[i, r, c]
                if here == team:
                    # at home: chase the nearest seen intruder within range
                    bd, tr, tc = _nearest_intruder(
                        i, r, c, _CHASE_R2 + 1, -1, -1, pos, alive, unit_team, is_air, team, vis, full, territory, h, w
                    )
                    if tr >= 0:
                        if bd <= 2:
                            a = 0  # engaged: hold the home cell
                        else:
                            a = _approach(i, r, c, tr, tc, sp, False, obstacles, territory, team, True, occ, rng)
                            if a == 0:
                                a = -1
                elif here == et:
                    # in enemy territory: flee from seen enemy ground units that come close
                    if _nearest_seen_d2(i, r, c, pos, alive, unit_team, is_air, team, vis, full, h, w) < _FLEE_R2:
                        a = _flee(
                            i, r, c, sp, obstacles, territory, team, occ, pos, alive, unit_team, is_air, vis, full, rng
                        )
        if a < 0:
            a = _heading_step(i, k, r, c, sp, air, obstacles, territory, team, occ, heading, rng)
        elif a > 0:
            heading[i, k] = a
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


_PATROL = drivers(_patrol_game)


_ROOMBA = drivers(_roomba_game)


class PatrolBuffers(NamedTuple):
    """``patrol``'s per-game data: the L1 distance to the territory border, the unit headings."""

    border: np.ndarray
    heading: np.ndarray


class RoombaBuffers(NamedTuple):
    """``roomba``'s per-game data: the unit headings."""

    heading: np.ndarray


class PatrolOpponent(_MapOpponent):
    """Walks up and down a band along the own side of the territory border.

    Each unit keeps a heading (per-episode memory) and turns (randomly, not reversing when it can)
    when the next cell is blocked, leaves the own territory or leaves the band of cells within
    L1 distance 2 of the border (moves toward the band are always allowed, so units first walk to
    it); with probability 0.05 per step it draws a new heading. It never enters the enemy territory
    on purpose (a unit placed there walks home).
    """

    name = "patrol"

    def _alloc(self, n: int, h: int, w: int) -> None:
        self._border = np.zeros((n, h, w), np.int32)
        self._heading = np.zeros((n, self.n_units), np.int8)

    def _on_map(self, state: GameState, changed: np.ndarray) -> None:
        _border_fields(changed, state.territory, self.team, self._border)

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        _draw_headings(new, self.rng, self._heading)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        # serial at any batch size, as before the kernels had a parallel variant (``_PATROL.parallel``)
        _PATROL.serial(active, self._board(state), PatrolBuffers(self._border, self._heading), self.rng, out)


class RoombaOpponent(_MapOpponent):
    """The old simulation's strongest heuristic, batched.

    Each unit keeps a heading (per-episode memory) and turns to a random free direction when
    blocked. Overrides, in order: within 5 cells (path distance) of the enemy flag it takes the
    shortest path to it; at home it chases the nearest seen intruder within 5 cells (holding still
    once adjacent); in enemy territory it flees from seen enemy ground units closer than 3 cells
    (to the neighbour, or stay, that maximises the distance to the nearest one). UAVs only roam.
    """

    name = "roomba"

    def _alloc(self, n: int, h: int, w: int) -> None:
        self._heading = np.zeros((n, self.n_units), np.int8)

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        _draw_headings(new, self.rng, self._heading)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        buf = RoombaBuffers(self._heading)
        _ROOMBA.serial(active, self._board(state), buf, self.rng, out)  # serial, as for patrol
