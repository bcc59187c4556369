"""Heuristic opponents: valid actions on any state, behaviour, determinism, batch invariance, sampler."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrlctf.envs.opponents import (
    OPPONENTS,
    AStarOpponent,
    DefendOpponent,
    DefendThenRaidOpponent,
    Opponent,
    RaidOpponent,
    SamplerOpponent,
    WatchThenRaidOpponent,
    first_ties_allowed,
    make_opponent,
    sitter_teams,
)
from hrlctf.game.config import GameConfig, MapConfig, ObsConfig, TeamConfig, preset
from hrlctf.game.engine import Engine
from hrlctf.game.maps import parse_map
from hrlctf.game.observe import team_visibility
from hrlctf.game.paths import bfs_run_distances, distance_field
from hrlctf.game.state import GameState

from ..conftest import place

NAMES = list(OPPONENTS)
MIXED = "random,stay,patrol,astar,defend,roomba"

CONFIGS = {
    "thesis": preset("thesis").replace(map=MapConfig(bank_size=16)),
    "scouts": preset("scouts").replace(map=MapConfig(bank_size=16)),
    "tiny": preset("tiny"),
    "odd": GameConfig(
        map=MapConfig(height=9, width=15, bank_size=8, symmetry="mirror"),
        blue=TeamConfig(n_ground=3, n_air=1),
        red=TeamConfig(n_ground=2, n_air=2),
        obs=ObsConfig(full=False),
    ),
}

# A serpentine corridor: greedy best-first fails here, the shortest path is 38 steps from (0, 0).
CORRIDOR = """
symmetry: rotate
..#....#....
..#.#..#.#..
..#.#..#.#..
B.#.#..#.#.R
..#.#..#.#..
..#.#..#.#..
....#....#..
"""


@functools.cache
def engine(name: str) -> Engine:
    """One engine per named config (map banks are generated once per session)."""
    return Engine(CONFIGS[name])


def tol(p: float, n: int, z: float = 4.5) -> float:
    """Binomial tolerance for a frequency of ``n`` trials with probability ``p``."""
    return z * math.sqrt(max(p * (1 - p), 1e-12) / n) + 1.0 / n


def play(
    eng: Engine, blue: Opponent, red: Opponent, n: int, seed: int, steps: int | None = None, check=None
) -> GameState:
    """Play ``n`` games (seeded ``seed + i``) until all are done (or ``steps``), without autoreset."""
    s = eng.new_state(n, seeds=seed)
    blue.seed(seed + np.arange(n))
    red.seed(seed + 10_000 + np.arange(n))
    blue.reset(s)
    red.reset(s)
    bu, ru = s.layout.team_units(0), s.layout.team_units(1)
    acts = np.zeros((n, s.layout.n_units), np.int8)
    for _ in range(steps or eng.cfg.max_steps):
        acts[:, bu] = blue.act(s)
        acts[:, ru] = red.act(s)
        eng.step(s, acts)
        if check is not None:
            check(s)
        if s.done.all():
            break
    return s


def rollout(eng: Engine, name: str, seeds: np.ndarray, steps: int, team: int = 1, **kw) -> np.ndarray:
    """Actions (steps, N, units) of opponent ``name`` for ``team`` against a seeded random team, with
    autoreset; games seeded by ``seeds``."""
    n = len(seeds)
    s = eng.new_state(n, seeds=seeds)
    me = make_opponent(name, eng.cfg, team, **kw)
    other = make_opponent("random", eng.cfg, 1 - team)
    me.seed(seeds)
    other.seed(seeds + 77)
    me.reset(s)
    other.reset(s)
    mine, theirs = s.layout.team_units(team), s.layout.team_units(1 - team)
    acts = np.zeros((n, s.layout.n_units), np.int8)
    out = []
    for _ in range(steps):
        a = me.act(s)
        out.append(a)
        acts[:, mine] = a
        acts[:, theirs] = other.act(s)
        res = eng.step(s, acts)
        done = res.terminated | res.truncated
        if done.any():
            eng.reset(s, done)
            me.reset(s, done)
            other.reset(s, done)
    return np.stack(out)


# ----------------------------------------------------------------------------------- validity


def _perturb(
    s: GameState,
    rng: np.random.Generator,
    chaos: bool,
    dead_p: float,
    walled: bool,
    boxed: bool,
    on_flags: bool,
    done_p: float,
    fast: bool = False,
) -> None:
    n, u = s.alive.shape
    if fast:
        s.speed[:] = rng.integers(1, 4, s.speed.shape)
    h, w = s.shape
    for i in range(n):
        free = np.flatnonzero(s.obstacles[i].ravel() == 0)
        if chaos:
            s.pos[i, :, 0] = rng.integers(0, h, u)
            s.pos[i, :, 1] = rng.integers(0, w, u)
        else:
            cells = rng.choice(free, size=min(u, free.size), replace=False)
            for k in range(u):
                if s.layout.is_air[k]:
                    s.pos[i, k] = (rng.integers(h), rng.integers(w))
                else:
                    c = cells[k % cells.size]
                    s.pos[i, k] = (c // w, c % w)
        if on_flags:
            for k in rng.choice(u, size=min(2, u), replace=False):
                s.pos[i, k] = s.flags[i, rng.integers(2)]
        s.alive[i] = rng.random(u) >= dead_p
        if boxed:
            r, c = s.pos[i, rng.integers(u)]
            for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
                if 0 <= r + dr < h and 0 <= c + dc < w:
                    s.obstacles[i, r + dr, c + dc] = 1
        if walled and rng.random() < 0.5:
            s.obstacles[i] = 1
    s.done[:] = rng.random(n) < done_p


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cfg_name=st.sampled_from(sorted(CONFIGS)),
    name=st.sampled_from([*NAMES, MIXED]),
    team=st.integers(0, 1),
    n=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
    chaos=st.booleans(),
    dead_p=st.sampled_from([0.0, 0.3, 1.0]),
    walled=st.booleans(),
    boxed=st.booleans(),
    on_flags=st.booleans(),
    done_p=st.sampled_from([0.0, 0.5]),
    fast=st.booleans(),
)
def test_actions_are_valid_on_any_state(
    cfg_name, name, team, n, seed, chaos, dead_p, walled, boxed, on_flags, done_p, fast
):
    eng = engine(cfg_name)
    s = eng.new_state(n, seeds=seed)
    _perturb(s, np.random.default_rng(seed), chaos, dead_p, walled, boxed, on_flags, done_p, fast)
    opp = make_opponent(name, eng.cfg, team)
    units = s.layout.team_units(team)
    for step in range(3):
        a = opp.act(s)
        assert a.shape == (n, units.size) and a.dtype == np.int8
        assert a.min(initial=0) >= 0 and a.max(initial=0) <= 4
        assert (a[s.done] == 0).all()
        assert (a[~s.alive[:, units]] == 0).all()
        if step == 0:
            opp.reset(s, np.arange(n) % 2 == 0)
        if not chaos and not walled and not boxed:
            full = np.zeros((n, s.layout.n_units), np.int8)
            full[:, units] = a
            eng.step(s, full)


def test_edge_states_units_on_flags_no_enemies_everything_walled():
    eng = engine("thesis")
    for name in [*NAMES, MIXED]:
        s = eng.new_state(4, seeds=3)
        blue, red = s.layout.team_units(0), s.layout.team_units(1)
        s.pos[0, blue[0]] = s.flags[0, 1]  # blue on red's flag, red on blue's flag
        s.pos[0, red[0]] = s.flags[0, 0]
        s.alive[1, red] = False  # no enemies at all
        s.obstacles[2] = 1  # everything walled
        s.alive[3] = False  # nobody alive
        for team in (0, 1):
            a = make_opponent(name, eng.cfg, team).act(s)
            assert a.shape == (4, 4) and a.min() >= 0 and a.max() <= 4
            assert (a[3] == 0).all()


def test_enemies_out_of_sight_are_ignored_under_partial_observability():
    eng = engine("scouts")
    s = eng.new_state(16, seeds=11)
    rng = np.random.default_rng(0)
    _perturb(s, rng, chaos=False, dead_p=0.0, walled=False, boxed=False, on_flags=False, done_p=0.0)
    for team in (0, 1):
        vis = team_visibility(s, team, False)
        hidden = s.copy()
        enemies = s.layout.team_units(1 - team)
        ii, kk = np.meshgrid(np.arange(16), enemies, indexing="ij")
        seen = vis[ii, s.pos[ii, kk, 0], s.pos[ii, kk, 1]] == 1
        hidden.alive[ii[~seen], kk[~seen]] = False
        assert (~seen).any()
        for name in NAMES:
            a = make_opponent(name, eng.cfg, team)
            b = make_opponent(name, eng.cfg, team)
            np.testing.assert_array_equal(a.act(s), b.act(hidden), err_msg=name)


# ----------------------------------------------------------------------------------- astar


def corridor(n_blue: int = 1, n_games: int = 1, seed: int = 0) -> tuple[Engine, GameState]:
    bank = parse_map(CORRIDOR, "corridor")
    h, w = bank.obstacles.shape[1:]
    cfg = GameConfig(
        map=MapConfig(height=h, width=w, bank_size=1),
        blue=TeamConfig(n_ground=n_blue),
        red=TeamConfig(n_ground=1),
        max_steps=100,
    )
    eng = Engine(cfg, bank)
    return eng, eng.new_state(n_games, seeds=seed)


def test_astar_walks_the_shortest_path_through_a_corridor():
    eng, s = corridor(n_games=16)
    place(s, [(0, 0), (6, 11)])  # the red unit sits far off the path
    dist = distance_field(s.obstacles[0] == 0, tuple(s.flags[0, 1]))
    assert dist[0, 0] == 38
    blue, red = AStarOpponent(eng.cfg, 0), make_opponent("stay", eng.cfg, 1)
    blue.seed(np.arange(16))  # different tie-breaks per game
    acts = np.zeros((16, 2), np.int8)
    for _ in range(100):
        before = s.pos[:, 0].copy()
        acts[:, 0] = blue.act(s)[:, 0]
        acts[:, 1] = red.act(s)[:, 0]
        eng.step(s, acts)
        # every step lowers the distance by exactly one
        assert (dist[s.pos[:, 0, 0], s.pos[:, 0, 1]] == dist[before[:, 0], before[:, 1]] - 1).all()
        if s.done.all():
            break
    assert (s.winner == 0).all() and (s.reason == 1).all() and (s.t == 38).all()


def run_distance(free: np.ndarray, target: tuple[int, int], sp: int) -> np.ndarray:
    """Fewest actions to land on ``target`` for a unit that runs ``sp`` cells (stopping before
    blocked cells, and on entering the target: the engine stops runs on the enemy flag), by forward
    simulation from every cell (independent of the kernel)."""
    h, w = free.shape

    def land(r: int, c: int, dr: int, dc: int) -> tuple[int, int]:
        for _ in range(sp):
            if not (0 <= r + dr < h and 0 <= c + dc < w and free[r + dr, c + dc]):
                break
            r, c = r + dr, c + dc
            if (r, c) == tuple(target):
                break
        return r, c

    succ = {
        (r, c): {land(r, c, dr, dc) for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1))}
        for r in range(h)
        for c in range(w)
        if free[r, c]
    }
    dist = np.full((h, w), -1)
    dist[target] = 0
    changed = True
    while changed:  # Bellman-Ford on the successor graph (small maps only)
        changed = False
        for cell, nxt in succ.items():
            best = min((dist[x] for x in nxt if dist[x] >= 0), default=-1)
            if best >= 0 and (dist[cell] < 0 or best + 1 < dist[cell]):
                dist[cell] = best + 1
                changed = True
    return dist


def test_run_field_matches_forward_simulation():
    eng = engine("thesis")
    s = eng.new_state(3, seeds=4)
    for i in range(3):
        for sp in (1, 2, 3):
            free = (s.obstacles[i] == 0).astype(np.uint8)
            got = np.zeros(free.shape, np.int32)
            fr, fc = int(s.flags[i, 0, 0]), int(s.flags[i, 0, 1])
            bfs_run_distances(free, fr, fc, sp, got, np.zeros(free.size, np.int32))
            np.testing.assert_array_equal(got, run_distance(free == 1, tuple(s.flags[i, 0]), sp))


def test_fast_astar_plans_on_the_runs_it_can_make():
    """A unit that moves 3 cells per action lands on the flag in the fewest actions."""
    eng, s = corridor(n_games=8)
    s.speed[:, 0] = speed = 3
    need = run_distance(s.obstacles[0] == 0, tuple(s.flags[0, 1]), speed)
    start = (0, 0)
    assert need[start] == 13  # vs 38 single steps
    place(s, [start, (6, 11)])
    blue, red = AStarOpponent(eng.cfg, 0), make_opponent("stay", eng.cfg, 1)
    blue.seed(np.arange(8))
    acts = np.zeros((8, 2), np.int8)
    while not s.done.all():
        acts[:, :1] = blue.act(s)
        acts[:, 1:] = red.act(s)
        eng.step(s, acts)
    assert (s.winner == 0).all() and (s.reason == 1).all() and (s.t == need[start]).all()


def test_astar_follows_a_teammate_down_a_one_wide_corridor():
    """Units blocking every path: the follower falls back to the static field and keeps pace."""
    eng, s = corridor(n_blue=2)
    place(s, [(5, 3), (6, 3), (6, 11)])
    blue, red = AStarOpponent(eng.cfg, 0), make_opponent("stay", eng.cfg, 1)
    acts = np.zeros((1, 3), np.int8)
    while not s.done[0]:
        before = s.pos[0, 1].copy()
        acts[:, :2] = blue.act(s)
        acts[:, 2:] = red.act(s)
        eng.step(s, acts)
        if not s.done[0]:
            assert not np.array_equal(before, s.pos[0, 1]), "the follower got stuck"
    assert s.winner[0] == 0 and s.t[0] == 28


def test_astar_captures_against_stay_on_the_thesis_preset():
    eng = engine("thesis")
    for team in (0, 1):
        opp = [make_opponent("stay", eng.cfg, 0), make_opponent("stay", eng.cfg, 1)]
        opp[team] = make_opponent("astar", eng.cfg, team)
        s = play(eng, opp[0], opp[1], 96, seed=100 + team)
        captures = ((s.winner == team) & (s.reason == 1)).mean()
        assert captures > 0.6, captures


def test_fast_astar_still_captures_against_stay():
    """The "faster enemy" knob: speed-2 astar must not be weaker than speed-1 astar."""
    eng = engine("thesis")
    s = eng.new_state(96, seeds=200)
    s.speed[:, s.layout.team_units(1)] = 2
    red, blue = make_opponent("astar", eng.cfg, 1), make_opponent("stay", eng.cfg, 0)
    acts = np.zeros((96, 8), np.int8)
    while not s.done.all():
        acts[:, :4] = blue.act(s)
        acts[:, 4:] = red.act(s)
        eng.step(s, acts)
    assert ((s.winner == 1) & (s.reason == 1)).mean() > 0.6
    assert (s.reason == 3).mean() < 0.05  # no stalling until the time limit


def test_astar_beats_random_clearly_as_the_attacker():
    eng = engine("thesis")
    s = play(eng, make_opponent("astar", eng.cfg, 0), make_opponent("random", eng.cfg, 1), 128, seed=5)
    wins, losses = int((s.winner == 0).sum()), int((s.winner == 1).sum())
    assert wins > 0.6 * 128 and wins >= 2 * losses, (wins, losses)


def test_defend_holds_against_astar():
    eng = engine("thesis")
    s = play(eng, make_opponent("defend", eng.cfg, 0), make_opponent("astar", eng.cfg, 1), 96, seed=9)
    wins, losses = int((s.winner == 0).sum()), int((s.winner == 1).sum())
    assert wins > 2 * losses, (wins, losses)



def test_defend_astar_holds_then_attacks_and_beats_each_pool_opponent():
    """It stays home for its first 20 steps and while an intruder is inside, attacks otherwise, and (the point of
    it) wins clearly against each of random, patrol and A*, where A* loses to A* and defend never wins."""
    eng = engine("thesis")
    for team in (0, 1):
        me = make_opponent("defend-astar", eng.cfg, team)
        units = eng.new_state(1, seeds=0).layout.team_units(team)
        entered = []

        def check(s: GameState, team=team, units=units, me=me, entered=entered) -> None:
            ii, kk = np.nonzero(s.alive[:, units])
            terr = s.territory[ii, s.pos[ii, units[kk], 0], s.pos[ii, units[kk], 1]]
            outside = np.zeros(s.n_games, bool)
            outside[ii[terr != team]] = True
            # t counts the steps played; during steps 1..20 (and while holding) the team stays home
            assert not (outside & (s.t <= me.hold_steps) & ~s.done).any(), "it left home while holding"
            entered.append(outside.any())

        opp = [make_opponent("stay", eng.cfg, 0), make_opponent("stay", eng.cfg, 1)]
        opp[team] = me
        play(eng, opp[0], opp[1], 16, seed=60 + team, steps=60, check=check)
        assert any(entered), "it never attacked"
    n = 96
    for enemy in ("random", "patrol", "astar"):
        s = play(eng, make_opponent("defend-astar", eng.cfg, 0), make_opponent(enemy, eng.cfg, 1), n, seed=70)
        wins, losses = int((s.winner == 0).sum()), int((s.winner == 1).sum())
        # measured about 0.77-0.83 over 300 games each; 0.6 is more than 4 standard errors below
        assert wins >= 0.6 * n and wins > 2 * losses, (enemy, wins, losses)


def test_raid_keeps_clear_of_defenders_and_beats_astar_against_random():
    """A raider never ends a step in enemy territory next to a defender standing there, and that is worth its
    detours: against random it wins more than A* does."""
    eng = engine("thesis")
    raid = make_opponent("raid", eng.cfg, 0)
    bu, ru = (eng.new_state(1, seeds=0).layout.team_units(t) for t in (0, 1))
    near = []

    def check(s: GameState) -> None:
        live = ~s.done
        for b in bu:
            for r in ru:
                d = np.abs(s.pos[:, b].astype(int) - s.pos[:, r].astype(int)).max(-1)
                games = np.arange(s.n_games)
                home_r = s.territory[games, s.pos[:, r, 0], s.pos[:, r, 1]] == 1
                away_b = s.territory[games, s.pos[:, b, 0], s.pos[:, b, 1]] == 1
                near.append((live & s.alive[:, b] & s.alive[:, r] & home_r & away_b & (d <= 1)).sum())

    n = 96
    s = play(eng, raid, make_opponent("stay", eng.cfg, 1), 32, seed=80, check=check)
    assert sum(near) == 0, "a raider walked up to a defender"
    # four standing defenders cut every way round in about half of the maps: it waits there (a draw)
    assert (s.winner == 0).mean() > 0.3 and not (s.winner == 1).any()
    wins = {}
    for name in ("raid", "astar"):
        s = play(eng, make_opponent(name, eng.cfg, 0), make_opponent("random", eng.cfg, 1), n, seed=81)
        wins[name] = int((s.winner == 0).sum())
    # measured 0.95 vs 0.83 over 300 games each
    assert wins["raid"] >= 0.85 * n and wins["raid"] > wins["astar"], wins


def _random_play(eng: Engine, s: GameState, steps: int):
    """Yield ``s`` before each of ``steps`` steps in which both teams play ``random`` (positions to check a rule
    on), then once after the last."""
    walk = [make_opponent("random", eng.cfg, t) for t in (0, 1)]
    units = [s.layout.team_units(t) for t in (0, 1)]
    acts = np.zeros((s.n_games, s.layout.n_units), np.int8)
    for p in walk:
        p.seed(np.arange(s.n_games))
        p.reset(s)
    for _ in range(steps):
        yield s
        for t, p in enumerate(walk):
            acts[:, units[t]] = p.act(s)
        eng.step(s, acts)
    yield s


def test_raid_cut_off_keeps_away_from_the_defenders():
    """With margins that block every cell but the enemy flag, every raider not next to that flag is cut off;
    each then takes the move (stay included) whose landing cell is farthest (Chebyshev, up to 3) from the red
    units standing in red territory, own territory then staying first on ties: checked against a brute force
    over positions scattered by random play."""
    eng = engine("thesis")
    n = 24
    s = eng.new_state(n, seeds=310)
    bu, ru = s.layout.team_units(0), s.layout.team_units(1)
    raid = RaidOpponent(eng.cfg, 0, margin=40, home_margin=40)
    raid.seed(np.arange(n))
    raid.reset(s)
    checked = 0
    dr, dc = (0, -1, 0, 1, 0), (0, 0, 1, 0, -1)
    h, w = s.shape
    for _ in _random_play(eng, s, 12):
        got = raid.act(s)
        for i in np.flatnonzero(~s.done):
            fr, fc = (int(x) for x in s.flags[i, 1])
            guards = [tuple(int(x) for x in s.pos[i, r]) for r in ru
                      if s.alive[i, r] and s.territory[i, s.pos[i, r, 0], s.pos[i, r, 1]] == 1]
            for k, u in enumerate(bu):
                r, c = (int(x) for x in s.pos[i, u])
                if not s.alive[i, u] or abs(r - fr) + abs(c - fc) <= 1:
                    continue
                best, want = -1, 0
                for a in range(5):
                    nr, nc = r + dr[a], c + dc[a]
                    if not (0 <= nr < h and 0 <= nc < w) or s.obstacles[i, nr, nc]:
                        continue
                    near = min([3] + [max(abs(nr - gr), abs(nc - gc)) for gr, gc in guards])
                    score = 4 * near + 2 * (s.territory[i, nr, nc] == 0) + (a == 0)
                    if score > best:
                        best, want = score, a
                assert got[i, k] == want, (i, k, (r, c), guards)
                checked += 1
    assert checked > 500


def test_raid_waits_out_of_reach_of_border_guards():
    """Against patrol (guards walking the border band) the raider that keeps 2 cells from them at home too
    loses fewer units than one that walks up to the border (``home_margin = 0``), and still wins."""
    eng = engine("thesis")
    n = 96
    res = {}
    for hm in (2, 0):
        s = play(eng, RaidOpponent(eng.cfg, 0, home_margin=hm), make_opponent("patrol", eng.cfg, 1), n, seed=83)
        res[hm] = (int((s.winner == 0).sum()), int((~s.alive[:, s.layout.team_units(0)]).sum()))
    # measured over 600 games (seed 5): 0.89 vs 1.21 units dead per game, wins 0.93 either way; here 87 vs 126
    assert res[2][0] >= 0.85 * n, res
    assert res[2][1] < 0.85 * res[0][1], res
    with pytest.raises(ValueError, match="home_margin"):
        RaidOpponent(eng.cfg, 0, home_margin=-1)


def _play_alone(eng: Engine, me: Opponent, s: GameState, steps: int = 40) -> np.ndarray:
    """Blue played by ``me`` for ``steps`` steps of the games of ``s`` while red stays; blue's units."""
    me.seed(np.arange(s.n_games))
    me.reset(s)
    bu = s.layout.team_units(0)
    acts = np.zeros((s.n_games, s.layout.n_units), np.int8)
    for _ in range(steps):
        acts[:, bu] = me.act(s)
        eng.step(s, acts)
    return bu


