"""Tests of ``hrlctf.rl.evaluate``: Wilson intervals, games played once each from their own seeds, the report."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hrlctf.envs.opponents import make_opponent
from hrlctf.game.config import GameConfig, MapConfig, TeamConfig
from hrlctf.game.state import GameState
from hrlctf.rl.evaluate import evaluate, format_markdown, play_games, wilson_interval, write_report

Z95 = 1.959963984540054


def small_cfg() -> GameConfig:
    return GameConfig(map=MapConfig(height=9, width=9, bank_size=8), blue=TeamConfig(n_ground=2),
                      red=TeamConfig(n_ground=2), max_steps=40)


class Recorder:
    """Wraps a player and records the seeds, reset masks and batch sizes it is given."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.seeds: list[np.ndarray] = []
        self.batches: list[int] = []
        self.masks: list[np.ndarray] = []

    def seed(self, seeds: np.ndarray) -> None:
        self.seeds.append(np.array(seeds))
        self.inner.seed(seeds)

    def reset(self, state: GameState, mask: np.ndarray) -> None:
        self.batches.append(len(mask))
        self.masks.append(np.array(mask))
        self.inner.reset(state, mask)

    def act(self, state: GameState) -> np.ndarray:
        return self.inner.act(state)


def players(cfg: GameConfig, red: str = "astar") -> tuple[Any, Any]:
    return make_opponent("random", cfg, 0), make_opponent(red, cfg, 1)


# --------------------------------------------------------------------------------------------
# Wilson intervals


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [  # Newcombe (1998), Stat. Med. 17:857, table I, method 3 (score interval without continuity correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
        # closed forms: k = 0 gives z^2 / (n + z^2) above; k = n mirrors it; k = n / 2 is centred on 1/2
        (0, 10, 0.0, Z95**2 / (10 + Z95**2)),
        (10, 10, 10 / (10 + Z95**2), 1.0),
        (5, 10, 0.2366, 0.7634),
    ],
)
def test_wilson_interval_known_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got[0] == pytest.approx(lo, abs=5e-5) and got[1] == pytest.approx(hi, abs=5e-5)


def test_wilson_interval_properties() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)  # no games: nothing is known
    for n in (1, 7, 30, 250):
        prev = (-1.0, -1.0)
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            p = k / n
            assert 0.0 <= lo <= p + 1e-12 and p - 1e-12 <= hi <= 1.0  # round-off at k = 0 and k = n
            assert lo > prev[0] - 1e-12 and hi > prev[1] - 1e-12  # both bounds grow with k
            prev = (lo, hi)
            mlo, mhi = wilson_interval(n - k, n)
            assert lo == pytest.approx(1 - mhi, abs=1e-12) and hi == pytest.approx(1 - mlo, abs=1e-12)
            for b in (lo, hi):  # the bounds solve (p - b)^2 = z^2 b (1 - b) / n unless clipped to [0, 1]
                if 0.0 < b < 1.0:
                    assert (p - b) ** 2 == pytest.approx(Z95**2 * b * (1 - b) / n, rel=1e-9, abs=1e-15)
    narrow, wide = wilson_interval(50, 100, z=1.0), wilson_interval(50, 100)
    assert wide[0] < narrow[0] < 0.5 < narrow[1] < wide[1]
    assert all(math.isfinite(v) for v in wide)


# --------------------------------------------------------------------------------------------
# play_games


def test_play_games_plays_each_game_once_from_its_own_seed() -> None:
    cfg = small_cfg()
    blue, red = Recorder(make_opponent("random", cfg, 0)), Recorder(make_opponent("astar", cfg, 1))
    res = play_games(cfg, (blue, red), 23, seed=4, batch=10)
    assert set(res) == {"winner", "reason", "length"} and all(len(v) == 23 for v in res.values())
    assert blue.batches == [10, 10, 3] and all(m.all() for m in blue.masks)
    for t, p in enumerate((blue, red)):  # game i gets seed + i, each exactly once, offset per team
        got = np.concatenate(p.seeds)
        assert np.array_equal(got, 4 + np.arange(23) + 1_000_003 * (t + 1))
    assert np.isin(res["winner"], (0, 1, 2)).all()
    assert ((res["length"] >= 1) & (res["length"] <= cfg.max_steps)).all()


@pytest.mark.parametrize("red", ["random", "astar"])
def test_play_games_results_do_not_depend_on_batching(red: str) -> None:
    cfg = small_cfg()
    whole = play_games(cfg, players(cfg, red), 12, seed=3, batch=100)
    for batch in (1, 5):  # a game that ends early is not restarted, and its neighbours do not change it
        parts = play_games(cfg, players(cfg, red), 12, seed=3, batch=batch)
        assert all(np.array_equal(whole[k], parts[k]) for k in whole)
    middle = play_games(cfg, players(cfg, red), 6, seed=6, batch=4)  # games 3..8 of the run above
    assert all(np.array_equal(whole[k][3:9], middle[k]) for k in whole)
    again = play_games(cfg, players(cfg, red), 12, seed=3, batch=100)
    assert all(np.array_equal(whole[k], again[k]) for k in whole)


# --------------------------------------------------------------------------------------------
# evaluate


