"""Heuristic opponents, batched over ``N`` games (numba kernels, no Python loop over games).

An opponent plays one team (0 blue, 1 red) of every game of a batch. ``act(state)`` returns the
(N, team units) int8 **world-frame** actions (0 stay, 1 up = row-1, 2 right, 3 down, 4 left) of the
team's units in layout order (ground first, then UAVs). Every opponent owns one random stream per
game (SplitMix64, seeded with :func:`hrlctf.game.rng.seed_states` and ``OPPONENT_STREAM``), so game
``k``'s actions depend only on its seed and its own states, never on the batch size or its slot.
Where an opponent draws only to break ties between equally good moves (``stay``, ``astar``, ``defend``,
``raid`` and the teams built from them), ``break_ties("first")`` takes the first of them in action order
instead: its play is then a function of the state alone.

What an opponent reads: the static map (obstacles, territory, flags) and its own units freely;
enemy units only where its team sees them when ``cfg.obs.full`` is False
(:func:`hrlctf.game.observe.team_visibility`).

Moves are judged by where they land: a unit of speed ``s`` runs up to ``s`` cells straight, so the
path-following opponents evaluate the landing cell of each action, and the territory-bound ones
(``patrol``, ``defend``) only take an action when every cell its run could enter is own territory.

Per-game caches: at each new episode (``reset`` or a changed ``state.episode``) the opponent
compares the game's map with the one it saw and, when it changed, recomputes the static
(obstacle-only) BFS distance fields from both flags (``(N, 2, H, W)`` int32) and its own per-map
data. A map edited in place in the middle of an episode is not noticed: call ``reset`` for it.

Opponents (:data:`OPPONENTS`): ``random``, ``stay``, ``patrol``, ``astar``, ``defend``, ``roomba``,
``defend-astar`` (defend first and while intruded, then A*), ``raid`` (to the enemy flag around its
defenders), ``defend-raid`` (``defend-astar`` with nearest-defender guard cells, raiding instead of A*), ``guard-raid``
(``defend-raid`` with a defender on the own flag while it holds), ``watch-raid`` (``guard-raid`` holding only
while an enemy comes near); the last two name their flag sitter with ``sitters(state)`` (:func:`sitter_teams`);
a list of names gives a :class:`SamplerOpponent` (one member drawn per game per episode).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit, prange

from ..game.config import GameConfig
from ..game.engine import PARALLEL_THRESHOLD
from ..game.observe import team_visibility
from ..game.paths import bfs_distances
from ..game.rng import OPPONENT_STREAM, randint, seed_states, uniform
from ..game.state import GameState, UnitLayout

__all__ = [
    "opponent_name",
    "Opponent",
    "RandomOpponent",
    "StayOpponent",
    "PatrolOpponent",
    "AStarOpponent",
    "DefendOpponent",
    "RoombaOpponent",
    "DefendThenAttackOpponent",
    "RaidOpponent",
    "DefendThenRaidOpponent",
    "GuardThenRaidOpponent",
    "WatchThenRaidOpponent",
    "SamplerOpponent",
    "OPPONENTS",
    "TIES",
    "first_ties_allowed",
    "sitter_teams",
    "make_opponent",
]

_DR = np.array([0, -1, 0, 1, 0], dtype=np.int64)
_DC = np.array([0, 0, 1, 0, -1], dtype=np.int64)
_REV = np.array([0, 3, 4, 1, 2], dtype=np.int64)

_INF = 1 << 30
# occupancy bits of the per-game scratch grid
_OWN_G, _OWN_A, _EN_G, _EN_A, _CLAIM_G, _CLAIM_A = 1, 2, 4, 8, 16, 32
# the enemy flag cell: a ground unit's multi-cell run ends when it enters it (engine rule)
_EN_FLAG = 64

# patrol: cells at L1 distance <= _BAND from the territory border form the patrol band
_BAND = 2
_P_TURN = 0.05
# roomba: go for the flag within this path distance; chase intruders within sqrt(_CHASE_R2);
# flee in enemy territory from enemies closer than sqrt(_FLEE_R2)
_FLAG_RANGE = 5
_CHASE_R2 = 25
_FLEE_R2 = 9


# =============================================================================================
# numba helpers (game i of batched arrays; nothing is allocated)
#
# A unit with speed ``sp`` moves up to ``sp`` cells straight in the chosen direction and stops
# before the map edge, an obstacle (ground units) or a cell it cannot enter. The helpers below
# judge an action by its whole run: where it is expected to land (seen units of the same layer
# are taken to stay put) and, for territory-bound policies, whether every cell it could enter
# (units may vacate, so only edges and obstacles surely stop it) is own territory.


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


@njit(cache=True)
def _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags):
    """Mark own units, visible enemy units and the enemy flag in ``occ[i]`` (claims cleared)."""
    h = occ.shape[1]
    w = occ.shape[2]
    for r in range(h):
        for c in range(w):
            occ[i, r, c] = 0
    for u in range(pos.shape[1]):
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if not _inb(r, c, h, w):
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


@njit(cache=True)
def _descend(i, r, c, sp, air, field, cur, obstacles, territory, team, terr_only, occ, allow_units, rng):
    """The action whose landing cell has the smallest ``field`` value in [0, cur) (random ties).

    Free runs come before runs into a unit (those only with ``allow_units``: the occupant may move
    away); claimed landing cells are never taken. 0 when nothing qualifies.
    """
    best = np.int64(_INF) * 4
    n_best = 0
    for a in range(1, 5):
        lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, allow_units)
        if tier < 0:
            continue
        v = np.int64(field[lr, lc])
        if v < 0 or v >= cur:
            continue
        v += tier * _INF
        if v < best:
            best = v
            n_best = 1
        elif v == best:
            n_best += 1
    if n_best == 0:
        return 0
    pick = _tie(rng, i, n_best) if n_best > 1 else 0
    k = 0
    for a in range(1, 5):
        lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, allow_units)
        if tier < 0:
            continue
        v = np.int64(field[lr, lc])
        if v < 0 or v >= cur:
            continue
        if v + tier * _INF == best:
            if k == pick:
                return a
            k += 1
    return 0  # pragma: no cover - unreachable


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
    best = d0
    n_best = 0
    for a in range(1, 5):
        lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, False)
        if tier != 0:
            continue
        d = (tr - lr) * (tr - lr) + (tc - lc) * (tc - lc)
        if d < best:
            best = d
            n_best = 1
        elif d == best and d < d0:
            n_best += 1
    if n_best == 0:
        return 0
    pick = _tie(rng, i, n_best) if n_best > 1 else 0
    k = 0
    for a in range(1, 5):
        lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, terr_only, occ, False)
        if tier != 0:
            continue
        if (tr - lr) * (tr - lr) + (tc - lc) * (tc - lc) == best:
            if k == pick:
                return a
            k += 1
    return 0  # pragma: no cover - unreachable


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


@njit(cache=True)
def _run_bfs(free, tr, tc, sp, dist, queue):
    """Fewest actions to land on (tr, tc) for a unit that moves ``sp`` cells straight per action and
    stops before the edge and cells with ``free != 1``, and on entering the target (the enemy flag,
    as the engine's rule says) (-1: unreachable); nothing is allocated.

    The graph of such runs differs from the 4-neighbour grid when ``sp > 1`` (a run cannot stop
    on a cell with free space behind it), so this is not :func:`hrlctf.game.paths.bfs_distances`,
    which is used for ``sp == 1``. BFS backwards from the target: ``Y`` lands on ``X`` in direction
    ``a`` when the ``k`` cells up to ``X`` are free and ``k == sp`` or the cell past ``X`` is blocked.
    """
    h, w = free.shape
    for r in range(h):
        for c in range(w):
            dist[r, c] = -1
    if not _inb(tr, tc, h, w):
        return
    dist[tr, tc] = 0
    if free[tr, tc] != 1:
        return
    queue[0] = tr * w + tc
    head = 0
    tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        xr = cell // w
        xc = cell - xr * w
        d = dist[xr, xc] + 1
        for a in range(1, 5):
            br = xr + _DR[a]
            bc = xc + _DC[a]
            # a run ends on the target (the enemy flag: engine rule) or before a blocked cell
            stop = (xr == tr and xc == tc) or not (_inb(br, bc, h, w) and free[br, bc] == 1)
            for k in range(1, sp + 1):
                yr = xr - k * _DR[a]
                yc = xc - k * _DC[a]
                if not _inb(yr, yc, h, w) or free[yr, yc] != 1:
                    break
                if (k == sp or stop) and dist[yr, yc] < 0:
                    dist[yr, yc] = d
                    queue[tail] = yr * w + yc
                    tail += 1


@njit(cache=True)
def _static_run_field(i, obstacles, tr, tc, sp, free, dist, queue):
    """:func:`_run_bfs` over the obstacle-free cells of game ``i`` into ``dist[i]`` (``free[i]`` is
    overwritten)."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    for r in range(h):
        for c in range(w):
            free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
    _run_bfs(free[i], tr, tc, sp, dist[i], queue[i])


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


@njit(cache=True)
def _check_maps(check, obstacles, territory, flags, c_obst, c_terr, c_flags, changed):
    """For games in ``check``: does the map differ from the cached copy? Update the copy."""
    n, h, w = obstacles.shape
    for i in range(n):
        changed[i] = False
        if not check[i]:
            continue
        ch = False
        for t in range(2):
            for q in range(2):
                if flags[i, t, q] != c_flags[i, t, q]:
                    ch = True
        if not ch:
            for r in range(h):
                for c in range(w):
                    if obstacles[i, r, c] != c_obst[i, r, c] or territory[i, r, c] != c_terr[i, r, c]:
                        ch = True
                        break
                if ch:
                    break
        if ch:
            changed[i] = True
            for t in range(2):
                for q in range(2):
                    c_flags[i, t, q] = flags[i, t, q]
            for r in range(h):
                for c in range(w):
                    c_obst[i, r, c] = obstacles[i, r, c]
                    c_terr[i, r, c] = territory[i, r, c]


@njit(cache=True)
def _static_fields(mask, obstacles, flags, free, fields, queue):
    """Obstacle-only BFS distance fields from both flags for the games in ``mask``."""
    n, h, w = obstacles.shape
    for i in range(n):
        if not mask[i]:
            continue
        for r in range(h):
            for c in range(w):
                free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
        for t in range(2):
            bfs_distances(free[i], flags[i, t, 0], flags[i, t, 1], fields[i, t], queue[i])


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
def _draw_members(mask, rng, cum, current):
    """Draw a member index per game in ``mask`` with cumulative weights ``cum`` (last = 1)."""
    m = cum.shape[0]
    for i in range(current.shape[0]):
        if mask[i]:
            x = uniform(rng, i)
            k = 0
            while k < m - 1 and x >= cum[k]:
                k += 1
            current[i] = k


# =============================================================================================
# per-game policies


@njit(cache=True)
def _random_game(i, alive, units, rng, out):
    for k in range(units.shape[0]):
        out[i, k] = randint(rng, i, 5) if alive[i, units[k]] else 0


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


@njit(cache=True)
def _astar_game(
    i,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    free,
    dist,
    free2,
    dist2,
    queue,
    rng,
    out,
):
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
    stat_sp = 0  # speed (> 1) whose static run field is in dist2[i]
    for k in range(units.shape[0]):
        u = units[k]
        out[i, k] = 0
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if not _inb(r, c, h, w):
            continue
        air = is_air[u]
        sp = _speed(i, u, speed)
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
                _run_bfs(free[i], fr, fc, sp, dist[i], queue[i])
                free[i, r, c] = 0
                dyn_ok = False
                cur = np.int64(dist[i, r, c])
                best = cur - 1 if cur > 0 else np.int64(_INF)
            if best < _INF:
                # move onto a shortest path's next cell; wait if teammates claimed all of them
                a = _descend(i, r, c, sp, False, dist[i], cur, obstacles, territory, team, False, occ, True, rng)
            else:
                # units block every path: follow the static field (into an occupied cell if need be)
                if sp == 1:
                    field = fields[i, et]
                else:
                    if stat_sp != sp:
                        _static_run_field(i, obstacles, fr, fc, sp, free2, dist2, queue)
                        stat_sp = sp
                    field = dist2[i]
                best = _min_landing(i, r, c, sp, False, field, obstacles, occ)
                s = np.int64(field[r, c])
                cur = min(s if s >= 0 else np.int64(_INF), best + 1)
                a = _descend(i, r, c, sp, False, field, cur, obstacles, territory, team, False, occ, True, rng)
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


@njit(cache=True)
def _defend_game(
    i,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    guard,
    nearest,
    sit,
    keep,
    tfree,
    chase,
    dist,
    queue,
    rng,
    out,
):
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    nu = pos.shape[1]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    fr = flags[i, team, 0]
    fc = flags[i, team, 1]
    n_intr = 0
    for v in range(nu):
        if _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
            if territory[i, pos[i, v, 0], pos[i, v, 1]] == team:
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
            if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                continue
            vr = pos[i, v, 0]
            vc = pos[i, v, 1]
            if territory[i, vr, vc] != team:
                continue
            bfs_distances(tfree[i], vr, vc, dist[i], queue[i])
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
        u = units[k]
        out[i, k] = 0
        air = is_air[u]
        slot = slots[k]
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if not _inb(r, c, h, w):
            continue
        sp = _speed(i, u, speed)
        a = 0
        if territory[i, r, c] != team:
            # outside own territory (not by its own doing): head home
            a = _go_home(i, r, c, sp, air, fr, fc, obstacles, territory, team, occ, fields, rng)
        elif air:
            # UAVs hover over the nearest seen intruder (vision for the team), else over the flag
            tr = np.int64(fr)
            tc = np.int64(fc)
            bd = _INF
            for v in range(nu):
                if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                    continue
                vr = pos[i, v, 0]
                vc = pos[i, v, 1]
                if territory[i, vr, vc] != team:
                    continue
                d = (vr - r) * (vr - r) + (vc - c) * (vc - c)
                if d < bd:
                    bd = d
                    tr = vr
                    tc = vc
            a = _greedy(i, r, c, tr, tc, sp, True, obstacles, territory, team, True, occ, rng)
        else:
            engaged = False
            for v in range(nu):
                if _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                    dr = pos[i, v, 0] - r
                    dc = pos[i, v, 1] - c
                    if dr * dr + dc * dc <= 2:
                        engaged = True
            if engaged:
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


@njit(cache=True)
def _patrol_ok(i, r, c, a, sp, air, obstacles, territory, team, occ, border, b_cur):
    """A free run that stays in own territory and lands in the band (or nearer the border)."""
    lr, lc, tier = _target(i, r, c, a, sp, air, obstacles, territory, team, True, occ, False)
    if tier != 0:
        return False
    b = border[i, lr, lc]
    return b <= _BAND or b < b_cur


@njit(cache=True)
def _patrol_game(
    i,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    border,
    heading,
    rng,
    out,
):
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    fr = flags[i, team, 0]
    fc = flags[i, team, 1]
    for k in range(units.shape[0]):
        u = units[k]
        out[i, k] = 0
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if not _inb(r, c, h, w):
            continue
        air = is_air[u]
        sp = _speed(i, u, speed)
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
                if (
                    b != hd
                    and b != rev
                    and _patrol_ok(i, r, c, b, sp, air, obstacles, territory, team, occ, border, b_cur)
                ):
                    n += 1
            if n > 0:
                pick = randint(rng, i, n)
                q = 0
                for b in range(1, 5):
                    if (
                        b != hd
                        and b != rev
                        and _patrol_ok(i, r, c, b, sp, air, obstacles, territory, team, occ, border, b_cur)
                    ):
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
    nu = pos.shape[1]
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
            m = np.int64(_INF)
            for v in range(nu):
                if _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                    dr = pos[i, v, 0] - lr
                    dc = pos[i, v, 1] - lc
                    if dr * dr + dc * dc < m:
                        m = dr * dr + dc * dc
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
def _roomba_game(
    i,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    free,
    dist,
    queue,
    heading,
    rng,
    out,
):
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    nu = pos.shape[1]
    _build_occ(i, pos, alive, unit_team, is_air, team, vis, full, occ, flags)
    et = 1 - team
    run_sp = 0  # speed (> 1) whose static run field to the enemy flag is in dist[i]
    for k in range(units.shape[0]):
        u = units[k]
        out[i, k] = 0
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if not _inb(r, c, h, w):
            continue
        air = is_air[u]
        sp = _speed(i, u, speed)
        a = -1  # undecided
        if not air:
            d = np.int64(fields[i, et, r, c])
            if 0 < d <= _FLAG_RANGE:
                # near the enemy flag: shortest path (static field; run field for fast units) to it
                if sp == 1:
                    field = fields[i, et]
                else:
                    if run_sp != sp:
                        _static_run_field(i, obstacles, flags[i, et, 0], flags[i, et, 1], sp, free, dist, queue)
                        run_sp = sp
                    field = dist[i]
                best = _min_landing(i, r, c, sp, False, field, obstacles, occ)
                s = np.int64(field[r, c])
                cur = min(s if s >= 0 else np.int64(_INF), best + 1)
                a = _descend(i, r, c, sp, False, field, cur, obstacles, territory, team, False, occ, True, rng)
                if a == 0:
                    a = -1
            if a < 0:
                here = territory[i, r, c]
                if here == team:
                    # at home: chase the nearest seen intruder within range
                    bd = _CHASE_R2 + 1
                    tr = -1
                    tc = -1
                    for v in range(nu):
                        if not _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                            continue
                        vr = pos[i, v, 0]
                        vc = pos[i, v, 1]
                        if territory[i, vr, vc] != team:
                            continue
                        dd = (vr - r) * (vr - r) + (vc - c) * (vc - c)
                        if dd < bd:
                            bd = dd
                            tr = vr
                            tc = vc
                    if tr >= 0:
                        if bd <= 2:
                            a = 0  # engaged: hold the home cell
                        else:
                            a = _approach(i, r, c, tr, tc, sp, False, obstacles, territory, team, True, occ, rng)
                            if a == 0:
                                a = -1
                elif here == et:
                    # in enemy territory: flee from seen enemy ground units that come close
                    near = False
                    for v in range(nu):
                        if _seen_enemy_ground(i, v, pos, alive, unit_team, is_air, team, vis, full, h, w):
                            dr = pos[i, v, 0] - r
                            dc = pos[i, v, 1] - c
                            if dr * dr + dc * dc < _FLEE_R2:
                                near = True
                    if near:
                        a = _flee(
                            i, r, c, sp, obstacles, territory, team, occ, pos, alive, unit_team, is_air, vis, full, rng
                        )
        if a < 0:
            a = _heading_step(i, k, r, c, sp, air, obstacles, territory, team, occ, heading, rng)
        elif a > 0:
            heading[i, k] = a
        _claim(i, r, c, a, sp, air, obstacles, occ)
        out[i, k] = a


# =============================================================================================
# drivers (serial and prange)


@njit(cache=True)
def _raid_serial(active, obstacles, territory, flags, pos, alive, speed, unit_team, is_air, units, team, vis, full,
                 occ, fields, margin, home_margin, free, dist, queue, rng, out):
    """``raid``: per game one BFS field to the enemy flag over the free cells, with every cell within
    ``margin`` (Chebyshev; ``home_margin`` for cells of the own territory) of a seen enemy ground unit standing
    in its own territory blocked (the flag cell stays open); each ground unit steps to the neighbour that lowers
    it most (the first such move in action order). A unit the blocks cut off from the flag steps to the cell
    (staying included) farthest from those enemies, up to 3, the own territory and then staying preferred on
    ties (:func:`_keep_away`). UAVs fly straight-line greedy toward the enemy flag."""
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    nu = pos.shape[1]
    reach = max(margin, home_margin)
    for i in range(active.shape[0]):
        if not active[i]:
            continue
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
            u = units[k]
            out[i, k] = 0
            if not alive[i, u]:
                continue
            r = pos[i, u, 0]
            c = pos[i, u, 1]
            if not _inb(r, c, h, w):
                continue
            if is_air[u]:
                a = _greedy(i, r, c, tr, tc, _speed(i, u, speed), True, obstacles, territory, team, False, occ, rng)
                _claim(i, r, c, a, _speed(i, u, speed), True, obstacles, occ)
                out[i, k] = a
                continue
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
            out[i, k] = move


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
def _random_serial(active, alive, units, rng, out):
    for i in range(active.shape[0]):
        if active[i]:
            _random_game(i, alive, units, rng, out)


@njit(cache=True)
def _astar_serial(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    free,
    dist,
    free2,
    dist2,
    queue,
    rng,
    out,
):
    for i in range(active.shape[0]):
        if active[i]:
            _astar_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                free,
                dist,
                free2,
                dist2,
                queue,
                rng,
                out,
            )