@pytest.mark.parametrize("assign", ["index", "nearest"])
def test_defend_nearest_assignment_refills_the_guard_cell_of_the_dead(assign):
    eng = engine("thesis")
    me = DefendOpponent(eng.cfg, 0, assign=assign)
    n = 24
    s = eng.new_state(n, seeds=90)
    s.alive[:, 0] = False  # blue's first ground unit (guard slot 0 by index) is dead from the start
    bu = _play_alone(eng, me, s)
    cell = me._gcells[:, 0]
    h, w = s.shape
    held = np.zeros(n, bool)
    for u in bu[1:]:
        held |= s.alive[:, u] & (s.pos[:, u, 0].astype(int) * w + s.pos[:, u, 1] == cell)
    if assign == "nearest":
        assert held.mean() > 0.9, "the survivors take the first guard cell"
        assert (me.sitter(s) > 0).all(), "slot 0's defender is one of the survivors"
    else:
        assert not held.any(), "by index, the dead unit's cell stays empty"
        assert (me.sitter(s) == -1).all(), "by index, slot 0's defender is the dead first unit"
    with pytest.raises(ValueError, match="assign"):
        DefendOpponent(eng.cfg, 0, assign="closest")


def test_a_sitting_defender_holds_the_flag():
    eng = engine("thesis")
    n = 24
    for name in ("defend", "defend-raid"):
        if name == "defend":
            me = DefendOpponent(eng.cfg, 0, assign="nearest", sit=True)
        else:  # holding for all 40 steps: its defence sits
            me = DefendThenRaidOpponent(eng.cfg, 0, hold_steps=50, sit=True)
        s = eng.new_state(n, seeds=95)
        bu = _play_alone(eng, me, s)
        games = np.arange(n)
        on_flag = (s.pos[:, bu] == s.flags[:, None, 0]).all(-1) & s.alive[:, bu]
        k = me.sitter(s) if name == "defend" else me.defend.sitter(s)
        assert on_flag.sum(1).max() <= 1 and on_flag[games, k].mean() > 0.9, (name, on_flag.sum(1))
    with pytest.raises(ValueError, match="sit"):
        DefendOpponent(eng.cfg, 0, assign="nearest", sit=1)
    with pytest.raises(ValueError, match="nearest"):
        DefendOpponent(eng.cfg, 0, sit=True)


