"""The 2D game commands: ``play`` (one match as an animation), ``maps`` (a sheet of the map bank), ``config``."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path
from typing import Any

from ..game.config import ConfigError, GameConfig, apply_overrides, dump_toml
from ..game.engine import min_spawn_cells
from . import options as opt
from .configs import game_config, game_for

__all__ = ["add_play", "add_maps", "add_config"]

Subparsers = Any  # argparse's private _SubParsersAction

#: The largest ``--cell`` (pixels per grid cell): a 20 x 20 field at 256 px is a 5,124 x 10,244 frame (157 MiB).
MAX_CELL = 256

#: :class:`~hrlctf.game.config.GameConfig`'s bound on ``max_steps`` and ``map.bank_size``.
MAX_STEPS = 1_000_000
MAX_BANK = 1_000_000


def check_match_frames(cfg: GameConfig, cell: int, obs: bool) -> None:
    """``ValueError`` naming ``--cell`` (and ``--max-steps``) when the frames of a match of ``cfg`` drawn at
    ``cell`` pixels per grid cell (with blue's observation beside the map when ``obs``) would need more than
    :data:`~hrlctf.cli.options.FRAME_MEMORY_LIMIT`."""
    from ..game.render import GAP, STATUS_H

    h, w = cfg.map.height, cfg.map.width

    def need(c: int) -> int:
        return opt.frame_bytes(STATUS_H + h * c, (2 * w * c + GAP) if obs else w * c, cfg.max_steps + 1)

    if need(cell) > opt.FRAME_MEMORY_LIMIT:
        fits = [c for c in range(4, cell) if need(c) <= opt.FRAME_MEMORY_LIMIT]
        per_frame = need(cell) // (cfg.max_steps + 1)
        hints = ([f"--cell {fits[-1]} or less"] if fits else []) + (
            [f"--max-steps {opt.FRAME_MEMORY_LIMIT // per_frame - 1} or less"]
            if opt.FRAME_MEMORY_LIMIT // per_frame >= 2 else [])
        px_h, px_w = STATUS_H + h * cell, (2 * w * cell + GAP) if obs else w * cell
        raise ValueError(f"--cell {cell} with a step limit of {cfg.max_steps:,} (--max-steps) is not allowed: up to "
                         f"{cfg.max_steps + 1:,} frames of {px_w:,} x {px_h:,} pixels would need about "
                         f"{opt.format_bytes(need(cell))}, more than {opt.format_bytes(opt.FRAME_MEMORY_LIMIT)}; "
                         f"expected {' or '.join(hints) or 'a smaller --cell'}")


def check_sheet(cfg: GameConfig, n: int, cols: int | None, cell: int) -> None:
    """``ValueError`` naming ``--cell`` when the sheet of ``n`` maps of ``cfg`` (``cols`` per row) at ``cell``
    pixels per grid cell would need more than :data:`~hrlctf.cli.options.FRAME_MEMORY_LIMIT`."""
    import math

    n = min(n, len(cfg.map.files) or cfg.map.bank_size)  # a file holds one map
    cols = min(cols or math.ceil(math.sqrt(n)), n)
    rows = math.ceil(n / cols)
    px_h, px_w = rows * (cfg.map.height * cell + 2) + 2, cols * (cfg.map.width * cell + 2) + 2
    size = opt.frame_bytes(px_h, px_w)
    if size > opt.FRAME_MEMORY_LIMIT:
        raise ValueError(f"--cell {cell} is not allowed with --n {n}: a sheet of {px_w:,} x {px_h:,} pixels would "
                         f"need about {opt.format_bytes(size)}, more than {opt.format_bytes(opt.FRAME_MEMORY_LIMIT)}; "
                         "expected a smaller --cell or --n")


def add_play(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``hrlctf play``."""
    p = sub.add_parser(
        "play",
        parents=[parent],
        help="play one match of two policies and save it as a GIF",
        description="Play one match of two policies (heuristic opponents by name) and save it as a GIF.",
        epilog=players_help() + "\n\nexample: hrlctf play --blue astar --red patrol --seed 0 --out match.gif",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--blue", default="astar", help="blue's policy, a player name (see below; default: astar)")
    p.add_argument("--red", default="patrol", help="red's policy, a player name (see below; default: patrol)")
    p.add_argument("--seed", type=opt.seed, default=0, help=f"game seed, {opt.SEED_RANGE} (default: 0)")
    p.add_argument("--out", default="match.gif", help="animation file, .gif or .mp4 (default: match.gif)")
    p.add_argument("--fps", type=opt.number_range(*opt.FPS_RANGE), default=4,
                   help=f"frames per second, {opt.FPS_RANGE[0]:g} to {opt.FPS_RANGE[1]:g} (default: 4)")
    p.add_argument("--max-steps", type=opt.int_range(1, MAX_STEPS, "sets max_steps"), default=None,
                   help=f"override the config's step limit (1 to {MAX_STEPS})")
    p.add_argument("--cell", type=opt.int_range(4, MAX_CELL), default=24,
                   help=f"pixels per grid cell, 4 to {MAX_CELL}, as long as the frames fit in "
                        f"{opt.format_bytes(opt.FRAME_MEMORY_LIMIT)} (default: 24)")
    p.add_argument("--no-obs", action="store_true", help="do not draw blue's observation beside the map")
    p.set_defaults(func=cmd_play)


def players_help() -> str:
    """The player names ``play --help`` lists: heuristics, shipped policies, run folders and policy files."""
    from ..envs.opponents import OPPONENTS
    from ..rl.pretrained import PRETRAINED

    shipped = "\n".join(f"  {name:<10} {desc} (needs the rl extra)" for name, (_, desc) in PRETRAINED.items())
    return ("player names (--blue, --red):\n"
            f"  heuristics: {', '.join(OPPONENTS)}\n"
            "  a mixture of heuristics, one drawn per game: random,patrol:2 (weights after ':')\n"
            f"  shipped trained policies:\n{shipped}\n"
            "  a run folder of hrlctf train (runs/ppo-1), one of its checkpoints (runs/ppo-1/checkpoints/step-*.pt)\n"
            "  or a policy file of hrlctf export (policy.pt)")


def cmd_play(args: argparse.Namespace) -> int:
    """One match of ``--blue`` against ``--red``, saved as an animation."""
    from ..envs.match import play_match
    from ..game.render import save_animation
    from ..players import open_policies

    policies = open_policies(args.blue, args.red)
    cfg = game_for(args, policies)
    if args.max_steps is not None:
        cfg = cfg.replace(max_steps=args.max_steps)
    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"--out {args.out!r} is not allowed; expected a .gif or .mp4 file name")
    check_match_frames(cfg, args.cell, not args.no_obs)
    blue, red = (p.player(cfg, t) for t, p in enumerate(policies))
    result = play_match(cfg, blue, red, seed=args.seed, team_view=None if args.no_obs else 0, cell=args.cell)
    print(result.summary(args.blue, args.red))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        files = save_animation(result.frames, out, fps=args.fps)
    for w in caught:
        print(f"note: {w.message}", file=sys.stderr)
    for f in files:
        print(f"wrote {f} ({len(result.frames)} frames)")
    return 0


def add_maps(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``hrlctf maps``."""
    p = sub.add_parser(
        "maps",
        parents=[parent],
        help="draw the first maps of the map bank and print its statistics",
        description="Draw a sheet of the first N maps of the config's map bank and print bank statistics.",
    )
    p.add_argument("--n", type=opt.int_range(1, MAX_BANK), default=16,
                   help="number of maps to draw, at most the bank's (default: 16)")
    p.add_argument("--out", default="maps.png", help="image file (default: maps.png)")
    p.add_argument("--seed", type=opt.seed, default=None, help="map bank seed (sets map.bank_seed)")
    p.add_argument("--cols", type=opt.int_range(1, MAX_BANK), default=None,
                   help="maps per row (default: about sqrt(n))")
    p.add_argument("--cell", type=opt.int_range(2, MAX_CELL), default=8,
                   help=f"pixels per grid cell, 2 to {MAX_CELL}, as long as the sheet fits in "
                        f"{opt.format_bytes(opt.FRAME_MEMORY_LIMIT)} (default: 8)")
    p.set_defaults(func=cmd_maps)


def stats_lines(stats: dict[str, Any]) -> list[str]:
    """The lines ``hrlctf maps`` prints for :func:`hrlctf.game.maps.map_stats`."""
    s = stats
    lines = [
        f"obstacle cover: mean {s['cover_mean']:.3f}, min {s['cover_min']:.3f}, max {s['cover_max']:.3f}",
        f"free-cell difference between territories: mean {s['free_diff_mean']:.4f}, "
        f"max {s['free_diff_max']:.4f} (fraction of free territory cells)",
    ]
    if "spawn_min" in s:
        lines.append(f"spawn cells per team: min {s['spawn_min']}, mean {s['spawn_mean']:.1f}")
    if "flag_distance_mean" in s:
        lines.append(
            f"flag-to-flag path length: mean {s['flag_distance_mean']:.1f}, min {s['flag_distance_min']}, "
            f"max {s['flag_distance_max']}; maps with disconnected flags: {s.get('flags_disconnected', 0)}"
        )
    if "spawn_distance_diff_mean" in s:
        lines.append(
            "spawn-to-enemy-flag distance difference between teams: "
            f"mean {s['spawn_distance_diff_mean']:.3f}, max {s['spawn_distance_diff_max']:.3f}"
        )
    return lines


def cmd_maps(args: argparse.Namespace) -> int:
    """A sheet of the first ``--n`` maps and the bank's statistics."""
    from PIL import Image

    from ..game.maps import load_bank, map_stats
    from ..game.render import map_sheet

    cfg = game_config(args)
    if args.seed is not None:
        try:
            cfg = apply_overrides(cfg, [f"map.bank_seed={args.seed}"])
        except ConfigError as e:
            raise ValueError(f"--seed {args.seed} is not allowed for the map bank: {e}") from None
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".webp"):
        raise ValueError(f"--out {args.out!r} is not allowed; expected an image file name such as maps.png")
    check_sheet(cfg, args.n, args.cols, args.cell)
    bank = load_bank(cfg.map, min_spawn=min_spawn_cells(cfg))
    sheet = map_sheet(bank, args.n, cols=args.cols, cell=args.cell)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sheet).save(out)
    stats = map_stats(bank)
    shown = min(args.n, len(bank))
    print(
        f"{shown} of {len(bank)} maps ({bank.obstacles.shape[1]}x{bank.obstacles.shape[2]}, {bank.symmetry})"
    )
    for line in stats_lines(stats):
        print(line)
    print(f"wrote {out}")
    return 0


def add_config(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``hrlctf config``."""
    p = sub.add_parser(
        "config",
        parents=[parent],
        help="print the resolved game config as TOML",
        description="Print the resolved game config (preset or file, then --set overrides) as TOML.",
    )
    p.set_defaults(func=cmd_config)


def cmd_config(args: argparse.Namespace) -> int:
    """Print the resolved game config."""
    print(dump_toml(game_config(args)), end="")
    return 0