@njit(cache=True, parallel=True)
def _astar_parallel(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    free,
    dist,
    free2,
    dist2,
    queue,
    rng,
    out,
):
    for i in prange(active.shape[0]):
        if active[i]:
            _astar_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                free,
                dist,
                free2,
                dist2,
                queue,
                rng,
                out,
            )


@njit(cache=True)
def _defend_serial(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    guard,
    nearest,
    sit,
    keep,
    tfree,
    chase,
    dist,
    queue,
    rng,
    out,
):
    for i in range(active.shape[0]):
        if active[i]:
            _defend_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                guard,
                nearest,
                sit,
                keep,
                tfree,
                chase,
                dist,
                queue,
                rng,
                out,
            )


@njit(cache=True, parallel=True)
def _defend_parallel(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    guard,
    nearest,
    sit,
    keep,
    tfree,
    chase,
    dist,
    queue,
    rng,
    out,
):
    for i in prange(active.shape[0]):
        if active[i]:
            _defend_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                guard,
                nearest,
                sit,
                keep,
                tfree,
                chase,
                dist,
                queue,
                rng,
                out,
            )


@njit(cache=True)
def _patrol_serial(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    border,
    heading,
    rng,
    out,
):
    for i in range(active.shape[0]):
        if active[i]:
            _patrol_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                border,
                heading,
                rng,
                out,
            )