@pytest.mark.parametrize(
    ("name", "seed", "least", "over_losses"),
    [
        # measured 0.91 / 0.84 / 0.80 over 300 games each; 0.6 is 4.8 standard errors below the last
        ("defend-raid", 72, 0.6, 1.5),
        # measured 0.95 / 0.88 / 0.89 over 1200 games each; 0.75 is more than 4 standard errors below the lowest
        ("watch-raid", 73, 0.75, 3.0),
    ],
)
def test_defend_first_raiders_beat_each_pool_opponent(name, seed, least, over_losses):
    eng = engine("thesis")
    n = 96
    for enemy in ("random", "patrol", "astar"):
        s = play(eng, make_opponent(name, eng.cfg, 0), make_opponent(enemy, eng.cfg, 1), n, seed=seed)
        wins, losses = int((s.winner == 0).sum()), int((s.winner == 1).sum())
        assert wins >= least * n and wins > over_losses * losses, (enemy, wins, losses)


def test_watch_raid_holds_only_while_watched_and_its_sitter_holds_the_flag():
    """Against red units standing still, blue stays home through its first 20 steps in the games where one
    stands within 12 (Manhattan) of blue's flag (until that one dies, or from step 6 on stands within 2 of the
    border); elsewhere the others set out at once while the sitter stands on the flag."""
    eng = engine("thesis")
    me = WatchThenRaidOpponent(eng.cfg, 0, watch_radius=12)
    n = 48
    s = eng.new_state(n, seeds=100)
    ru = s.layout.team_units(1)
    d0 = np.abs(s.pos[:, ru].astype(int) - s.flags[:, 0][:, None].astype(int)).sum(-1).min(1)
    watched = d0 <= me.watch_radius
    assert 0 < watched.sum() < n, "the seeds give both kinds of game"
    np.testing.assert_array_equal(me.watched(s), watched)
    bu = _play_alone(eng, me, s, steps=0)
    games = np.arange(n)
    acts = np.zeros((n, s.layout.n_units), np.int8)
    left, sat, live_steps = np.zeros(n, bool), np.zeros(n, int), np.zeros(n, int)
    for step in range(1, me.sit_steps + 1):
        now = me.watched(s)  # red stands still: a watched game turns unwatched only when its watched unit dies
        acts[:, bu] = me.act(s)
        eng.step(s, acts)
        live = ~s.done
        terr = s.territory[games[:, None], s.pos[:, bu, 0], s.pos[:, bu, 1]]
        out = ((terr != 0) & s.alive[:, bu]).any(1) & live
        assert not (out & now & (step <= me.hold_steps)).any(), "it left home while watched"
        if step <= 15:
            left |= out
        on_flag = (s.pos[:, bu] == s.flags[:, None, 0]).all(-1) & s.alive[:, bu]
        if step >= 10:
            sat += on_flag.any(1) & live
            live_steps += live
    # four standing red units cut every way round in some maps (the raider keeps 2 cells from them even at
    # home): there the raiders wait at home (a draw)
    assert left[~watched].mean() > 0.5, "unwatched, the raiders set out within 15 steps"
    ok = ~watched & (live_steps > 0)
    # (in a few maps the nearest unit needs more than 10 steps to reach the flag)
    assert ok.sum() >= 10 and sat[ok].sum() >= 0.95 * live_steps[ok].sum(), "a sitter stands on the flag"
    with pytest.raises(ValueError, match="watch_radius"):
        WatchThenRaidOpponent(eng.cfg, 0, watch_radius=-1)
    with pytest.raises(ValueError, match="sit_steps"):
        WatchThenRaidOpponent(eng.cfg, 0, sit_steps=1.5)


