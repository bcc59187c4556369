"""Learning benchmark: PPO on the ``thesis`` game with the ``compact`` network against {random, patrol, A*}.

Trains for at most ``--minutes`` (default 60) of wall time or ``--steps`` game steps, then evaluates the
final policy over ``--games`` (default 500) games against each opponent, with Wilson 95 % intervals, twice on the
same seeds: sampling its actions, and playing the most likely one (``hrlctf eval --deterministic``).
The bar (issue "Learning"): win rate >= 0.9 against each, lower bound >= 0.85.

Writes into ``--out`` (default ``benchmarks/results/learning``): the run folder (config, progress.csv,
checkpoint), ``curve.png`` (rollout win rate against game steps), ``eval.md`` / ``eval.json`` (sampled),
``eval-deterministic.md`` / ``.json`` (greedy) and
``<out>.json`` beside it (default ``benchmarks/results/learning.json``) with the figures.
Run: ``python benchmarks/learning.py [--minutes M] [--preset thesis-tuned] [--threads T] [--set key=value ...]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path

import torch

from _common import machine_info
from hrlctf.game.config import apply_overrides
from hrlctf.rl.config import train_preset
from hrlctf.rl.evaluate import evaluate, write_report
from hrlctf.rl.policy import load_player
from hrlctf.rl.trainer import Trainer

OPPONENTS = ["random", "patrol", "astar"]


def _moving_average(y: list[float], k: int) -> list[float]:
    out = []
    for i in range(len(y)):
        w = [v for v in y[max(0, i - k + 1):i + 1] if v == v]  # skip NaN (no game of that kind ended)
        out.append(sum(w) / len(w) if w else float("nan"))
    return out


def plot_curve(csv_path: Path, png: Path, title: str) -> None:
    """Rollout win rate (moving average) against game steps, overall and per opponent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    x = [int(r["global_step"]) for r in rows]
    y = [float(r["win_rate"]) for r in rows]
    k = max(1, len(y) // 20)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, y, alpha=0.2, label="win rate per rollout")
    ax.plot(x, _moving_average(y, k), lw=2, label=f"all opponents (moving average of {k})")
    for col in [c for c in rows[0] if c.startswith("win_") and c != "win_rate"]:
        ax.plot(x, _moving_average([float(r[col]) for r in rows], k), lw=1, label=f"vs {col[4:]}")
    ax.axhline(0.9, color="k", ls="--", lw=0.8, label="bar 0.9")
    ax.set_xlabel("game steps")
    ax.set_ylabel("win rate")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Train, evaluate, plot, and write the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--steps", type=float, default=1e9, help="game-step budget (whichever ends first)")
    ap.add_argument("--games", type=int, default=500)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "learning"))
    ap.add_argument("--preset", default="thesis", help="training preset (thesis, thesis-tuned, ...)")
    ap.add_argument("--set", action="append", default=[], help="training config overrides")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: all cores)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    # a time budget has no known length, so the learning rate stays constant unless overridden
    base = [f"opponents={OPPONENTS!r}".replace("'", '"'), 'ppo.lr_schedule="constant"']
    cfg = apply_overrides(train_preset(args.preset), [*base, *args.set])
    cfg = replace(cfg, total_steps=int(args.steps))
    tr = Trainer(cfg, out / "run")
    t0 = time.time()
    deadline = t0 + 60 * args.minutes
    per_iter = cfg.ppo.num_envs * cfg.ppo.rollout_steps
    while time.time() < deadline and tr.global_step + per_iter <= cfg.total_steps:
        tr.train(progress=False, max_iterations=cfg.checkpoint_every)
    train_s = time.time() - t0
    tr.save()
    plot_curve(out / "run" / "progress.csv", out / "curve.png",
               f"PPO ({cfg.net.preset} net) vs {', '.join(OPPONENTS)}")
    title = f"PPO after {tr.global_step:,} steps ({train_s / 60:.1f} min)"
    evals: dict[str, list] = {}
    bar: dict[str, bool] = {}
    for mode, greedy in (("sampled", False), ("deterministic", True)):
        rows = evaluate(lambda c, t, g=greedy: load_player(out / "run", c, t, deterministic=g), cfg.game, OPPONENTS,
                        args.games, seed=10_000)
        write_report(rows, out, f"{title}, {'most likely' if greedy else 'sampled'} actions",
                     stem="eval-deterministic" if greedy else "eval")
        evals[mode] = rows
        bar[mode] = all(r["win"] >= 0.9 and r["win_lo"] >= 0.85 for r in rows)
        print(f"{mode} actions:")
        for r in rows:
            print(f"{r['opponent']:>8}: win {r['win']:.3f} [{r['win_lo']:.3f}, {r['win_hi']:.3f}]  "
                  f"draw {r['draw']:.3f}  loss {r['loss']:.3f}")
        print(f"  bar {'met' if bar[mode] else 'NOT met'}")
    print(f"trained {tr.global_step:,} game steps in {train_s / 60:.1f} min")
    report = {
        "benchmark": "learning", "game_steps": tr.global_step, "iterations": tr.iteration,
        "train_minutes": train_s / 60, "net": cfg.net.preset, "preset": args.preset, "overrides": args.set,
        "opponents": OPPONENTS, "threads": args.threads,
        "eval": evals["sampled"], "eval_deterministic": evals["deterministic"],
        "bar_met": bar["sampled"], "bar_met_deterministic": bar["deterministic"],
        "machine": machine_info(torch=torch.__version__),
    }
    summary = out.parent / f"{out.name}.json"
    summary.write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'curve.png'}, {out / 'eval.md'}, {summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
