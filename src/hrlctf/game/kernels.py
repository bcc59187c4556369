"""Numba kernels: simultaneous moves, combat (thesis eq. 3.1), capture, game end, rewards, reset.

Each ``_*_game`` function works on game ``i`` of the batched arrays and allocates nothing (scratch
rows are passed in); the drivers at the bottom loop over games serially or with ``prange``.

Rules implemented here (documented in docs/rules.md):

* Moves are simultaneous. A unit with speed ``s`` moves up to ``s`` single-cell sub-steps in its
  chosen direction; all units resolve sub-step ``k`` together. A move into the map edge (or, for
  ground units, an obstacle) fails. Several units of one layer (ground / air) claiming one cell:
  under ``move_conflict="stay"`` all of them stay; under ``"random"`` one seeded-random claimant
  wins. A unit may enter a cell that is being vacated in the same sub-step, but two units never
  swap through each other (nor rotate in a cycle): they stay. A unit whose move fails stops for
  the rest of the step, and so does a ground unit entering the enemy flag (a fast unit cannot run
  past the flag). Ground units and UAVs never block each other.
* Combat, once after all moves, over alive ground units, on the pre-combat positions and
  survivors: for unit ``j``, ``F`` sums the strengths of friendly ground units ``i != j`` and ``E``
  those of enemy ground units with ``dist(i, j) < attack_range[i]`` (a unit's strength includes its
  team's strength bias). If ``E = 0`` (no enemy strength in range) ``j`` survives; otherwise ``j``'s
  own strength bias ``own_bias[j]`` is added to ``F`` (so a stronger team's lone unit survives
  better, as in gym-cap; the engine passes zeros under ``GameConfig.own_bias = False``),
  then the territory bias is added to ``F`` when ``j`` stands on its own territory or its own flag,
  else to ``E``; ``j`` survives with probability ``F / (F + E)`` (0 when ``F <= 0``).
* Capture: an alive enemy ground unit on a team's flag after combat. One capture wins; two at once
  is a draw. Otherwise, with ``end_on_elimination``, a team that started with ground units and has
  none alive loses (both at once: draw). Reaching ``max_steps`` truncates the game as a draw.
* Decision phases (``decisions`` > 1): a step driver call can be one phase of a step, in which only the units
  of ``movers`` move; combat, capture and the end check run in every phase, the clock and the step limit only
  in the last (or when the game ends). ``Engine.step`` chains the phases.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .jit import serial_and_parallel
from .rng import randint, uniform

DR = np.array([0, -1, 0, 1, 0], dtype=np.int64)
DC = np.array([0, 0, 1, 0, -1], dtype=np.int64)

# reward weight vector layout
W_CAPTURE, W_FLAG_LOST, W_KILL, W_DEATH, W_STEP, W_TEAM, W_INDIV = range(7)

_PENDING, _IDLE, _MOVED, _FAILED = 1, 0, 2, 3


@njit(cache=True, inline="always", error_model="numpy")
def _move_game(i, obstacles, flags, pos, alive, team, is_air, speed, period, t, actions, movers, conflict_random,
               rng, status, tk, pk, stopped):
    # Cells are compared by one integer key per layer: r * w + c, plus h * w for UAVs; -1 = dead.
    # pk holds each unit's current key, tk its target key in this sub-step.
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    hw = h * w
    nu = pos.shape[1]
    maxs = 0
    for u in range(nu):
        st = ((not alive[i, u]) or actions[i, u] == 0 or not movers[u]
              or (period[i, u] > 1 and t[i] % period[i, u] != 0))
        stopped[i, u] = st
        if not st and speed[i, u] > maxs:
            maxs = speed[i, u]
        if alive[i, u]:
            pk[i, u] = pos[i, u, 0] * w + pos[i, u, 1] + (hw if is_air[u] else 0)
        else:
            pk[i, u] = -1
    for sub in range(maxs):
        n_pending = 0
        for u in range(nu):
            status[i, u] = _IDLE
            if stopped[i, u] or speed[i, u] <= sub:
                continue
            a = actions[i, u]
            r = pos[i, u, 0] + DR[a]
            c = pos[i, u, 1] + DC[a]
            if r < 0 or r >= h or c < 0 or c >= w or ((not is_air[u]) and obstacles[i, r, c] != 0):
                stopped[i, u] = True
                continue
            tk[i, u] = r * w + c + (hw if is_air[u] else 0)
            status[i, u] = _PENDING
            n_pending += 1
        if n_pending == 0:
            break
        # contested target cells: all claimants stay, or one seeded-random claimant wins
        if n_pending > 1:
            for u in range(nu):
                if status[i, u] != _PENDING:
                    continue
                key = tk[i, u]
                n = 1
                for v in range(u + 1, nu):
                    if status[i, v] == _PENDING and tk[i, v] == key:
                        n += 1
                if n == 1:
                    continue
                win = randint(rng, i, n) if conflict_random else -1
                k = 0
                for v in range(u, nu):
                    if status[i, v] == _PENDING and tk[i, v] == key:
                        if k != win:
                            status[i, v] = _FAILED
                            n_pending -= 1
                        else:
                            status[i, v] = 4  # winner: decided, still pending the vacate check
                        k += 1
            for u in range(nu):
                if status[i, u] == 4:
                    status[i, u] = _PENDING
        # vacate loop: move into free cells, fail on blocked ones, wait on pending occupants
        changed = True
        while changed and n_pending > 0:
            changed = False
            for u in range(nu):
                if status[i, u] != _PENDING:
                    continue
                key = tk[i, u]
                occ = -1
                for v in range(nu):
                    if pk[i, v] == key:
                        occ = v
                        break
                if occ < 0:
                    a = actions[i, u]
                    pos[i, u, 0] += DR[a]
                    pos[i, u, 1] += DC[a]
                    pk[i, u] = key
                    status[i, u] = _MOVED
                    changed = True
                    n_pending -= 1
                    et = 1 - team[u]
                    if not is_air[u] and pos[i, u, 0] == flags[i, et, 0] and pos[i, u, 1] == flags[i, et, 1]:
                        stopped[i, u] = True  # a run ends on reaching the enemy flag
                elif status[i, occ] != _PENDING:
                    status[i, u] = _FAILED
                    changed = True
                    n_pending -= 1
        for u in range(nu):
            if status[i, u] == _PENDING or status[i, u] == _FAILED:
                stopped[i, u] = True


@njit(cache=True, inline="always", error_model="numpy")
def _combat_game(i, territory, flags, pos, alive, team, is_air, strength, arange, bias, rng, died, killers,
                 own_bias):
    """Eq. 3.1 for game ``i``: fills ``died[i]`` and ``killers[i]`` and clears ``alive`` of the dead.
    ``own_bias[i, j]`` is the strength bias unit ``j`` counts for itself in ``F``."""
    nu = pos.shape[1]
    for j in range(nu):
        died[i, j] = False
        killers[i, j] = np.uint64(0)
    for j in range(nu):
        if is_air[j] or not alive[i, j]:
            continue
        f = 0.0
        e = 0.0
        mask = np.uint64(0)
        rj = pos[i, j, 0]
        cj = pos[i, j, 1]
        for k in range(nu):
            if k == j or is_air[k] or not alive[i, k]:
                continue
            dr = float(pos[i, k, 0] - rj)
            dc = float(pos[i, k, 1] - cj)
            rr = arange[i, k]
            if dr * dr + dc * dc < rr * rr:
                if team[k] == team[j]:
                    f += strength[i, k]
                elif strength[i, k] > 0.0:
                    e += strength[i, k]
                    mask |= np.uint64(1) << np.uint64(k)
        if e <= 0.0:  # no enemy strength in range: j survives
            continue
        f += own_bias[i, j]
        own = team[j]
        home = territory[i, rj, cj] == own or (rj == flags[i, own, 0] and cj == flags[i, own, 1])
        if home:
            f += bias
        else:
            e += bias
        tot = f + e
        p = f / tot if tot > 0.0 else 0.0
        if uniform(rng, i) >= p:
            died[i, j] = True
            killers[i, j] = mask
    n_dead = 0
    for j in range(nu):
        if died[i, j]:
            alive[i, j] = False
            n_dead += 1
    return n_dead


@njit(cache=True, inline="always", error_model="numpy")
def _capture_game(i, flags, pos, alive, team, is_air, captured_by):
    nu = pos.shape[1]
    for t in range(2):
        captured_by[i, t] = -1
        fr = flags[i, t, 0]
        fc = flags[i, t, 1]
        for k in range(nu):
            if alive[i, k] and not is_air[k] and team[k] != t and pos[i, k, 0] == fr and pos[i, k, 1] == fc:
                captured_by[i, t] = k
                break


@njit(cache=True, inline="always", error_model="numpy")
def _end_game(i, alive, team, is_air, n_ground_blue, n_ground_red, captured_by, end_on_elim, max_steps,
              t, done, winner, reason, terminated, truncated, n_dead, clock):
    # clock: this call ends the game step (the clock advances, the step limit is checked); otherwise (an earlier
    # decision phase of the step) the clock advances only if the game ended
    cap_blue = captured_by[i, 1] >= 0  # blue took red's flag
    cap_red = captured_by[i, 0] >= 0
    term = False
    if cap_blue or cap_red:
        term = True
        reason[i] = 1
        if cap_blue and cap_red:
            winner[i] = 2
        elif cap_blue:
            winner[i] = 0
        else:
            winner[i] = 1
    elif end_on_elim and n_dead > 0:  # elimination can only happen in a step with deaths
        nb = 0
        nr = 0
        for k in range(alive.shape[1]):
            if alive[i, k] and not is_air[k]:
                if team[k] == 0:
                    nb += 1
                else:
                    nr += 1
        blue_out = n_ground_blue > 0 and nb == 0
        red_out = n_ground_red > 0 and nr == 0
        if blue_out or red_out:
            term = True
            reason[i] = 2
            if blue_out and red_out:
                winner[i] = 2
            elif red_out:
                winner[i] = 0
            else:
                winner[i] = 1
    if clock or term:
        t[i] += 1
    trunc = clock and (not term) and t[i] >= max_steps
    if trunc:
        winner[i] = 2
        reason[i] = 3
    terminated[i] = term
    truncated[i] = trunc
    done[i] = term or trunc


@njit(cache=True, inline="always", error_model="numpy")
def _reward_game(i, team, is_air, died, killers, captured_by, weights, team_reward, agent_reward, n_dead):
    nu = team.shape[0]
    if n_dead == 0 and captured_by[i, 0] < 0 and captured_by[i, 1] < 0:  # fast path: only the step reward
        r = weights[W_STEP]
        team_reward[i, 0] = r
        team_reward[i, 1] = r
        for k in range(nu):
            agent_reward[i, k] = weights[W_TEAM] * r
        return
    for tt in range(2):
        r = weights[W_STEP]
        if captured_by[i, 1 - tt] >= 0:
            r += weights[W_CAPTURE]
        if captured_by[i, tt] >= 0:
            r += weights[W_FLAG_LOST]
        for k in range(nu):
            if died[i, k]:
                if team[k] == tt:
                    r += weights[W_DEATH]
                else:
                    r += weights[W_KILL]
        team_reward[i, tt] = r
    wt = weights[W_TEAM]
    wi = weights[W_INDIV]
    for k in range(nu):
        agent_reward[i, k] = wt * team_reward[i, team[k]]
    if wi != 0.0:
        for tt in range(2):
            cap = captured_by[i, tt]
            if cap >= 0:
                agent_reward[i, cap] += wi * weights[W_CAPTURE]
        for k in range(nu):
            if died[i, k]:
                agent_reward[i, k] += wi * weights[W_DEATH]
                m = killers[i, k]
                n = 0
                for q in range(nu):
                    if (m >> np.uint64(q)) & np.uint64(1):
                        n += 1
                for q in range(nu):
                    if (m >> np.uint64(q)) & np.uint64(1):
                        agent_reward[i, q] += wi * weights[W_KILL] / n


@njit(cache=True, inline="always", error_model="numpy")
def _clear_game(i, died, killers, agent_reward, team_reward, captured_by, terminated, truncated):
    for k in range(died.shape[1]):
        died[i, k] = False
        killers[i, k] = np.uint64(0)
        agent_reward[i, k] = 0.0
    team_reward[i, 0] = 0.0
    team_reward[i, 1] = 0.0
    captured_by[i, 0] = -1
    captured_by[i, 1] = -1
    terminated[i] = False
    truncated[i] = False


# The per-game steps are inlined into the loop below (numba cannot inline a function that itself inlines others,
# and an out-of-line per-game call with ~36 array arguments costs ~30 % of a step).
def _step_games(obstacles, territory, flags, pos, alive, team, is_air, speed, period, strength, arange,
                t, done, winner, reason, rng, actions, bias, max_steps, end_on_elim, conflict_random,
                n_ground_blue, n_ground_red, weights, status, tk, pk, stopped,
                team_reward, agent_reward, died, killers, captured_by, terminated, truncated, own_bias, movers,
                clock):
    """One step of every game (:data:`step_serial`: one game after the other; :data:`step_parallel`: games
    spread over numba's threads), or one decision phase of it: only the units of ``movers`` (U,) move, and
    ``clock`` says whether the phase ends the step (see ``_end_game``). Finished games get zero rewards."""
    for i in prange(pos.shape[0]):
        if done[i]:
            _clear_game(i, died, killers, agent_reward, team_reward, captured_by, terminated, truncated)
            continue
        _move_game(i, obstacles, flags, pos, alive, team, is_air, speed, period, t, actions, movers,
                   conflict_random, rng, status, tk, pk, stopped)
        n_dead = _combat_game(i, territory, flags, pos, alive, team, is_air, strength, arange, bias, rng, died, killers,
                              own_bias)
        _capture_game(i, flags, pos, alive, team, is_air, captured_by)
        _end_game(i, alive, team, is_air, n_ground_blue, n_ground_red, captured_by, end_on_elim, max_steps,
                  t, done, winner, reason, terminated, truncated, n_dead, clock)
        _reward_game(i, team, is_air, died, killers, captured_by, weights, team_reward, agent_reward, n_dead)


step_serial, step_parallel = serial_and_parallel(_step_games, name="step", error_model="numpy")


@njit(cache=True, error_model="numpy")
def interact_serial(territory, flags, pos, alive, team, is_air, strength, arange, bias, rng,
                    died, killers, captured_by, own_bias):
    """Combat and capture only (no moves, no clock), for states localised from outside."""
    for i in range(pos.shape[0]):
        _combat_game(i, territory, flags, pos, alive, team, is_air, strength, arange, bias, rng, died, killers,
                     own_bias)
        _capture_game(i, flags, pos, alive, team, is_air, captured_by)


@njit(cache=True, error_model="numpy")
def _reset_game(i, m, bank_obst, bank_terr, bank_flags, spawn_cells, spawn_count, obstacles, territory,
                flags, map_id, pos, alive, team, is_air, t, done, winner, reason, rng, episode, scratch):
    if m < 0:
        m = randint(rng, i, bank_obst.shape[0])
    map_id[i] = m
    h = bank_obst.shape[1]
    w = bank_obst.shape[2]
    for r in range(h):
        for c in range(w):
            obstacles[i, r, c] = bank_obst[m, r, c]
            territory[i, r, c] = bank_terr[m, r, c]
    for tt in range(2):
        flags[i, tt, 0] = bank_flags[m, tt, 0]
        flags[i, tt, 1] = bank_flags[m, tt, 1]
    nu = pos.shape[1]
    for tt in range(2):
        for layer in range(2):
            k_cells = spawn_count[m, tt]
            for q in range(k_cells):
                scratch[i, q] = spawn_cells[m, tt, q]
            j = 0
            for u in range(nu):
                if team[u] != tt or int(is_air[u]) != layer:
                    continue
                q = j + randint(rng, i, k_cells - j)
                cell = scratch[i, q]
                scratch[i, q] = scratch[i, j]
                scratch[i, j] = cell
                pos[i, u, 0] = cell // w
                pos[i, u, 1] = cell % w
                alive[i, u] = True
                j += 1
    t[i] = 0
    done[i] = False
    winner[i] = -1
    reason[i] = 0
    episode[i] += 1


@njit(cache=True, error_model="numpy")
def reset_games(mask, map_ids, bank_obst, bank_terr, bank_flags, spawn_cells, spawn_count, obstacles,
                territory, flags, map_id, pos, alive, team, is_air, t, done, winner, reason, rng, episode,
                scratch):
    """Start a new episode in every game ``i`` with ``mask[i]``; ``map_ids[i] < 0`` draws a map."""
    for i in range(pos.shape[0]):
        if mask[i]:
            _reset_game(i, map_ids[i], bank_obst, bank_terr, bank_flags, spawn_cells, spawn_count,
                        obstacles, territory, flags, map_id, pos, alive, team, is_air, t, done, winner,
                        reason, rng, episode, scratch)
