"""Shared numba helpers of the heuristic opponents: judging a move of a unit of game ``i`` by where it lands.

A unit with speed ``sp`` moves up to ``sp`` cells straight in the chosen direction and stops
before the map edge, an obstacle (ground units) or a cell it cannot enter. The helpers below
judge an action by its whole run: where it is expected to land (seen units of the same layer
are taken to stay put) and, for territory-bound policies, whether every cell it could enter
(units may vacate, so only edges and obstacles surely stop it) is own territory. They work on
game ``i`` of batched arrays and allocate nothing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...game.paths import bfs_run_distances
from ...game.rng import randint

_DR = np.array([0, -1, 0, 1, 0], dtype=np.int64)
_DC = np.array([0, 0, 1, 0, -1], dtype=np.int64)
_REV = np.array([0, 3, 4, 1, 2], dtype=np.int64)

_INF = 1 << 30
# occupancy bits of the per-game scratch grid
_OWN_G, _OWN_A, _EN_G, _EN_A, _CLAIM_G, _CLAIM_A = 1, 2, 4, 8, 16, 32
# the enemy flag cell: a ground unit's multi-cell run ends when it enters it (engine rule)
_EN_FLAG = 64


@njit(cache=True, inline="always")
def _inb(r, c, h, w):
    return r >= 0 and r < h and c >= 0 and c < w


@njit(cache=True, inline="always")
def _unit_bits(air):
    return (_OWN_A | _EN_A) if air else (_OWN_G | _EN_G)


@njit(cache=True, inline="always")
def _claim_bit(air):
    return _CLAIM_A if air else _CLAIM_G


@njit(cache=True, inline="always")
def _passable(i, r, c, air, obstacles):
    """On the map and, for a ground unit, no obstacle."""
    if not _inb(r, c, obstacles.shape[1], obstacles.shape[2]):
        return False
    return air or obstacles[i, r, c] == 0


@njit(cache=True, inline="always")
def _cell_of(i, u, pos, alive, h, w):
    """Unit ``u``'s cell (row, col) in game ``i`` and whether the unit is alive and on the map."""
    r = pos[i, u, 0]
    c = pos[i, u, 1]
    return r, c, alive[i, u] and _inb(r, c, h, w)


@njit(cache=True, inline="always")
def _unit(i, k, units, pos, alive, speed, is_air, h, w):
    """The team's unit slot ``k`` in game ``i``: ``(unit index, row, col, speed, is UAV, alive and on the map)``."""
    u = units[k]
    r, c, ok = _cell_of(i, u, pos, alive, h, w)
    return u, r, c, _speed(i, u, speed), is_air[u], ok


@njit(cache=True)
def _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags):
    """Mark own units, visible enemy units and the enemy flag in ``occ[i]`` (claims cleared)."""
    h = occ.shape[1]
    w = occ.shape[2]
    occ[i] = 0
    for u in range(pos.shape[1]):
        r, c, ok = _cell_of(i, u, pos, alive, h, w)
        if not ok:
            continue
        own = unit_team[u] == team
        if (not own) and (not full) and vis[i, r, c] == 0:
            continue
        if is_air[u]:
            bit = _OWN_A if own else _EN_A
        else:
            bit = _OWN_G if own else _EN_G
        occ[i, r, c] |= bit
    occ[i, flags[i, 1 - team, 0], flags[i, 1 - team, 1]] |= _EN_FLAG


@njit(cache=True)
def _run(i, r, c, a, sp, air, obstacles, occ):
    """Expected landing cell (row, col) of action ``a``: up to ``sp`` cells, stopping before the edge,
    obstacles (ground) and seen units of the same layer, and (ground) on entering the enemy flag."""
    ub = _unit_bits(air)
    lr = r
    lc = c
    for _ in range(sp):
        nr = lr + _DR[a]
        nc = lc + _DC[a]
        if not _passable(i, nr, nc, air, obstacles) or (occ[i, nr, nc] & ub) != 0:
            break
        lr = nr
        lc = nc
        if not air and (occ[i, nr, nc] & _EN_FLAG) != 0:
            break
    return lr, lc


@njit(cache=True)
def _stays_home(i, r, c, a, sp, air, obstacles, territory, team):
    """Whether every cell action ``a`` could enter (edges and obstacles stop it) is own territory."""
    for s in range(1, sp + 1):
        nr = r + s * _DR[a]
        nc = c + s * _DC[a]
        if not _passable(i, nr, nc, air, obstacles):
            return True
        if territory[i, nr, nc] != team:
            return False
    return True