@njit(cache=True)
def _roomba_serial(
    active,
    obstacles,
    territory,
    flags,
    pos,
    alive,
    speed,
    unit_team,
    is_air,
    units,
    team,
    vis,
    full,
    occ,
    fields,
    free,
    dist,
    queue,
    heading,
    rng,
    out,
):
    for i in range(active.shape[0]):
        if active[i]:
            _roomba_game(
                i,
                obstacles,
                territory,
                flags,
                pos,
                alive,
                speed,
                unit_team,
                is_air,
                units,
                team,
                vis,
                full,
                occ,
                fields,
                free,
                dist,
                queue,
                heading,
                rng,
                out,
            )


# =============================================================================================
# Python classes


def _as_mask(mask: np.ndarray | None, n: int) -> np.ndarray:
    if mask is None:
        return np.ones(n, np.bool_)
    m = np.asarray(mask)
    if m.shape != (n,):
        raise ValueError(f"mask has shape {m.shape}; expected ({n},) booleans")
    return np.ascontiguousarray(m, dtype=np.bool_)


#: The ways to break ties between equally good moves (:meth:`Opponent.break_ties`).
TIES = ("random", "first")
_NO_STREAM = np.zeros(0, np.uint64)  # the kernels' "first tie" stream (:func:`_tie`)