@pytest.mark.parametrize("team", [0, 1])
def test_evaluate_counts_every_game_once(team: int) -> None:
    cfg = small_cfg()
    made: list[int] = []

    def make(c: GameConfig, t: int) -> Any:
        made.append(t)
        return make_opponent("astar", c, t)

    games = 17
    rows = evaluate(make, cfg, ["stay", "random"], games, team=team, seed=11)
    assert made == [team, team]  # a fresh player per opponent, on the requested side
    assert [r["opponent"] for r in rows] == ["stay", "random"]
    for r in rows:
        other = make_opponent(r["opponent"], cfg, 1 - team)
        me = make_opponent("astar", cfg, team)
        res = play_games(cfg, (me, other) if team == 0 else (other, me), games, seed=11)
        counts = {"win": int((res["winner"] == team).sum()), "draw": int((res["winner"] == 2).sum()),
                  "loss": int((res["winner"] == 1 - team).sum())}
        assert sum(counts.values()) == games == r["games"]
        for key, k in counts.items():
            assert r[key] * games == pytest.approx(k)
            assert (r[f"{key}_lo"], r[f"{key}_hi"]) == wilson_interval(k, games)
        assert r["mean_length"] == pytest.approx(float(res["length"].mean()))
    stay = rows[0]
    assert stay["win"] > 0.5  # A* against units that never move takes the flag in most games


def test_progress_is_reported_after_each_batch() -> None:
    cfg = small_cfg()
    calls: list[tuple[int, np.ndarray]] = []
    res = play_games(cfg, players(cfg, "random"), 23, seed=4, batch=10, on_batch=lambda n, w: calls.append((n, w)))
    assert [n for n, _ in calls] == [10, 20, 23]
    assert all(np.array_equal(w, res["winner"][:n]) for n, w in calls)  # the winners of the games so far
    seen: list[tuple[str, int, int]] = []
    rows = evaluate(lambda c, t: make_opponent("astar", c, t), cfg, ["stay", "random"], 9, team=1, seed=2,
                    progress=lambda *a: seen.append(a))
    assert seen == [(r["opponent"], 9, round(r["win"] * 9)) for r in rows]


# --------------------------------------------------------------------------------------------
# the report


def fake_rows() -> list[dict[str, Any]]:
    rows = []
    for name, (w, d, n) in {"stay": (18, 1, 20), "random": (7, 2, 20)}.items():
        row: dict[str, Any] = {"opponent": name, "games": n}
        for key, k in (("win", w), ("draw", d), ("loss", n - w - d)):
            row[key] = k / n
            row[f"{key}_lo"], row[f"{key}_hi"] = wilson_interval(k, n)
        row["mean_length"] = 31.25
        rows.append(row)
    return rows


def test_format_markdown_table() -> None:
    rows = fake_rows()
    text = format_markdown(rows, "vs heuristics")
    lines = text.splitlines()
    assert lines[0] == "## vs heuristics" and lines[1] == "" and text.endswith("\n")
    assert lines[2].startswith("| opponent | games | win [95% CI]") and lines[3].startswith("|---|")
    assert len(lines) == 4 + len(rows)
    lo, hi = wilson_interval(18, 20)
    assert lines[4] == (f"| stay | 20 | 0.900 [{lo:.3f}, {hi:.3f}] | 0.050 [{rows[0]['draw_lo']:.3f}, "
                        f"{rows[0]['draw_hi']:.3f}] | 0.050 [{rows[0]['loss_lo']:.3f}, {rows[0]['loss_hi']:.3f}] "
                        "| 31.2 |")
    renamed = format_markdown([dict(r, method=r["opponent"]) for r in rows], key="method", length="steps")
    assert "| method | games |" in renamed and renamed.splitlines()[2].endswith("| steps |")


def test_write_report_files_agree(tmp_path: Path) -> None:
    cfg = small_cfg()
    rows = evaluate(lambda c, t: make_opponent("astar", c, t), cfg, ["stay", "random"], 9, seed=2)
    paths = write_report(rows, tmp_path / "new" / "dir", "A* vs heuristics")
    assert [p.name for p in paths] == ["eval.md", "eval.json"] and all(p.is_file() for p in paths)
    md, js = paths[0].read_text(), json.loads(paths[1].read_text())
    assert js == rows  # the JSON holds the rows exactly (floats round-trip)
    assert md == format_markdown(rows, "A* vs heuristics")
    table = [line for line in md.splitlines() if line.startswith("| ") and not line.startswith("| opponent")]
    assert len(table) == len(js)
    for line, row in zip(table, js, strict=True):  # every table row shows its JSON row's figures
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[0] == row["opponent"] and int(cells[1]) == row["games"]
        for cell, key in zip(cells[2:5], ("win", "draw", "loss"), strict=True):
            assert cell == f"{row[key]:.3f} [{row[key + '_lo']:.3f}, {row[key + '_hi']:.3f}]"
        assert float(cells[5]) == pytest.approx(row["mean_length"], abs=0.05)
    other = write_report(rows, tmp_path, stem="eval-deterministic")
    assert [p.name for p in other] == ["eval-deterministic.md", "eval-deterministic.json"]


def test_play_games_asks_a_fast_team_again_after_each_decision():
    from hrlctf.envs.opponents import make_opponent
    from hrlctf.experiments.adaptation import target_game
    from hrlctf.game.config import preset

    cfg = target_game(preset("thesis"), "fast")  # red ground units: two decisions per step
    calls = [0, 0]

    class Counting:
        def __init__(self, team):
            self.inner, self.team = make_opponent("random", cfg, team), team

        def seed(self, seeds):
            self.inner.seed(seeds)

        def reset(self, state, mask):
            self.inner.reset(state, mask)

        def act(self, state):
            calls[self.team] += 1
            return self.inner.act(state)

    res = play_games(cfg, (Counting(0), Counting(1)), games=4, batch=4)
    steps = calls[0]  # blue decides once per step of the batch
    assert steps == int(res["length"].max())
    # red decides in phase 0 of every step, and again in every step whose phase 0 left a game running
    assert steps < calls[1] <= 2 * steps