@njit(cache=True)
def _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, allow_units):
    """Judge action ``a`` (1..4): ``(row, col, tier)`` of the expected landing cell.

    tier 0: a free run; 1: the first cell holds a seen unit (entered only if it vacates; allowed
    with ``allow_units``, the landing cell is then that first cell); -1: not allowed (edge or
    obstacle ahead, a cell outside own territory with ``terr_only``, or the landing cell claimed
    by a teammate this step).
    """
    nr = r + _DR[a]
    nc = c + _DC[a]
    if not _passable(i, nr, nc, air, obstacles):
        return nr, nc, -1
    if terr_only and not _stays_home(i, r, c, a, sp, air, obstacles, territory, team):
        return nr, nc, -1
    cb = _claim_bit(air)
    if occ[i, nr, nc] & _unit_bits(air):
        if (not allow_units) or (occ[i, nr, nc] & cb) != 0:
            return nr, nc, -1
        return nr, nc, 1
    lr, lc = _run(i, r, c, a, sp, air, obstacles, occ)
    if occ[i, lr, lc] & cb:
        return lr, lc, -1
    return lr, lc, 0


@njit(cache=True, inline="always")
def _free_to_move(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ):
    """Whether action ``a`` is a free run (see :func:`_target`, tier 0)."""
    return _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, False)[2] == 0


@njit(cache=True)
def _claim(i, r, c, a, sp, air, obstacles, occ):
    """Mark the cell action ``a`` is expected to land on as claimed, so teammates avoid it."""
    if a == 0:
        return
    nr = r + _DR[a]
    nc = c + _DC[a]
    if not _passable(i, nr, nc, air, obstacles):
        return
    if occ[i, nr, nc] & _unit_bits(air):
        occ[i, nr, nc] |= _claim_bit(air)
        return
    lr, lc = _run(i, r, c, a, sp, air, obstacles, occ)
    occ[i, lr, lc] |= _claim_bit(air)


@njit(cache=True)
def _tie(rng, i, n):
    """Which of ``n`` tied choices to take: uniform from game ``i``'s stream, or the first (0) when ``rng`` is
    empty (an opponent with ``ties = "first"``, :meth:`Opponent.break_ties`)."""
    if rng.shape[0] == 0:
        return 0
    return randint(rng, i, n)


@njit(cache=True, inline="always")
def _least_key(k1, k2, k3, k4, rng, i):
    """The action (1..4) with the smallest of the keys ``k1..k4`` that are >= 0 (a negative key rules its action
    out), one of equal keys drawn with :func:`_tie`; 0 when every key is negative."""
    keys = (k1, k2, k3, k4)
    best = np.int64(-1)
    n_best = 0
    for v in keys:
        if v < 0:
            continue
        if best < 0 or v < best:
            best = v
            n_best = 1
        elif v == best:
            n_best += 1
    if n_best == 0:
        return 0
    pick = _tie(rng, i, n_best) if n_best > 1 else 0
    k = 0
    for a in range(4):
        if keys[a] == best:
            if k == pick:
                return a + 1
            k += 1
    return 0  # pragma: no cover - unreachable


@njit(cache=True, inline="always")
def _approach_key(i, r, c, a, tr, tc, d0, sp, air, obstacles, territory, team, terr_only, occ):
    """How :func:`_approach` ranks action ``a``: the squared distance from its landing cell to (tr, tc) if it is
    a free run landing nearer than ``d0``, else -1."""
    lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, False)
    if tier != 0:
        return np.int64(-1)
    d = np.int64((tr - lr) * (tr - lr) + (tc - lc) * (tc - lc))
    return d if d < d0 else np.int64(-1)


@njit(cache=True, inline="always")
def _descent_key(i, r, c, a, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units):
    """How :func:`_descend` ranks action ``a``: the ``field`` value of its landing cell, plus ``_INF`` for a run
    into a unit; -1 when the action is not allowed or the value is not in [0, cur)."""
    lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, allow_units)
    if tier < 0:
        return np.int64(-1)
    v = np.int64(field[lr, lc])
    if v < 0 or v >= cur:
        return np.int64(-1)
    return v + tier * _INF