class Opponent:
    """Base class of the batched heuristic opponents.

    ``cfg`` gives the observability (``cfg.obs.full``) and the initial unit layout; the layout of
    the states passed in is used (``state.layout.team_units(team)``), so a state with another
    composition just reallocates the buffers. ``parallel`` forces numba's ``prange`` kernels on or
    off (default: on from :data:`hrlctf.game.engine.PARALLEL_THRESHOLD` games, where a kernel has a
    parallel variant).

    Subclasses implement :meth:`_act` (write the actions of the games in ``active``) and, where
    they keep memory, :meth:`_on_episode` / :meth:`_on_map`.
    """

    name: str = "opponent"
    #: whether the opponent needs the per-game static BFS fields from the flags
    needs_maps: bool = False
    #: how ties between equally good moves are broken: ``"random"`` (from the game's stream) or ``"first"``
    #: (the first in action order, up / right / down / left; between the two axes of a straight-line greedy
    #: move, the vertical one): :meth:`break_ties`
    ties: str = "random"
    #: whether the opponent draws random numbers only to break ties, so that ``ties = "first"`` makes its play a
    #: function of the state (:meth:`break_ties` refuses ``"first"`` for the others)
    random_only_on_ties: bool = False
    #: whether the team puts one defender on its own flag at times (``sitters(state)`` says which unit, when)
    has_sitter: bool = False

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None) -> None:
        if team not in (0, 1) or isinstance(team, bool):
            raise ValueError(f"team = {team!r} is not allowed; expected 0 (blue) or 1 (red)")
        self.cfg = cfg
        self.team = int(team)
        self.parallel = parallel
        self.full = bool(cfg.obs.full)
        layout = UnitLayout.from_config(cfg)
        self.units = layout.team_units(self.team).astype(np.int64)
        self.n_units = int(self.units.size)
        self.rng: np.ndarray | None = None
        self._stream = OPPONENT_STREAM
        self._n = -1
        self._shape = (0, 0)
        self._layout_key: tuple[bytes, bytes] | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(team={self.team})"

    # ------------------------------------------------------------------ public API
    def seed(self, seeds: np.ndarray) -> None:
        """Seed game ``i``'s stream from ``seeds[i]`` ((N,) integers) with ``OPPONENT_STREAM``."""
        s = np.asarray(seeds)
        if s.ndim != 1 or s.size == 0 or s.dtype.kind not in "iu":
            raise ValueError(f"seeds must be a non-empty 1-D integer array, got shape {s.shape} dtype {s.dtype}")
        self.rng = seed_states(s.astype(np.int64).astype(np.uint64), self._stream)

    def reset(self, state: GameState, mask: np.ndarray | None = None) -> None:
        """Start new episodes for the games in ``mask`` (all if None): per-episode memory is reset."""
        self._prepare(state, _as_mask(mask, state.n_games))

    def act(self, state: GameState) -> np.ndarray:
        """World-frame actions (N, n_team_units) int8 in 0..4 of this team's units (layout order)."""
        self._prepare(state, None)
        out = np.zeros((state.n_games, self.n_units), np.int8)
        self._act(state, np.logical_not(state.done), out)
        return out

    def break_ties(self, ties: str) -> Opponent:
        """Set :attr:`ties` and return this opponent. ``"first"`` is allowed only where
        :attr:`random_only_on_ties` holds (``stay``, ``astar``, ``defend``, ``raid`` and the teams built from them,
        ``ValueError`` naming those otherwise): their play is then a function of the state, which a policy
        distilled from them can match exactly (:mod:`hrlctf.rl.teacher`)."""
        if ties not in TIES:
            raise ValueError(f"ties = {ties!r} is not allowed; expected one of {', '.join(TIES)}")
        if ties == "first" and not self.random_only_on_ties:
            raise ValueError(f"ties = 'first' is not allowed for {self.name}: it draws random moves, not only "
                             f"tie-breaks; allowed for {', '.join(first_ties_allowed())}")
        self.ties = ties
        return self

    def _tie_stream(self) -> np.ndarray:
        """The stream the kernels break ties from: :attr:`rng`, or an empty one with ``ties = "first"``."""
        return _NO_STREAM if self.ties == "first" else self.rng

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """Everything this opponent carries between calls, as plain data (copies).

        Generic over the instance: every numpy array attribute (random streams, per-map caches,
        distance fields, headings, scratch grids, ...) is copied, with the allocation bookkeeping
        (batch size, map shape, unit layout, stream offset). Restore with :meth:`set_state` on an
        opponent of the same kind and team.
        """
        arrays = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        out: dict[str, Any] = {
            "class": type(self).__name__,
            "team": self.team,
            "full": self.full,
            "n": int(self._n),
            "shape": [int(x) for x in self._shape],
            "n_units": int(self.n_units),
            "stream": int(self._stream),
            "arrays": arrays,
        }
        if self._layout_key is not None:
            out["layout_team"] = np.frombuffer(self._layout_key[0], np.int8).copy()
            out["layout_air"] = np.frombuffer(self._layout_key[1], np.bool_).copy()
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned; ``ValueError`` naming the mismatch if ``state``
        comes from another kind of opponent (class, team, observability, sampler members/weights)."""
        self._check_state(state)
        self._apply_state(state)

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        """Raise ``ValueError`` if ``state`` cannot be restored into this opponent (changes nothing)."""
        if not isinstance(state, dict) or not isinstance(state.get("arrays"), dict):
            raise ValueError(f"{where} mismatch: the state holds no opponent state")
        mine = f"{type(self).__name__}(team={self.team})"
        theirs = f"{state.get('class')}(team={state.get('team')})"
        if state.get("class") != type(self).__name__ or state.get("team") != self.team:
            raise ValueError(f"{where} mismatch: the state was saved from {theirs}, this env plays {mine}")
        if bool(state.get("full")) != self.full:
            raise ValueError(
                f"{where} mismatch: the state's {theirs} ran with obs.full = {state.get('full')}, this one with "
                f"{self.full}"
            )
        for k, v in state["arrays"].items():
            if not isinstance(v, np.ndarray):
                raise ValueError(f"{where} mismatch: array {k!r} of the state is a {type(v).__name__}, not an array")

    def _apply_state(self, state: dict[str, Any]) -> None:
        arrays = state["arrays"]
        for k in [k for k, v in vars(self).items() if isinstance(v, np.ndarray) and k not in arrays]:
            if k == "rng":
                self.rng = None
            else:  # a lazily allocated buffer the saved opponent did not have yet
                delattr(self, k)
        if "rng" not in arrays:
            self.rng = None
        for k, v in arrays.items():
            setattr(self, k, np.array(v, copy=True, order="C"))
        self._n = int(state["n"])
        self._shape = tuple(int(x) for x in state["shape"])
        self.n_units = int(state["n_units"])
        self._stream = int(state["stream"])
        if "layout_team" in state:
            team = np.asarray(state["layout_team"], np.int8)
            air = np.asarray(state["layout_air"], np.bool_)
            self._layout_key = (team.tobytes(), air.tobytes())
        else:
            self._layout_key = None

    # ------------------------------------------------------------------ machinery
    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        """Allocate for this batch if needed, refresh per-map caches and start new episodes."""
        n = state.n_games
        h, w = state.shape
        lay = state.layout
        key = (lay.team.tobytes(), lay.is_air.tobytes())
        if n != self._n or (h, w) != self._shape or key != self._layout_key:
            self.units = lay.team_units(self.team).astype(np.int64)
            self.n_units = int(self.units.size)
            self._unit_air = lay.is_air[self.units]
            self._layout_key = key
            self._n = n
            self._shape = (h, w)
            self._episode = np.full(n, -1, np.int64)
            if self.needs_maps:
                self._map_id = np.full(n, -1, np.int64)
                self._c_obst = np.zeros((n, h, w), np.uint8)
                self._c_terr = np.zeros((n, h, w), np.int8)
                self._c_flags = np.full((n, 2, 2), -1, np.int16)
                self._changed = np.zeros(n, np.bool_)
                self._fields = np.full((n, 2, h, w), -1, np.int32)
                self._free = np.zeros((n, h, w), np.uint8)
                self._dist = np.zeros((n, h, w), np.int32)
                self._queue = np.zeros((n, h * w), np.int32)
                self._occ = np.zeros((n, h, w), np.uint8)
                self._vis = np.zeros((n, h, w) if not self.full else (1, 1, 1), np.uint8)
            self._alloc(n, h, w)
        if self.rng is None or self.rng.shape[0] != n:
            self.seed(np.arange(n, dtype=np.int64))
        new = state.episode != self._episode
        if force is not None:
            new |= force
        if self.needs_maps:
            check = new | (state.map_id != self._map_id)
            if check.any():
                _check_maps(
                    check,
                    state.obstacles,
                    state.territory,
                    state.flags,
                    self._c_obst,
                    self._c_terr,
                    self._c_flags,
                    self._changed,
                )
                changed = self._changed
                if changed.any():
                    _static_fields(changed, state.obstacles, state.flags, self._free, self._fields, self._queue)
                    self._on_map(state, changed)
                    new |= changed
            self._map_id[:] = state.map_id
        self._episode[:] = state.episode
        if new.any():
            self._on_episode(state, new)

    def _visibility(self, state: GameState) -> np.ndarray:
        if not self.full:
            team_visibility(state, self.team, False, out=self._vis)
        return self._vis

    def _use_parallel(self, n: int) -> bool:
        return self.parallel if self.parallel is not None else n >= PARALLEL_THRESHOLD

    def _alloc(self, n: int, h: int, w: int) -> None:
        """Allocate subclass buffers for ``n`` games of ``h x w``."""

    def _on_map(self, state: GameState, changed: np.ndarray) -> None:
        """Recompute subclass per-map data for the games in ``changed``."""

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        """Reset subclass per-episode memory for the games in ``new``."""

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        """Write the actions of the games in ``active`` into ``out`` (other rows are left alone)."""
        raise NotImplementedError


class StayOpponent(Opponent):
    """Every unit stays (action 0) every step."""

    random_only_on_ties = True
    name = "stay"

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        out[active] = 0


class RandomOpponent(Opponent):
    """Every alive unit draws a uniform action 0..4 every step from its game's stream."""

    name = "random"

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        _random_serial(active, state.alive, self.units, self.rng, out)


