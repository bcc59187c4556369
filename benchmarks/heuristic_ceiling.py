"""What scripted blue teams reach against the learning benchmark's opponents (a ceiling for the learning bar).

The learning bar (issue "Learning") asks for a win rate >= 0.9 against each of random, patrol and A* on the
thesis game. This benchmark plays scripted blue strategies against each of them and reports win / draw / loss
rates with Wilson 95 % intervals:

``astar``, ``roomba``, ``defend``
    the library's heuristics (:mod:`hrlctf.envs.opponents`) playing blue;
``defend-then-astar:W``
    the library's ``defend-astar`` (:class:`hrlctf.envs.opponents.DefendThenAttackOpponent`) holding for ``W``
    steps: every unit plays ``defend`` (guard the flag, chase intruders) while an enemy ground unit is in blue's
    territory or for the first ``W`` steps, and ``astar`` (shortest path to the enemy flag) otherwise;
``defend-then-raid:W``
    the same, but the raiders take the shortest path that keeps out of the cells within 2 (Chebyshev) of an
    enemy ground unit standing in the enemy's territory, and wait where no such path leads on. Under the
    thesis rules (territory bias 2) a lone intruder next to a defender dies for certain, so raiding means
    not being seen next to one.

Run: ``python benchmarks/heuristic_ceiling.py [--games 300]``; writes ``results/heuristic_ceiling.json``.
The raiders are plain Python over numba BFS, so the raid strategies take a few minutes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from _common import machine_info, write_report
from hrlctf.envs.opponents import DefendThenAttackOpponent, make_opponent
from hrlctf.game.config import GameConfig, preset
from hrlctf.game.paths import bfs_distances
from hrlctf.game.state import GameState
from hrlctf.rl.evaluate import evaluate

OPPONENTS = ["random", "patrol", "astar"]
#: (row, col) offsets of the five actions: stay, up, right, down, left.
MOVES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]])


class DefendThenRaid(DefendThenAttackOpponent):
    """The library's ``defend-astar`` (defend first and while intruded), raiding around enemy defenders instead
    of taking A*'s shortest path."""

    def __init__(self, cfg: GameConfig, team: int, hold_steps: int, margin: int = 2) -> None:
        super().__init__(cfg, team, hold_steps=hold_steps)
        self.margin = margin

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        hold = self.holding(state)
        self.defend._act(state, active & hold, out)
        raid = self._raid(state, hold)
        out[active & ~hold] = raid[active & ~hold]

    def _raid(self, state: GameState, hold: np.ndarray) -> np.ndarray:
        lay = state.layout
        mine, enemies = lay.team_units(self.team), lay.team_units(1 - self.team)
        enemies = enemies[~lay.is_air[enemies]]
        h, w = state.shape
        out = np.zeros((state.n_games, mine.size), np.int8)
        dist = np.empty((h, w), np.int32)
        queue = np.empty(h * w, np.int32)
        m = self.margin
        for i in np.flatnonzero(~hold & ~state.done):
            free = (state.obstacles[i] == 0).astype(np.uint8)
            terr = state.territory[i]
            for r, c in state.pos[i, enemies][state.alive[i, enemies]].astype(int):
                if terr[r, c] != self.team:
                    win = (slice(max(0, r - m), r + m + 1), slice(max(0, c - m), c + m + 1))
                    free[win][terr[win] != self.team] = 0
            fr, fc = (int(v) for v in state.flags[i, 1 - self.team])
            free[fr, fc] = 1
            bfs_distances(free, fr, fc, dist, queue)
            for k, u in enumerate(mine):
                if not state.alive[i, u] or lay.is_air[u]:
                    continue
                p = state.pos[i, u].astype(int)
                here = dist[p[0], p[1]]
                best, move = here if here >= 0 else 1 << 30, 0
                for a in range(1, 5):
                    q = p + MOVES[a]
                    if 0 <= q[0] < h and 0 <= q[1] < w and 0 <= dist[q[0], q[1]] < best:
                        best, move = dist[q[0], q[1]], a
                out[i, k] = move
        return out


def strategies() -> dict[str, Any]:
    """Name -> ``make_player(cfg, team)`` of every strategy measured."""
    out: dict[str, Any] = {n: (lambda c, t, n=n: make_opponent(n, c, t)) for n in ("astar", "roomba", "defend")}
    for wait in (10, 20, 30):
        out[f"defend-then-astar:{wait}"] = lambda c, t, w=wait: DefendThenAttackOpponent(c, t, hold_steps=w)
    out["defend-then-raid:20"] = lambda c, t: DefendThenRaid(c, t, 20)
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Measure every strategy; print a table and write the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--games", type=int, default=300)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "heuristic_ceiling.json"))
    args = ap.parse_args(argv)
    cfg = preset("thesis")
    rows: dict[str, Any] = {}
    print(f"{'blue strategy':24s} " + " ".join(f"{o:>22s}" for o in OPPONENTS) + "   (win [95% CI] / draw)")
    for name, make in strategies().items():
        t0 = time.perf_counter()
        res = evaluate(make, cfg, OPPONENTS, args.games, seed=5)
        rows[name] = {r["opponent"]: r for r in res}
        cells = [f"{r['win']:.2f} [{r['win_lo']:.2f},{r['win_hi']:.2f}] /{r['draw']:.2f}" for r in res]
        print(f"{name:24s} " + " ".join(f"{c:>22s}" for c in cells) + f"   {time.perf_counter() - t0:.0f} s",
              flush=True)
    report = {"benchmark": "heuristic_ceiling", "game": "thesis", "games_per_opponent": args.games,
              "opponents": OPPONENTS, "results": rows, "machine": machine_info()}
    write_report(report, args.out)
    return report


if __name__ == "__main__":
    main()
