"""The ``eval`` command: a trained policy's win / draw / loss rates against heuristics, with 95 % intervals."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from . import options as opt
from .output import write_files_atomically

#: The most games per opponent.
MAX_GAMES = 1_000_000

__all__ = ["add_eval"]

Subparsers = Any  # argparse's private _SubParsersAction


def add_eval(sub: Subparsers) -> None:
    """``hrlctf eval``."""
    p = sub.add_parser(
        "eval",
        help="evaluate a trained policy against heuristics (win/draw/loss with 95%% intervals)",
        description="Play --games games against each opponent; print and write eval.md / eval.json "
        "(eval-deterministic.md / .json with --deterministic).",
        epilog="example: hrlctf eval runs/ppo-1 --opponents random,patrol,astar,defend,roomba --games 500",
    )
    p.add_argument("run", help="run folder, checkpoint or policy file, or a shipped policy: hrl, hrl-fixed, ppo")
    p.add_argument("--opponents", type=opt.opponent_list(weights=False), default=("random", "patrol", "astar",
                   "defend", "roomba"), help="comma-separated heuristic names, each once (default: "
                                             "random,patrol,astar,defend,roomba)")
    p.add_argument("--games", type=opt.int_range(1, MAX_GAMES), default=500,
                   help=f"games per opponent, 1 to {MAX_GAMES} (default: 500)")
    p.add_argument("--seed", type=opt.seed, default=10_000,
                   help=f"seed of the first game, {opt.SEED_RANGE} (default: 10000)")
    p.add_argument("--deterministic", action="store_true",
                   help="take the most likely action instead of sampling (writes eval-deterministic.*)")
    p.add_argument("--out", default=None, help="folder for eval.md / eval.json (default: the run folder)")
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    """Evaluate the policy ``run`` (read once) against each of ``--opponents``."""
    from ..players import policy_path
    from ..progress import GameBoard
    from ..rl.checkpoint import checkpoint_file
    from ..rl.evaluate import evaluate, format_markdown, write_report
    from ..rl.policy import load_policy

    names = list(opt.opponent_list(weights=False)(args.opponents) if isinstance(args.opponents, str)
                 else args.opponents)
    path = policy_path(args.run)  # a shipped policy's name (hrl, ppo, ...) works too
    shipped = path is not None and not Path(args.run).exists()
    run = str(path or args.run)
    policy = load_policy(run)
    team = 0 if policy.train_cfg.team == "blue" else 1

    def make(c: Any, t: int) -> Any:
        return policy.player(c, t, args.deterministic)

    board = GameBoard(names, args.games)  # a live display on a terminal, a line per batch otherwise
    try:
        rows = evaluate(make, policy.train_cfg.game, names, args.games, team=team, seed=args.seed,
                        progress=board.update)
    finally:
        board.close()
    how = ", most likely actions" if args.deterministic else ""
    title = f"{args.run if shipped else run} vs heuristics ({args.games} games each{how})"
    print(format_markdown(rows, title))
    out = Path(args.out) if args.out else (Path(f"eval-{Path(run).stem}") if shipped else checkpoint_file(run).parent)
    stem = "eval-deterministic" if args.deterministic else "eval"
    for f in write_files_atomically(out, lambda d: write_report(rows, d, title, stem=stem)):  # whole or not at all
        print(f"wrote {f}")
    return 0