class _MapOpponent(Opponent):
    """An opponent that uses the static map fields and the occupancy scratch grid."""

    needs_maps = True

    def _common(self, state: GameState) -> tuple:
        return (
            state.obstacles,
            state.territory,
            state.flags,
            state.pos,
            state.alive,
            state.speed,
            state.layout.team,
            state.layout.is_air,
            self.units,
            self.team,
            self._visibility(state),
            self.full,
            self._occ,
            self._fields,
        )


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
    the flag (:func:`_run_bfs`, per unit, own cell excepted), choosing the action whose landing
    cell lowers it. UAVs fly straight-line greedy toward the enemy flag.
    """

    random_only_on_ties = True
    name = "astar"

    def _alloc(self, n: int, h: int, w: int) -> None:
        self._free2 = np.zeros((n, h, w), np.uint8)
        self._dist2 = np.zeros((n, h, w), np.int32)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        fn = _astar_parallel if self._use_parallel(state.n_games) else _astar_serial
        fn(active, *self._common(state), self._free, self._dist, self._free2, self._dist2, self._queue,
           self._tie_stream(), out)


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
        fn = _defend_parallel if self._use_parallel(state.n_games) else _defend_serial
        fn(active, *self._common(state), self._guard, self.assign == "nearest", self.sit,
           np.asarray(state.t) < self.chase_after, self._tfree, self._chase,
           self._dist, self._queue, self._tie_stream(), out)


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
        _patrol_serial(active, *self._common(state), self._border, self._heading, self.rng, out)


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
        _roomba_serial(active, *self._common(state), self._free, self._dist, self._queue, self._heading, self.rng, out)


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

    The eighth session added ``home_margin`` and the keep-away move. Before, a cut-off unit stood still: a
    third of the raider's deaths against patrol were such units, most of the rest fights at the border. On the
    thesis game 0.952 / 0.898 / 0.342 against random / patrol / A* became 0.967 / 0.945 / 0.345 (600 games,
    ``evaluate(..., seed=5)``; the keep-away move alone: 0.965 / 0.915 / 0.343). The home margin cuts the units
    lost to patrol by about a quarter (1.21 to 0.89 a game over 600 other seeds, where both won 0.93).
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
        _raid_serial(active, *self._common(state), self.margin, self.home_margin, self._free, self._dist,
                     self._queue, self._tie_stream(), out)


class DefendThenAttackOpponent(Opponent):
    """Holds, then attacks: ``defend`` while an enemy ground unit stands in the own territory or for the first
    :attr:`hold_steps` steps of an episode, ``astar`` otherwise (every unit switches together, per game).
    :class:`DefendThenRaidOpponent` raids instead of A*. With ``sit`` the defence puts one defender on the own
    flag (the living ground unit nearest it, :meth:`DefendOpponent.sitter`; the guard cells then go to the
    nearest defenders); once it attacks, every unit attacks. (A sitter that stays home while the others attack
    measured worse in the sixth session, with the raider of then: 0.88 / 0.78 / 0.93 against random / patrol /
    A*, the three raiders drawing often.)

    On the thesis game (``benchmarks/heuristic_ceiling.py``) it wins 0.77 / 0.83 / 0.83 against random / patrol /
    A* over 300 games (``watch-raid`` does best, 0.95 / 0.93 / 0.97): A* rushes the flag within 20 steps, so a team
    that attacks at once loses to it, while one that only defends never wins. Reads enemy positions only where the
    team sees them (``cfg.obs.full`` False), like its members. The members draw from their own streams
    (``OPPONENT_STREAM + 11`` and ``+ 12``). ``hold_steps`` (default 20): the steps at the start of an episode
    during which the team defends whatever it sees.
    """

    random_only_on_ties = True
    name = "defend-astar"
    #: how the defend member assigns guard cells (:class:`DefendOpponent`)
    assign = "index"
    #: whether the defence puts one defender on the own flag (:class:`DefendOpponent` ``sit``)
    sit = False

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, hold_steps: int = 20,
                 sit: bool | None = None) -> None:
        super().__init__(cfg, team, parallel)
        if not isinstance(hold_steps, int) or isinstance(hold_steps, bool) or hold_steps < 0:
            raise ValueError(f"hold_steps = {hold_steps!r} is not allowed; expected an integer >= 0")
        if sit is not None and not isinstance(sit, bool):
            raise ValueError(f"sit = {sit!r} is not allowed; expected true or false")
        self.hold_steps = hold_steps
        if sit is not None:
            self.sit = sit
        self.defend = DefendOpponent(cfg, team, parallel=parallel, assign="nearest" if self.sit else self.assign,
                                     sit=self.sit)
        self.attack = self._attacker(cfg, team, parallel)
        self.defend._stream = OPPONENT_STREAM + 11
        self.attack._stream = OPPONENT_STREAM + 12

    def _attacker(self, cfg: GameConfig, team: int, parallel: bool | None) -> Opponent:
        return AStarOpponent(cfg, team, parallel=parallel)

    def break_ties(self, ties: str) -> Opponent:
        """Set :attr:`ties` for this team and both members (:meth:`Opponent.break_ties`)."""
        super().break_ties(ties)
        self.defend.break_ties(ties)
        self.attack.break_ties(ties)
        return self

    def seed(self, seeds: np.ndarray) -> None:
        """Seed both members' streams from the per-game ``seeds``."""
        super().seed(seeds)
        self.defend.seed(seeds)
        self.attack.seed(seeds)

    def get_state(self) -> dict[str, Any]:
        """Its own state and both members' states."""
        out = super().get_state()
        out["members"] = [self.defend.get_state(), self.attack.get_state()]
        return out

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        super()._check_state(state, where)
        members = state.get("members")
        if not isinstance(members, list) or len(members) != 2:
            raise ValueError(f"{where} mismatch: the state holds no member states for {self.name}")
        self.defend._check_state(members[0], f"{where} member defend")
        self.attack._check_state(members[1], f"{where} member {self.attack.name}")

    def _apply_state(self, state: dict[str, Any]) -> None:
        super()._apply_state(state)
        self.defend._apply_state(state["members"][0])
        self.attack._apply_state(state["members"][1])

    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        super()._prepare(state, force)
        self.defend._prepare(state, force)
        self.attack._prepare(state, force)

    def seen_enemies(self, state: GameState) -> tuple[np.ndarray, np.ndarray]:
        """The enemy ground units: (N, E, 2) positions and (N, E) whether each is alive and seen by the team."""
        lay = state.layout
        enemies = lay.team_units(1 - self.team)
        enemies = enemies[~lay.is_air[enemies]]
        pos = state.pos[:, enemies].astype(np.intp)
        ok = state.alive[:, enemies].copy()
        if enemies.size and not self.full:
            games = np.arange(state.n_games)[:, None]
            ok &= self.defend._visibility(state)[games, pos[..., 0], pos[..., 1]] > 0
        return pos, ok

    def intruded(self, state: GameState, seen: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N,) whether a living enemy ground unit the team sees stands in its territory (``seen``: what
        :meth:`seen_enemies` gives for ``state``, to reuse it)."""
        pos, ok = self.seen_enemies(state) if seen is None else seen
        games = np.arange(state.n_games)[:, None]
        return ((state.territory[games, pos[..., 0], pos[..., 1]] == self.team) & ok).any(axis=1)

    def holding(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team defends this step: in its first :attr:`hold_steps` steps, or while a
        living enemy ground unit it sees stands in its territory."""
        return (np.asarray(state.t) < self.hold_steps) | self.intruded(state)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        hold = self.holding(state)
        self.defend._act(state, active & hold, out)
        self.attack._act(state, active & ~hold, out)