def test_defenders_hold_their_guard_cells_until_chase_after():
    """Against A*'s rush, ``defend`` (sitter, nearest guards) with ``chase_after`` beyond the game keeps every
    living defender within 2 (Chebyshev) of its flag from step 20 on (its guard cells are the flag's neighbours
    on open maps: measured 2 % of unit-steps beyond, on walled-in maps); chasing, 49 % are beyond."""
    eng = engine("thesis")
    n = 64
    frac = {}
    for after in (0, 200):
        me = DefendOpponent(eng.cfg, 0, assign="nearest", sit=True, chase_after=after)
        far = total = 0

        def count(s, me=me):
            nonlocal far, total
            bu = me.units
            d = np.abs(s.pos[:, bu].astype(int) - s.flags[:, None, 0].astype(int)).max(-1)
            ok = s.alive[:, bu] & (~s.done & (s.t >= 20))[:, None]
            far += int(((d > 2) & ok).sum())
            total += int(ok.sum())

        play(eng, me, make_opponent("astar", eng.cfg, 1), n, seed=410, steps=40, check=count)
        frac[after] = far / max(total, 1)
        assert total > 200, (after, total)
    assert frac[200] < 0.06 and frac[0] > 0.3, frac
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="chase_after"):
            DefendOpponent(eng.cfg, 0, chase_after=bad)


