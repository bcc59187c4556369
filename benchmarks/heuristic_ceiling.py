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
``raid``
    the library's :class:`~hrlctf.envs.opponents.RaidOpponent`: the shortest path to the enemy flag that keeps
    out of the cells within 2 (Chebyshev) of an enemy ground unit standing in the enemy's territory, at home as
    well as away; a unit cut off from the flag keeps away from those enemies. Under the thesis rules (territory
    bias 2) a lone intruder next to a defender dies for certain, so raiding means not being seen next to one;
``raid, home margin 0``
    the same walking up to the border (fights across it are even: each side survives 2/3);
``defend-raid``
    the library's :class:`~hrlctf.envs.opponents.DefendThenRaidOpponent`: ``defend-astar``'s hold rule (20
    steps), guard cells re-assigned to the nearest defenders every step, and ``raid`` instead of A*;
``defend-raid, index guards``
    the same with ``defend-astar``'s guard cells by unit index (the previous benchmark's ``defend-then-raid:20``);
``defend, sitter`` and ``guard-raid``
    ``defend`` with one defender standing on the own flag (``sit``), and ``defend-raid`` whose defence does that
    while it holds (:class:`~hrlctf.envs.opponents.GuardThenRaidOpponent`);
``watch-raid``
    :class:`~hrlctf.envs.opponents.WatchThenRaidOpponent`: ``guard-raid`` whose team holds its first 20 steps only
    while an enemy ground unit stands within 16 (Manhattan) of the own flag and, from step 6 on, not within 2 of
    the border in its own territory (where ``patrol`` walks), its sitter on the flag for 30 steps whatever comes
    and its guards holding their cells beside it through those 30 steps;
``watch-raid, radius 12, no band``
    the seventh session's rule: any enemy within 12 counts (its guards chasing, as then);
``watch-raid, guards chasing``
    ``watch-raid`` up to the tenth session (``guard_steps = 0``): its guards chase intruders from the start instead
    of holding their cells next to the flag through its first 30 steps.

Run: ``python benchmarks/heuristic_ceiling.py [--games 300]``; writes ``results/heuristic_ceiling.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from _common import machine_info, write_report
from hrlctf.envs.opponents import (
    DefendOpponent,
    DefendThenAttackOpponent,
    DefendThenRaidOpponent,
    RaidOpponent,
    WatchThenRaidOpponent,
    make_opponent,
)
from hrlctf.game.config import preset
from hrlctf.rl.evaluate import evaluate

OPPONENTS = ["random", "patrol", "astar"]


class DefendThenRaidByIndex(DefendThenRaidOpponent):
    """``defend-raid`` with ``defend-astar``'s guard cells (by unit index): what the nearest-defender
    assignment changes."""

    assign = "index"


def strategies() -> dict[str, Any]:
    """Name -> ``make_player(cfg, team)`` of every strategy measured."""
    out: dict[str, Any] = {n: (lambda c, t, n=n: make_opponent(n, c, t)) for n in ("astar", "roomba", "defend")}
    for wait in (10, 20, 30):
        out[f"defend-then-astar:{wait}"] = lambda c, t, w=wait: DefendThenAttackOpponent(c, t, hold_steps=w)
    out["raid"] = lambda c, t: make_opponent("raid", c, t)
    out["raid, home margin 0"] = lambda c, t: RaidOpponent(c, t, home_margin=0)
    out["defend-raid, index guards"] = lambda c, t: DefendThenRaidByIndex(c, t)
    out["defend-raid"] = lambda c, t: make_opponent("defend-raid", c, t)
    out["defend, sitter"] = lambda c, t: DefendOpponent(c, t, assign="nearest", sit=True)
    out["guard-raid"] = lambda c, t: make_opponent("guard-raid", c, t)
    out["watch-raid"] = lambda c, t: make_opponent("watch-raid", c, t)
    out["watch-raid, guards chasing"] = lambda c, t: WatchThenRaidOpponent(c, t, guard_steps=0)
    out["watch-raid, radius 12, no band"] = lambda c, t: WatchThenRaidOpponent(c, t, watch_radius=12, band_after=10**6,
                                                                                guard_steps=0)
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