class DefendThenRaidOpponent(DefendThenAttackOpponent):
    """``defend-astar``'s hold rule, with guard cells assigned to the nearest defenders every step (``defend``
    with ``assign = "nearest"``) and a :class:`RaidOpponent` (around the enemy's defenders, ``margin`` 2)
    instead of A* once it attacks: 0.92 / 0.89 / 0.80 against random / patrol / A* on the thesis game
    (``benchmarks/heuristic_ceiling.py``), and a teacher (:mod:`hrlctf.rl.teacher`) whose every decision
    but the hold rule's step count follows from the board (which ``game.obs.clock`` shows too).
    """

    name = "defend-raid"
    assign = "nearest"

    def _attacker(self, cfg: GameConfig, team: int, parallel: bool | None) -> Opponent:
        return RaidOpponent(cfg, team, parallel=parallel)


class GuardThenRaidOpponent(DefendThenRaidOpponent):
    """``defend-raid`` whose defence puts a sitter on the own flag (``sit``): while it holds, the defender
    nearest the flag stands on it, so no enemy can capture while it lives, and the others guard and chase;
    once it attacks, all four raid. Against A*'s rush that is worth 0.93 wins instead of 0.80
    (``benchmarks/heuristic_ceiling.py``)."""

    name = "guard-raid"
    sit = True
    has_sitter = True

    def sitting(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team has a defender sitting on (or walking to) its own flag this step:
        while it holds."""
        return self.holding(state)

    def sitters(self, state: GameState) -> np.ndarray:
        """(N, team units) the defender that sits on the own flag this step (:meth:`DefendOpponent.sitter`, in
        the games that are :meth:`sitting`): True for at most one unit per game. Call after :meth:`act` in the
        same step."""
        out = np.zeros((state.n_games, len(self.units)), np.bool_)
        s = self.defend.sitter(state)
        games = np.flatnonzero(self.sitting(state) & (s >= 0))
        out[games, s[games]] = True
        return out


class WatchThenRaidOpponent(GuardThenRaidOpponent):
    """``guard-raid`` that holds only when an attack comes: the defender nearest the own flag sits on it for the
    first :attr:`sit_steps` steps (default 30), and the team defends during its first :attr:`hold_steps` steps
    (default 20) only while it sees an enemy ground unit within :attr:`watch_radius` (default 16, Manhattan) of
    the own flag that is not walking the border, and at any time while one stands in the own territory; every
    other unit raids. From step :attr:`band_after` (default 6) on, an enemy standing in its own territory within
    :attr:`band` (default 2, Chebyshev) of the own territory is taken for a border guard, not an attacker
    (``patrol`` walks that band; an attacker crossing it stands in the own territory a step later). Through its
    first :attr:`guard_steps` steps (default 30) the defenders do not chase intruders: each holds its guard cell
    next to the flag (``defend``'s ``chase_after``), so a rush meets the sitter with its guards beside it.

    Every defend-first team above pays for its hold against enemies that never come: A* rushes the flag within
    20 steps, patrol and random stay home. On the thesis game this one wins 0.944 / 0.914 / 0.959 against random /
    patrol / A* over 3,000 games each (``evaluate(..., seed=5)``); with ``guard_steps = 0`` (the version up to
    the tenth session, guards chasing) 0.952 / 0.914 / 0.917, its A* losses 0.060 instead of 0.025, most of them a
    sitter killed on the flag while its guards chased; ``guard-raid`` wins 0.92 / 0.84 / 0.93 over 1,500: the best
    worst case of the scripted teams. Without the band rule (the seventh session's version, radius 12) it was
    0.96 / 0.89 / 0.90 with the same raider: a radius alone trades patrol against A*. Its rule reads one board
    and the step count, so a policy that sees ``game.obs.clock`` can follow it (:mod:`hrlctf.rl.teacher`).
    """

    name = "watch-raid"

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None, hold_steps: int = 20,
                 sit_steps: int = 30, watch_radius: int = 16, band: int = 2, band_after: int = 6,
                 guard_steps: int = 30) -> None:
        super().__init__(cfg, team, parallel, hold_steps=hold_steps)
        for key, v in (("sit_steps", sit_steps), ("watch_radius", watch_radius), ("band", band),
                       ("band_after", band_after), ("guard_steps", guard_steps)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{key} = {v!r} is not allowed; expected an integer >= 0")
        self.guard_steps = guard_steps
        self.defend.chase_after = guard_steps
        self.sit_steps = sit_steps
        self.watch_radius = watch_radius
        self.band = band
        self.band_after = band_after

    def guarding_border(self, state: GameState, pos: np.ndarray) -> np.ndarray:
        """(N, E) whether each enemy at ``pos`` (N, E, 2) stands in its own territory within :attr:`band`
        (Chebyshev) of a cell of the own territory, from step :attr:`band_after` on."""
        terr = state.territory
        n, h, w = terr.shape
        games = np.arange(n)[:, None]
        near = np.zeros(pos.shape[:2], np.bool_)
        for dr in range(-self.band, self.band + 1):
            rr = pos[..., 0] + dr
            for dc in range(-self.band, self.band + 1):
                cc = pos[..., 1] + dc
                ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                near |= ok & (terr[games, np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)] == self.team)
        away = terr[games, pos[..., 0], pos[..., 1]] == 1 - self.team
        return near & away & (np.asarray(state.t)[:, None] >= self.band_after)

    def watched(self, state: GameState, seen: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N,) whether an enemy ground unit the team sees stands within :attr:`watch_radius` of the own flag
        and is not :meth:`guarding_border` (``seen`` as for :meth:`intruded`)."""
        pos, ok = self.seen_enemies(state) if seen is None else seen
        flag = state.flags[:, self.team].astype(np.intp)
        d = np.abs(pos - flag[:, None, :]).sum(axis=-1)
        return ((d <= self.watch_radius) & ok & ~self.guarding_border(state, pos)).any(axis=1)

    def holding(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's whole team defends this step: in its first :attr:`hold_steps` steps while an
        enemy is :meth:`watched`, or while one stands in the own territory."""
        early = np.asarray(state.t) < self.hold_steps
        seen = self.seen_enemies(state)  # the team's visibility, computed once for both tests
        return (early & self.watched(state, seen)) | self.intruded(state, seen)

    def sitting(self, state: GameState) -> np.ndarray:
        """(N,) whether each game's team has a sitter this step: in its first :attr:`sit_steps` steps, and
        while it holds."""
        return self.holding(state) | (np.asarray(state.t) < self.sit_steps)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        hold = self.holding(state)
        # games where only the sitter defends: both members act, the sitter takes the defence's action
        mixed = active & ~hold & (np.asarray(state.t) < self.sit_steps)
        self.defend._act(state, active & (hold | mixed), out)
        sitter_moves = out.copy()
        self.attack._act(state, active & ~hold, out)
        games = np.flatnonzero(mixed)
        if games.size:
            s = self.defend.sitter(state)[games]
            keep = s >= 0
            out[games[keep], s[keep]] = sitter_moves[games[keep], s[keep]]


class SamplerOpponent(Opponent):
    """Plays one member opponent per game per episode, drawn from the game's own stream.

    ``members``: opponent names or :class:`Opponent` instances of the same team; ``weights``:
    non-negative, not all zero (default uniform). :attr:`current` (N,) gives the index into
    :attr:`names` of the member playing each game in its current episode (-1 before the first);
    :meth:`current_names` the names. Member ``k`` draws from its own stream
    (``OPPONENT_STREAM + 1 + k``), the choice from ``OPPONENT_STREAM``.
    """

    name = "sampler"

    def __init__(
        self,
        cfg: GameConfig,
        team: int,
        members: Sequence[str | Opponent],
        weights: Sequence[float] | None = None,
        parallel: bool | None = None,
    ) -> None:
        super().__init__(cfg, team, parallel)
        if len(members) == 0:
            raise ValueError(f"an opponent sampler needs at least one member; allowed: {', '.join(OPPONENTS)}")
        self.members: list[Opponent] = [
            m if isinstance(m, Opponent) else make_opponent(m, cfg, team, parallel=parallel) for m in members
        ]
        for m in self.members:
            if m.team != self.team:
                raise ValueError(f"member {m!r} plays team {m.team}; the sampler plays team {self.team}")
        for k, m in enumerate(self.members):
            m._stream = OPPONENT_STREAM + 1 + k
        self.names: tuple[str, ...] = tuple(m.name for m in self.members)
        if weights is None:
            weights = [1.0] * len(self.members)
        wts = np.asarray(weights, np.float64)
        if wts.shape != (len(self.members),) or not np.all(np.isfinite(wts)) or (wts < 0).any() or wts.sum() <= 0:
            raise ValueError(
                f"weights = {list(weights)!r} is not allowed; expected {len(self.members)} non-negative "
                "numbers, not all zero"
            )
        self.weights = wts / wts.sum()
        self._cum = np.cumsum(self.weights)
        self._cum[-1] = 1.0
        self.current = np.full(0, -1, np.int64)

    def __repr__(self) -> str:
        return f"SamplerOpponent(team={self.team}, members={list(self.names)})"

    def seed(self, seeds: np.ndarray) -> None:
        """Seed the choice stream and every member's stream from the per-game ``seeds``."""
        super().seed(seeds)
        for m in self.members:
            m.seed(seeds)

    def current_names(self) -> np.ndarray:
        """(N,) names of the members playing each game now ('' before the first episode)."""
        names = np.array([*self.names, ""], dtype=object)
        return names[self.current]

    def get_state(self) -> dict[str, Any]:
        """The sampler's own state (choice stream, :attr:`current`, ...) and its members' states."""
        out = super().get_state()
        out["names"] = list(self.names)
        out["members"] = [m.get_state() for m in self.members]
        return out

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        super()._check_state(state, where)
        names = state.get("names")
        if names != list(self.names):
            raise ValueError(f"{where} mismatch: the state's sampler plays {names}, this one {list(self.names)}")
        saved_w = state["arrays"].get("weights")
        if saved_w is None or saved_w.shape != self.weights.shape or not np.array_equal(saved_w, self.weights):
            raise ValueError(
                f"{where} mismatch: the state's sampler weights are {None if saved_w is None else saved_w.tolist()}, "
                f"this one's {self.weights.tolist()}"
            )
        members = state.get("members")
        if not isinstance(members, list) or len(members) != len(self.members):
            raise ValueError(f"{where} mismatch: the state holds no member states for {list(self.names)}")
        for k, (m, ms) in enumerate(zip(self.members, members, strict=True)):
            m._check_state(ms, f"{where} member {k} ({m.name})")

    def _apply_state(self, state: dict[str, Any]) -> None:
        super()._apply_state(state)
        for m, ms in zip(self.members, state["members"], strict=True):
            m._apply_state(ms)

    def _alloc(self, n: int, h: int, w: int) -> None:
        self.current = np.full(n, -1, np.int64)

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        _draw_members(new, self.rng, self._cum, self.current)

    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        """Prepare the sampler (drawing members at new episodes) and every member."""
        super()._prepare(state, force)
        for opp in self.members:
            opp._prepare(state, force)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        for k, opp in enumerate(self.members):
            mask = active & (self.current == k)
            if mask.any():
                opp._act(state, mask, out)


#: The opponents by name.
OPPONENTS: dict[str, type[Opponent]] = {
    "random": RandomOpponent,
    "stay": StayOpponent,
    "patrol": PatrolOpponent,
    "astar": AStarOpponent,
    "defend": DefendOpponent,
    "roomba": RoombaOpponent,
    "defend-astar": DefendThenAttackOpponent,
    "raid": RaidOpponent,
    "defend-raid": DefendThenRaidOpponent,
    "guard-raid": GuardThenRaidOpponent,
    "watch-raid": WatchThenRaidOpponent,
}

_ALIASES = {"defense": "defend", "a*": "astar"}


def opponent_name(spec: str) -> str:
    """The canonical name of one opponent entry (``"Random:2"`` -> ``"random"``, ``"defense"`` -> ``"defend"``),
    as a sampled pool reports it (``info["final_opponent"]``)."""
    return _parse_token(spec)[0]


def _parse_token(token: str) -> tuple[str, float | None]:
    name, sep, weight = token.strip().partition(":")
    name = name.strip().lower()
    name = _ALIASES.get(name, name)
    if name not in OPPONENTS:
        raise ValueError(f"unknown opponent {name!r}; allowed: {', '.join(OPPONENTS)}")
    if not sep:
        return name, None
    try:
        return name, float(weight)
    except ValueError:
        raise ValueError(f"opponent weight {weight.strip()!r} in {token.strip()!r} is not a number") from None


def first_ties_allowed() -> list[str]:
    """The names of the opponents that draw random numbers only to break ties (``break_ties("first")`` allowed)."""
    return [k for k, v in OPPONENTS.items() if v.random_only_on_ties]


def sitter_teams() -> list[str]:
    """The names of the opponents that put one defender on their own flag at times (``sitters(state)``)."""
    return [k for k, v in OPPONENTS.items() if v.has_sitter]


def make_opponent(
    spec: str | list[str] | tuple[str, ...] | Opponent,
    cfg: GameConfig,
    team: int,
    weights: Sequence[float] | None = None,
    parallel: bool | None = None,
) -> Opponent:
    """Build an opponent for ``team`` from a name, a list of names or an instance.

    A name (one of :data:`OPPONENTS`; ``defense`` means ``defend``) gives that opponent; a list or
    tuple of names/instances, or a comma-separated string (``"random,patrol,astar"``; ``name:w``
    tokens give weights), gives a :class:`SamplerOpponent`; an :class:`Opponent` is returned as is.
    Unknown names raise :class:`ValueError` listing the allowed ones.
    """
    if isinstance(spec, Opponent):
        if spec.team != team:
            raise ValueError(f"opponent {spec!r} plays team {spec.team}, not team {team}")
        return spec
    if isinstance(spec, str):
        if "," not in spec:
            name, _ = _parse_token(spec)
            return OPPONENTS[name](cfg, team, parallel=parallel)
        spec = [s for s in spec.split(",") if s.strip()]
    if isinstance(spec, (list, tuple)):
        names: list[str | Opponent] = []
        wts: list[float | None] = []
        for s in spec:
            if isinstance(s, Opponent):
                names.append(s)
                wts.append(None)
            elif isinstance(s, str):
                name, w = _parse_token(s)
                names.append(name)
                wts.append(w)
            else:
                raise TypeError(f"opponent list entry {s!r} is not a name or an Opponent")
        if weights is None and any(w is not None for w in wts):
            weights = [1.0 if w is None else w for w in wts]
        return SamplerOpponent(cfg, team, names, weights=weights, parallel=parallel)
    raise TypeError(f"opponent spec {spec!r} is not allowed; expected a name, a list of names or an Opponent")