def test_watch_raid_guards_holding_the_flag_lose_less_to_the_rush():
    """``watch-raid``'s guards hold their cells through its first ``guard_steps`` (default 30) instead of chasing:
    against A* over 600 games it loses 13 (guard_steps 0: 42, measured; 23 and 75 of 1,200); the gap must exceed
    two standard errors of the difference of the two counts (Poisson; measured 3.9)."""
    eng = engine("thesis")
    assert WatchThenRaidOpponent(eng.cfg, 0).guard_steps == 30
    losses = {}
    for steps in (0, 30):
        me = WatchThenRaidOpponent(eng.cfg, 0, guard_steps=steps)
        assert me.defend.chase_after == steps
        s = play(eng, me, make_opponent("astar", eng.cfg, 1), 600, seed=77)
        losses[steps] = int((s.winner == 1).sum())
    assert losses[0] - losses[30] > 2 * math.sqrt(losses[0] + losses[30]), losses
    with pytest.raises(ValueError, match="guard_steps"):
        WatchThenRaidOpponent(eng.cfg, 0, guard_steps=-1)


@pytest.mark.parametrize("name", ["guard-raid", "watch-raid"])
def test_sitters_name_the_defender_sent_to_the_flag_while_the_team_has_one(name):
    """Against patrol: ``sitters`` marks one unit per game, the defence's sitter, exactly in the steps the team has
    one (``guard-raid`` while it holds; ``watch-raid`` also through its first ``sit_steps``), and that unit does
    what the defence does; the other teams have none."""
    assert sitter_teams() == ["guard-raid", "watch-raid"]
    eng = engine("thesis")
    n = 32
    # (ties broken by action order, so the defence's moves are a function of the state)
    me, red = make_opponent(name, eng.cfg, 0).break_ties("first"), make_opponent("patrol", eng.cfg, 1)
    s = eng.new_state(n, seeds=140)
    me.seed(140 + np.arange(n))
    red.seed(9_140 + np.arange(n))
    me.reset(s)
    red.reset(s)
    bu, ru = s.layout.team_units(0), s.layout.team_units(1)
    twin = DefendOpponent(eng.cfg, 0, assign="nearest", sit=True).break_ties("first")  # the defence alone
    twin.reset(s)
    acts = np.zeros((n, s.layout.n_units), np.int8)
    games = np.arange(n)
    sat = off = 0
    for _ in range(50):
        live = ~s.done
        acts[:, bu] = me.act(s)
        defence = twin.act(s)
        got = me.sitters(s)
        want_on = me.holding(s) if name == "guard-raid" else me.holding(s) | (s.t < me.sit_steps)
        k = me.defend.sitter(s)
        want = np.zeros_like(got)
        want[games[want_on & (k >= 0)], k[want_on & (k >= 0)]] = True
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(me.sitting(s), want_on)
        i, u = np.nonzero(got & live[:, None])
        np.testing.assert_array_equal(acts[i, bu[u]], defence[i, u])  # the sitter moves as the defence does
        sat += i.size
        off += int((live & ~got.any(1)).sum())
        acts[:, ru] = red.act(s)
        eng.step(s, acts)
    assert sat > 200 and off > 200, (sat, off)
    for other in ("astar", "defend", "defend-raid", "raid"):
        assert not OPPONENTS[other].has_sitter


