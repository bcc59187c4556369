"""The sim-to-sim gap: a policy's win rate in the 2D game and on the simulated robots, on the same seeds.

Game ``i`` starts from the 2D game's reset with seed ``seed + i`` in both worlds (the same map and spawn
cells), and the heuristics play the same random streams in both. The 2D games run on the engine
(:func:`hrlctf.rl.evaluate.play_games`), the 3D ones as full :class:`~hrlctf.sim3d.match.Sim3DMatch` es.
Rates come with Wilson 95 % intervals (:func:`hrlctf.rl.evaluate.wilson_interval`). With
``sim.interaction = "decision"`` the 3D games reproduce the 2D ones (the same winner, reason and length:
tested), so a gap measured with the default ``"change"`` comes from when combat happens on real robots.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..game.config import GameConfig
from ..game.engine import Engine
from ..players import open_policy
from ..rl.evaluate import format_markdown as _table
from ..rl.evaluate import play_games, wilson_interval
from .config import SimConfig
from .match import Sim3DMatch

__all__ = ["sim_to_sim", "rates", "format_markdown"]

PolicyMaker = Callable[[GameConfig, int], Any]
_SEED_STRIDE = 1_000_003  # play_games seeds team t's policy of game i with seed_i + 1_000_003 * (t + 1)


def rates(winners: np.ndarray, lengths: np.ndarray, team: int = 0) -> dict[str, Any]:
    """Win / draw / loss rates of ``team`` over games with these ``winners`` (0, 1, 2), with Wilson 95 % intervals."""
    w = np.asarray(winners)
    n = int(w.size)
    row: dict[str, Any] = {"games": n}
    for key, code in (("win", team), ("draw", 2), ("loss", 1 - team)):
        k = int((w == code).sum())
        lo, hi = wilson_interval(k, n)
        row[key] = k / n if n else 0.0
        row[f"{key}_lo"], row[f"{key}_hi"] = lo, hi
    row["mean_length"] = float(np.mean(lengths)) if n else 0.0
    return row


def sim_to_sim(cfg: GameConfig, blue: PolicyMaker | str | Path, red: PolicyMaker | str | Path, games: int,
               seed: int = 0, sim: SimConfig | None = None, progress: Callable[[int, str], None] | None = None
               ) -> list[dict[str, Any]]:
    """Play ``games`` games of ``blue(cfg, 0)`` against ``red(cfg, 1)`` in 2D and in 3D (game ``i`` on seed
    ``seed + i`` in both); returns one row per world (``"2d"``, ``"3d"``) with blue's rates, plus per-game
    ``winners`` and, for 3D, the mean real-time factor and the planner faults. ``blue`` and ``red`` may be names
    of :mod:`hrlctf.players` (a trained policy is read once). ``progress(i, world)`` is called after game ``i``
    of ``"3d"`` and after each batch of ``"2d"`` games (``i`` the last game of the batch)."""
    if games < 1:
        raise ValueError(f"games = {games} is not allowed; expected at least 1")
    if isinstance(blue, (str, Path)):
        blue = open_policy(blue)
    if isinstance(red, (str, Path)):
        red = open_policy(red)
    engine = Engine(cfg, parallel=False)
    t0 = time.perf_counter()
    def batch_done(done: int, _winners: np.ndarray) -> None:
        if progress is not None:
            progress(done - 1, "2d")

    res2 = play_games(cfg, (blue(cfg, 0), red(cfg, 1)), games, seed=seed, batch=min(games, 100), engine=engine,
                      on_batch=batch_done)
    row2 = {"world": "2d", **rates(res2["winner"], res2["length"]), "winners": res2["winner"].tolist(),
            "wall_s": time.perf_counter() - t0}
    winners, lengths, rtf, faults = [], [], [], 0
    t0 = time.perf_counter()
    for i in range(games):
        g = seed + i  # the policies' seeds of game i in play_games, so both worlds play the same streams
        m = Sim3DMatch(cfg, blue(cfg, 0), red(cfg, 1), seed=g, sim=sim, engine=engine,
                       seeds=(g + _SEED_STRIDE, g + 2 * _SEED_STRIDE))
        out = m.run()
        winners.append(out.winner)
        lengths.append(out.decisions)
        rtf.append(out.real_time_factor)
        faults += out.faults
        if progress is not None:
            progress(i, "3d")
    row3 = {"world": "3d", **rates(np.array(winners), np.array(lengths)), "winners": winners,
            "real_time_factor": float(np.mean(rtf)), "faults": faults, "wall_s": time.perf_counter() - t0}
    same = float(np.mean(np.array(winners) == res2["winner"]))
    row3["same_winner"] = same
    return [row2, row3]


def format_markdown(rows: list[dict[str, Any]], title: str = "2D vs 3D") -> str:
    """A Markdown table of :func:`sim_to_sim` rows (blue's rates with Wilson 95 % intervals) and the gap."""
    out = [_table(rows, title, key="world", length="mean steps").rstrip("\n")]
    by = {r["world"]: r for r in rows}
    if "2d" in by and "3d" in by:
        r3 = by["3d"]
        out += ["", f"sim-to-sim gap (3D - 2D win rate): {r3['win'] - by['2d']['win']:+.3f}; same winner in "
                    f"{r3['same_winner']:.0%} of the games; 3D real-time factor {r3['real_time_factor']:.1f}x, "
                    f"planner faults {r3['faults']}"]
    return "\n".join(out) + "\n"