@njit(cache=True)
def _descend(i, r, c, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units, rng):
    """The action whose landing cell has the smallest ``field`` value in [0, cur) (random ties).

    Free runs come before runs into a unit (those only with ``allow_units``: the occupant may move
    away); claimed landing cells are never taken. 0 when nothing qualifies.
    """
    k1 = _descent_key(i, r, c, 1, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units)
    k2 = _descent_key(i, r, c, 2, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units)
    k3 = _descent_key(i, r, c, 3, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units)
    k4 = _descent_key(i, r, c, 4, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units)
    return _least_key(k1, k2, k3, k4, rng, i)


@njit(cache=True)
def _min_landing(i, r, c, sp, air, field, obstacles, occ):
    """The smallest non-negative ``field`` value over the cells the 4 moves could land on (claims
    ignored; a run into a unit lands on its cell); ``_INF`` if none."""
    best = np.int64(_INF)
    for a in range(1, 5):
        nr = r + _DR[a]
        nc = c + _DC[a]
        if not _passable(i, nr, nc, air, obstacles):
            continue
        if occ[i, nr, nc] & _unit_bits(air):
            lr = nr
            lc = nc
        else:
            lr, lc = _run(i, r, c, a, sp, air, obstacles, occ)
        v = np.int64(field[lr, lc])
        if 0 <= v < best:
            best = v
    return best


@njit(cache=True)
def _greedy(i, r, c, tr, tc, sp, air, obstacles, territory, team, terr_only, occ, rng):
    """Straight-line greedy move toward (tr, tc): along the axis with the larger gap first (random
    on a tie), else the other axis; 0 when both are blocked or the target is reached."""
    dr = tr - r
    dc = tc - c
    if dr == 0 and dc == 0:
        return 0
    av = 0
    if dr > 0:
        av = 3
    elif dr < 0:
        av = 1
    ah = 0
    if dc > 0:
        ah = 2
    elif dc < 0:
        ah = 4
    if abs(dr) > abs(dc):
        first = av
        second = ah
    elif abs(dc) > abs(dr):
        first = ah
        second = av
    elif _tie(rng, i, 2) == 0:
        first = av
        second = ah
    else:
        first = ah
        second = av
    if first != 0 and _free_to_move(i, r, c, first, sp, air, obstacles, territory, team, terr_only, occ):
        return first
    if second != 0 and _free_to_move(i, r, c, second, sp, air, obstacles, territory, team, terr_only, occ):
        return second
    return 0


@njit(cache=True)
def _approach(i, r, c, tr, tc, sp, air, obstacles, territory, team, terr_only, occ, rng):
    """The free move whose landing cell most reduces the squared Euclidean distance to (tr, tc)
    (random ties); 0 if none reduces it."""
    d0 = (tr - r) * (tr - r) + (tc - c) * (tc - c)
    k1 = _approach_key(i, r, c, 1, tr, tc, d0, sp, air, obstacles, territory, team, terr_only, occ)
    k2 = _approach_key(i, r, c, 2, tr, tc, d0, sp, air, obstacles, territory, team, terr_only, occ)
    k3 = _approach_key(i, r, c, 3, tr, tc, d0, sp, air, obstacles, territory, team, terr_only, occ)
    k4 = _approach_key(i, r, c, 4, tr, tc, d0, sp, air, obstacles, territory, team, terr_only, occ)
    return _least_key(k1, k2, k3, k4, rng, i)


@njit(cache=True, inline="always")
def _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
    """Whether unit ``v`` is an alive, on-map enemy ground unit that ``team`` sees."""
    if unit_team[v] == team or is_air[v] or not alive[i, v]:
        return False
    r = pos[i, v, 0]
    c = pos[i, v, 1]
    if not _inb(r, c, h, w):
        return False
    return full or vis[i, r, c] != 0


@njit(cache=True, inline="always")
def _seen_intruder(i, v, pos, alive, unit_team, is_air, team, vis, full, territory, h, w):
    """Whether unit ``v`` is a seen enemy ground unit (:func:`_seen_enemy_ground`) standing in ``team``'s
    territory."""
    if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
        return False
    return territory[i, pos[i, v, 0], pos[i, v, 1]] == team


@njit(cache=True)
def _nearest_intruder(i, r, c, bd, tr, tc, pos, alive, unit_team, is_air, team, vis, full, territory, h, w):
    """The seen intruder (:func:`_seen_intruder`) nearest ``(r, c)`` by squared distance, if nearer than ``bd``:
    ``(squared distance, row, col)``, else ``(bd, tr, tc)``; ties go to the lower unit index."""
    for v in range(pos.shape[1]):
        if not _seen_intruder(i, v, pos, alive, unit_team, is_air, team, vis, full, territory, h, w):
            continue
        vr = pos[i, v, 0]
        vc = pos[i, v, 1]
        d = (vr - r) * (vr - r) + (vc - c) * (vc - c)
        if d < bd:
            bd = d
            tr = vr
            tc = vc
    return bd, tr, tc