def test_watch_raid_takes_enemies_in_their_border_band_for_guards_from_step_6():
    """``guarding_border`` against a brute force over positions scattered by random play: an enemy in its own
    territory with a cell of blue territory within 2 (Chebyshev) counts as a border guard from step 6 on, and a
    guard alone within the watch radius does not make the team hold."""
    eng = engine("thesis")
    n = 32
    s = eng.new_state(n, seeds=320)
    me = WatchThenRaidOpponent(eng.cfg, 0)
    h, w = s.shape
    seen_guard = seen_other = 0
    for _ in _random_play(eng, s, 10):
        pos, ok = me.seen_enemies(s)
        got = me.guarding_border(s, pos)
        for i in range(n):
            for e in range(pos.shape[1]):
                r, c = pos[i, e]
                near = any(s.territory[i, rr, cc] == 0 for rr in range(max(0, r - 2), min(h, r + 3))
                           for cc in range(max(0, c - 2), min(w, c + 3)))
                want = bool(near and s.territory[i, r, c] == 1 and s.t[i] >= 6)
                assert got[i, e] == want, (i, e, (r, c), int(s.t[i]))
                seen_guard += want
                seen_other += not want
        flag = s.flags[:, 0].astype(int)
        d = np.abs(pos - flag[:, None]).sum(-1)
        np.testing.assert_array_equal(me.watched(s), ((d <= me.watch_radius) & ok & ~got).any(1))
    assert seen_guard > 50 and seen_other > 50, (seen_guard, seen_other)
    for key in ("band", "band_after"):
        with pytest.raises(ValueError, match=key):
            WatchThenRaidOpponent(eng.cfg, 0, **{key: -1})


