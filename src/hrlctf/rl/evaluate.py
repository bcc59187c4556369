"""Evaluation: win / draw / loss rates of a player against heuristic opponents, with Wilson 95 % intervals.

Each evaluation game is played exactly once from its own seed (no autoreset), so short games are not
over-represented; games run in batches on the engine with both sides as players.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..envs.opponents import make_opponent
from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.rng import SEED_LIMIT, game_seeds
from ..game.state import GameState

__all__ = ["wilson_interval", "play_games", "evaluate", "format_markdown", "write_report"]


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (default 95 %)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def play_games(cfg: GameConfig, players: tuple[Any, Any], games: int, seed: int = 0, batch: int = 100,
               engine: Engine | None = None, on_batch: Callable[[int, np.ndarray], None] | None = None
               ) -> dict[str, np.ndarray]:
    """Play ``games`` games (game ``i`` seeded ``seed + i`` mod 2**64) between ``players = (blue, red)``; each has the
    ``seed / reset / act(state)`` interface; a team whose units take several decisions per step (``decisions``) is
    asked again after each. Returns per-game ``winner``, ``reason`` and ``length``.
    ``on_batch(games_done, winners)`` is called after each batch with the winners of all games so far."""
    eng = engine if engine is not None else Engine(cfg)
    winners, reasons, lengths = [], [], []
    for start in range(0, games, batch):
        m = min(batch, games - start)
        seeds = game_seeds((seed + start) % SEED_LIMIT, m)
        state: GameState = eng.new_state(m, seeds=seeds)
        mask = np.ones(m, np.bool_)
        units = [state.layout.team_units(0), state.layout.team_units(1)]
        for t, p in enumerate(players):
            p.seed(seeds + np.uint64(1_000_003 * (t + 1)))  # modulo 2**64
            p.reset(state, mask)
        acts = np.zeros((m, state.layout.n_units), np.int8)

        def decide(st: GameState, teams: tuple[int, ...], acts: np.ndarray = acts,
                   units: list[np.ndarray] = units) -> np.ndarray:
            for t in teams:  # a team taking several decisions per step is asked again on the new state
                acts[:, units[t]] = players[t].act(st)
            return acts

        while not state.done.all():
            eng.step(state, decide(state, (0, 1)), redecide=lambda st, phase: decide(st, eng.phase_teams(phase)))
        winners.append(state.winner.copy())
        reasons.append(state.reason.copy())
        lengths.append(state.t.copy())
        if on_batch is not None:
            on_batch(start + m, np.concatenate(winners))
    return {"winner": np.concatenate(winners), "reason": np.concatenate(reasons), "length": np.concatenate(lengths)}


def evaluate(make_player: Callable[[GameConfig, int], Any], cfg: GameConfig, opponents: list[str], games: int,
             team: int = 0, seed: int = 0, progress: Callable[[str, int, int], None] | None = None
             ) -> list[dict[str, Any]]:
    """Rates of the player made by ``make_player(cfg, team)`` against each opponent in ``opponents``;
    ``progress(opponent, games_done, wins)`` is called after each batch of games (e.g.
    :meth:`hrlctf.progress.GameBoard.update`)."""
    rows = []
    eng = Engine(cfg)
    for name in opponents:
        me = make_player(cfg, team)
        other = make_opponent(name, cfg, 1 - team)
        players = (me, other) if team == 0 else (other, me)

        def batch_done(done: int, winners: np.ndarray, name: str = name) -> None:
            if progress is not None:
                progress(name, done, int((winners == team).sum()))

        res = play_games(cfg, players, games, seed=seed, engine=eng, on_batch=batch_done)
        w = res["winner"]
        row: dict[str, Any] = {"opponent": name, "games": games}
        for key, code in (("win", team), ("draw", 2), ("loss", 1 - team)):
            k = int((w == code).sum())
            lo, hi = wilson_interval(k, games)
            row[key] = k / games
            row[f"{key}_lo"], row[f"{key}_hi"] = lo, hi
        row["mean_length"] = float(res["length"].mean())
        rows.append(row)
    return rows


def format_markdown(rows: list[dict[str, Any]], title: str = "Evaluation", key: str = "opponent",
                    length: str = "mean length") -> str:
    """A Markdown table of :func:`evaluate` rows (rates with Wilson 95 % intervals), one row per ``row[key]``."""
    out = [f"## {title}", "", f"| {key} | games | win [95% CI] | draw [95% CI] | loss [95% CI] | {length} |",
           "|---|---:|---|---|---|---:|"]
    for r in rows:
        cells = [f"{r[k]:.3f} [{r[k + '_lo']:.3f}, {r[k + '_hi']:.3f}]" for k in ("win", "draw", "loss")]
        out.append(f"| {r[key]} | {r['games']} | " + " | ".join(cells) + f" | {r['mean_length']:.1f} |")
    return "\n".join(out) + "\n"


def write_report(rows: list[dict[str, Any]], out_dir: str | Path, title: str = "Evaluation",
                 stem: str = "eval") -> list[Path]:
    """Write ``<stem>.md`` and ``<stem>.json`` (default ``eval.*``) into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / f"{stem}.md", out / f"{stem}.json"
    md.write_text(format_markdown(rows, title))
    js.write_text(json.dumps(rows, indent=2))
    return [md, js]