@njit(cache=True)
def _nearest_seen_d2(i, r, c, pos, alive, unit_team, is_air, team, vis, full, h, w):
    """The smallest squared distance from ``(r, c)`` to a seen enemy ground unit (``_INF`` if there is none)."""
    m = np.int64(_INF)
    for v in range(pos.shape[1]):
        if _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
            dr = pos[i, v, 0] - r
            dc = pos[i, v, 1] - c
            if dr * dr + dc * dc < m:
                m = dr * dr + dc * dc
    return m


@njit(cache=True)
def _static_run_field(i, obstacles, tr, tc, sp, free, dist, queue):
    """:func:`hrlctf.game.paths.bfs_run_distances` over the obstacle-free cells of game ``i`` into ``dist[i]``
    (``free[i]`` is overwritten)."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    for r in range(h):
        for c in range(w):
            free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
    bfs_run_distances(free[i], tr, tc, sp, dist[i], queue[i])


@njit(cache=True)
def _static_route(i, sp, have_sp, obstacles, fields, t, flags, free, dist, queue):
    """The static field toward team ``t``'s flag for a unit of speed ``sp`` and the speed whose run field
    ``dist[i]`` holds afterwards: ``fields[i, t]`` for ``sp == 1``, else the run field in ``dist[i]``
    (:func:`_static_run_field`, computed unless ``have_sp == sp`` says it is there already)."""
    if sp == 1:
        return fields[i, t], have_sp
    if have_sp != sp:
        _static_run_field(i, obstacles, flags[i, t, 0], flags[i, t, 1], sp, free, dist, queue)
    return dist[i], sp


@njit(cache=True)
def _follow_static(i, r, c, sp, field, obstacles, territory, team, occ, rng):
    """A ground unit's move down a static ``field`` (:func:`_static_route`): to a landing cell one action nearer
    the target than its best landing cell, stepping behind a unit that may move on if need be."""
    best = _min_landing(i, r, c, sp, False, field, obstacles, occ)
    s = np.int64(field[r, c])
    cur = min(s if s >= 0 else np.int64(_INF), best + 1)
    return _descend(i, r, c, sp, False, field, cur, obstacles, territory, team, False, occ, True, rng)


@njit(cache=True)
def _heading_step(i, k, r, c, sp, air, obstacles, territory, team, occ, heading, rng):
    """Keep the heading of unit slot ``k``; when its run is blocked turn to a random free direction
    (the heading is updated). 0 when boxed in."""
    h = np.int64(heading[i, k])
    if h < 1 or h > 4:
        h = 1 + randint(rng, i, 4)
    if _free_to_move(i, r, c, h, sp, air, obstacles, territory, team, False, occ):
        heading[i, k] = h
        return h
    n = 0
    for a in range(1, 5):
        if a != h and _free_to_move(i, r, c, a, sp, air, obstacles, territory, team, False, occ):
            n += 1
    if n == 0:
        heading[i, k] = h
        return 0
    pick = randint(rng, i, n)
    q = 0
    for a in range(1, 5):
        if a != h and _free_to_move(i, r, c, a, sp, air, obstacles, territory, team, False, occ):
            if q == pick:
                heading[i, k] = a
                return a
            q += 1
    return 0  # pragma: no cover - unreachable


# =============================================================================================
# per-map and per-episode preparation kernels


@njit(cache=True, inline="always")
def _speed(i, u, speed):
    s = np.int64(speed[i, u])
    return s if s >= 1 else np.int64(1)


@njit(cache=True)
def _go_home(i, r, c, sp, air, fr, fc, obstacles, territory, team, occ, fields, rng):
    """Toward the own flag (UAVs straight, ground units along the static field)."""
    if air:
        return _greedy(i, r, c, fr, fc, sp, True, obstacles, territory, team, False, occ, rng)
    s = np.int64(fields[i, team, r, c])
    cur = s if s >= 0 else np.int64(_INF)
    return _descend(i, r, c, sp, False, fields[i, team], cur, obstacles, territory, team, False, occ, True, rng)