# ----------------------------------------------------------------------------------- territory


@pytest.mark.parametrize("cfg_name", ["thesis", "scouts"])
@pytest.mark.parametrize("team", [0, 1])
def test_defend_never_leaves_and_patrol_never_enters(cfg_name, team):
    eng = engine(cfg_name)
    for name, enemy in (("defend", "roomba"), ("patrol", "astar"), ("defend", "astar")):
        me = make_opponent(name, eng.cfg, team)
        units = eng.new_state(1, seeds=0).layout.team_units(team)
        moved = []

        def check(s: GameState, name=name, units=units, moved=moved) -> None:
            ii, kk = np.nonzero(s.alive[:, units])
            terr = s.territory[ii, s.pos[ii, units[kk], 0], s.pos[ii, units[kk], 1]]
            if name == "defend":
                assert (terr == team).all(), "a defender left its territory"
            else:
                assert (terr != 1 - team).all(), "a patrol entered enemy territory"
            moved.append(s.pos[:, units].copy())

        opp = [make_opponent(enemy, eng.cfg, 0), make_opponent(enemy, eng.cfg, 1)]
        opp[team] = me
        play(eng, opp[0], opp[1], 32, seed=21 + team, steps=150, check=check)
        assert any(not np.array_equal(a, b) for a, b in zip(moved, moved[1:], strict=False))


def test_patrol_walks_along_the_border_and_defend_gathers_at_the_flag():
    eng = engine("thesis")
    n = 32
    for team in (0, 1):
        opp = [make_opponent("stay", eng.cfg, 0), make_opponent("stay", eng.cfg, 1)]
        opp[team] = make_opponent("patrol", eng.cfg, team)
        s = play(eng, opp[0], opp[1], n, seed=40, steps=40)
        units = s.layout.team_units(team)
        border_col = (s.shape[1] - 1) / 2  # halves: the border lies between the middle columns
        col_gap = np.abs(s.pos[:, units, 1] - border_col)[s.alive[:, units]]
        assert np.median(col_gap) <= 3.0, np.median(col_gap)

        opp[team] = make_opponent("defend", eng.cfg, team)
        s = play(eng, opp[0], opp[1], n, seed=41, steps=40)
        gap = np.abs(s.pos[:, units] - s.flags[:, team][:, None]).max(axis=2)[s.alive[:, units]]
        assert np.mean(gap <= 2) > 0.9, np.mean(gap <= 2)


# ----------------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("name", [*NAMES, MIXED])
def test_same_seeds_same_actions_and_batch_invariance(name):
    eng = engine("scouts" if name in ("astar", "patrol") else "thesis")
    a = rollout(eng, name, np.array([5, 6, 7]), 60)
    b = rollout(eng, name, np.array([5, 6, 7]), 60)
    np.testing.assert_array_equal(a, b)
    c = rollout(eng, name, np.array([9, 7, 1, 2, 3]), 60)
    np.testing.assert_array_equal(a[:, 2], c[:, 1])  # game seeded 7 in slot 2 vs slot 1


@pytest.mark.parametrize("name", ["astar", "defend"])
def test_parallel_kernels_match_serial(name):
    eng = engine("thesis")
    seeds = np.arange(12) + 3
    serial = rollout(eng, name, seeds, 40, parallel=False)
    np.testing.assert_array_equal(serial, rollout(eng, name, seeds, 40, parallel=True))


def test_lazy_seeding_and_batch_size_changes():
    eng = engine("thesis")
    s4, s6 = eng.new_state(4, seeds=0), eng.new_state(6, seeds=0)
    lazy = make_opponent("roomba", eng.cfg, 1)
    seeded = make_opponent("roomba", eng.cfg, 1)
    seeded.seed(np.arange(4))
    np.testing.assert_array_equal(lazy.act(s4), seeded.act(s4))  # never seeded: seeds 0..N-1
    lazy.seed(np.arange(10))  # seeded for another size: reseeded 0..N-1 at the next call
    fresh = make_opponent("roomba", eng.cfg, 1)
    np.testing.assert_array_equal(lazy.act(s6), fresh.act(s6))


# ----------------------------------------------------------------------------------- sampler


def test_sampler_draws_members_uniformly_per_game_and_episode():
    eng = engine("tiny")
    n = 3000
    s = eng.new_state(n, seeds=0)
    opp = make_opponent(["random", "patrol", "astar"], eng.cfg, 1)
    assert isinstance(opp, SamplerOpponent) and opp.names == ("random", "patrol", "astar")
    opp.seed(np.arange(n))
    opp.reset(s)
    counts = np.bincount(opp.current, minlength=3)
    assert np.all(np.abs(counts / n - 1 / 3) <= tol(1 / 3, n)), counts
    assert set(opp.current_names()) == {"random", "patrol", "astar"}
    # a partial reset redraws only the games in the mask
    first = opp.current.copy()
    mask = np.arange(n) < n // 2
    opp.reset(s, mask)
    assert (opp.current[~mask] == first[~mask]).all()
    assert (opp.current[mask] != first[mask]).mean() > 0.5
    # weights, from the string form; the member drawn for a game plays it ("stay" games give zeros)
    opp = make_opponent("stay:3, random:1", eng.cfg, 0)
    opp.reset(s)
    p = (opp.current == 0).mean()
    assert abs(p - 0.75) <= tol(0.75, n)
    a = opp.act(s)
    assert (a[(opp.current == 0)] == 0).all() and (a[opp.current == 1] != 0).any()


def test_unknown_names_are_rejected_with_the_allowed_ones():
    cfg = CONFIGS["tiny"]
    for spec in ("nosuch", ["random", "nosuch"], "random,nosuch"):
        with pytest.raises(ValueError) as e:
            make_opponent(spec, cfg, 1)
        msg = str(e.value)
        assert "nosuch" in msg and all(name in msg for name in OPPONENTS)
    with pytest.raises(ValueError):
        make_opponent([], cfg, 1)
    with pytest.raises(ValueError):
        make_opponent(["random", "stay"], cfg, 1, weights=[1.0, -1.0])
    with pytest.raises(ValueError):
        make_opponent("random", cfg, 2)
    with pytest.raises(TypeError):
        make_opponent(3, cfg, 1)  # type: ignore[arg-type]
    opp = make_opponent("defense", cfg, 0)
    assert opp.name == "defend" and make_opponent(opp, cfg, 0) is opp
    with pytest.raises(ValueError):
        make_opponent(opp, cfg, 1)


TIE_FREE = first_ties_allowed()


@pytest.mark.parametrize("name", TIE_FREE)
def test_first_ties_make_play_a_function_of_the_state(name):
    """With ``break_ties("first")`` two copies seeded apart give the same actions on every state of random play,
    where random tie-breaks give different ones somewhere (but for ``stay`` and ``raid``, whose ground units
    never tie: raid's field descent takes the first best move already)."""
    eng = engine("thesis")
    s = eng.new_state(32, seeds=77)
    copies = {t: [make_opponent(name, eng.cfg, 0).break_ties(t) for _ in range(2)] for t in ("random", "first")}
    for pair in copies.values():
        for k, p in enumerate(pair):
            p.seed(np.arange(32) + 1000 * k)
            p.reset(s)
    differ = 0
    for st_ in _random_play(eng, s, 40):
        a, b = (p.act(st_) for p in copies["first"])
        np.testing.assert_array_equal(a, b)
        r1, r2 = (p.act(st_) for p in copies["random"])
        differ += int((r1 != r2).sum())
    assert differ > 0 or name in ("stay", "raid"), name


def test_first_ties_take_the_first_tied_move_in_action_order():
    """A*: the first ground unit (it moves before any teammate claims a cell) takes the lowest action among those
    random tie-breaks give it; every unit takes one of the moves random tie-breaks give it."""
    eng = engine("thesis")
    s = eng.new_state(16, seeds=5)
    for st_ in _random_play(eng, s, 12):
        first = make_opponent("astar", eng.cfg, 0).break_ties("first")
        first.seed(np.arange(16))
        seen = []
        for k in range(40):
            p = make_opponent("astar", eng.cfg, 0)
            p.seed(np.arange(16) + 100 * k)
            seen.append(p.act(st_))
        seen = np.stack(seen)
        got = first.act(st_)
        np.testing.assert_array_equal(got[:, 0], seen[:, :, 0].min(axis=0))
        assert ((seen == got[None]).any(axis=0) | st_.done[:, None]).all()


@pytest.mark.parametrize("name", [k for k in OPPONENTS if k not in TIE_FREE])
def test_first_ties_are_refused_where_moves_are_random_draws(name):
    with pytest.raises(ValueError, match="ties = 'first' is not allowed for .*allowed for .*astar"):
        make_opponent(name, preset("thesis"), 0).break_ties("first")
    with pytest.raises(ValueError, match="ties = 'sometimes'.*random, first"):
        make_opponent(name, preset("thesis"), 0).break_ties("sometimes")
