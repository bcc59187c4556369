"""The ``hrlctf`` command line.

Commands::

    hrlctf play --blue astar --red patrol --seed 0 --out match.gif   # watch two policies play
    hrlctf maps --n 16 --out maps.png                                # a sheet of the map bank
    hrlctf config --preset scouts --set max_steps=100                # the resolved config as TOML
    hrlctf sim3d --blue astar --red patrol --seed 3 --out match3d.mp4   # the same on MuJoCo robots
    hrlctf sim3d-eval --blue astar --red patrol --games 50            # 2D vs 3D win rates (sim-to-sim gap)
    hrlctf --version

Every command takes ``--preset NAME`` (default ``thesis``) or ``--config FILE.toml``, plus any number
of ``--set key=value`` overrides. Bad input (config errors, unknown policies, bad values) prints one
line to stderr and exits with code 2.

Policies for ``play`` are looked up by name through :data:`POLICY_SOURCES`, a list of resolvers;
the built-in one knows the heuristic opponents of :mod:`hrlctf.envs.opponents`. Later sources (e.g.
trained runs such as ``runs/ppo-1``) are added with :func:`register_policy_source`.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from . import __version__
from .game.config import PRESETS, ConfigError, GameConfig, apply_overrides, dump_toml, load_toml, preset
from .game.engine import min_spawn_cells

if TYPE_CHECKING:  # pragma: no cover
    from .game.maps import MapBank
    from .game.state import GameState

__all__ = [
    "main",
    "build_parser",
    "PolicySource",
    "PolicyResolver",
    "POLICY_SOURCES",
    "register_policy_source",
    "known_policies",
    "resolve_policy",
    "resolve_cli_config",
    "play_match",
    "MatchResult",
]

TEAM_NAMES = ("blue", "red")


# --------------------------------------------------------------------------------------------
# Policy sources


class PolicySource(Protocol):
    """What ``play`` needs from a policy: the interface of :class:`hrlctf.envs.opponents.Opponent`.

    ``act`` returns world-frame actions (N, units of its team) int8 for the team it was made for.
    """

    def seed(self, seeds: np.ndarray) -> None: ...

    def reset(self, state: GameState, mask: np.ndarray) -> None: ...

    def act(self, state: GameState) -> np.ndarray: ...


@dataclass(frozen=True)
class PolicyResolver:
    """One kind of policy source.

    ``resolve(name, cfg, team)`` returns a :class:`PolicySource` for ``name`` or None when the name is
    not of this kind; ``names()`` lists the names (or forms, e.g. ``"runs/<run>"``) it accepts and
    ``hint`` says more about them, for error messages.
    """

    kind: str
    resolve: Callable[[str, GameConfig, int], PolicySource | None]
    names: Callable[[], Iterable[str]]
    hint: str = ""


def _heuristic(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A heuristic opponent by name, or a comma-separated mixture (``random,patrol:2``)."""
    from .envs import opponents

    aliases = getattr(opponents, "_ALIASES", {})
    tokens = [t for t in name.split(",") if t.strip()]
    if not tokens:
        return None
    for tok in tokens:
        base = tok.strip().partition(":")[0].strip().lower()
        if aliases.get(base, base) not in opponents.OPPONENTS:
            return None
    return opponents.make_opponent(name, cfg, team)


def _heuristic_names() -> list[str]:
    from .envs.opponents import OPPONENTS

    return list(OPPONENTS)


def _trained(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A trained policy from a run folder (``runs/ppo-1``) or a checkpoint file."""
    path = Path(name)
    if not (path.is_dir() and (path / "checkpoint.pt").exists()) and not (path.is_file() and path.suffix == ".pt"):
        return None
    _need_torch(name)
    from .rl.policy import load_player

    return load_player(path, cfg, team)


def _need_torch(name: str) -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ValueError(f"policy {name!r} is a trained network, which needs PyTorch: pip install -e '.[rl]'") from None


def _pretrained_names() -> list[str]:
    from .rl.pretrained import PRETRAINED

    return list(PRETRAINED)


def _pretrained(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A policy shipped with hrlctf (``hrl``, ``hrl-fixed``, ``ppo``; needs the ``rl`` extra)."""
    if name not in _pretrained_names() or Path(name).exists():
        return None
    _need_torch(name)
    from .rl.policy import load_player
    from .rl.pretrained import pretrained_path

    return load_player(pretrained_path(name), cfg, team)


def policy_path(name: str) -> Path | None:
    """The policy file behind ``name`` when it is a trained policy (a run folder, a ``.pt`` file or a shipped
    policy's name), else ``None`` (a heuristic)."""
    path = Path(name)
    if (path.is_dir() and (path / "checkpoint.pt").exists()) or (path.is_file() and path.suffix == ".pt"):
        return path
    if name in _pretrained_names():
        from .rl.pretrained import pretrained_path

        return pretrained_path(name)
    return None


#: Resolvers tried in order by :func:`resolve_policy`.
POLICY_SOURCES: list[PolicyResolver] = [
    PolicyResolver(
        "heuristic", _heuristic, _heuristic_names, hint="or a comma-separated mixture such as random,patrol:2"
    ),
    PolicyResolver("pretrained", _pretrained, _pretrained_names, hint="(shipped: hrl, hrl-fixed, ppo)"),
    PolicyResolver("trained", _trained, lambda: ["runs/<run>"], hint="or a run folder / checkpoint.pt of hrlctf train"),
]


def register_policy_source(resolver: PolicyResolver, first: bool = False) -> None:
    """Add a kind of policy source (e.g. trained runs); ``first`` makes it win over earlier ones."""
    if first:
        POLICY_SOURCES.insert(0, resolver)
    else:
        POLICY_SOURCES.append(resolver)


def known_policies() -> list[str]:
    """All policy names (or name forms) the registered sources accept."""
    out: list[str] = []
    for r in POLICY_SOURCES:
        out += [n for n in r.names() if n not in out]
    return out


def resolve_policy(name: str, cfg: GameConfig, team: int) -> PolicySource:
    """The policy called ``name`` playing ``team`` (0 blue, 1 red) under ``cfg``.

    Raises ``ValueError`` listing the known names when no source knows ``name``.
    """
    for r in POLICY_SOURCES:
        p = r.resolve(name, cfg, team)
        if p is not None:
            return p
    known = ", ".join(known_policies()) + "".join(f" ({r.hint})" for r in POLICY_SOURCES if r.hint)
    raise ValueError(f"unknown policy {name!r} for --{TEAM_NAMES[team]}; known policies: {known}")


# --------------------------------------------------------------------------------------------
# Config


def resolve_cli_config(
    preset_name: str | None = None, config: str | None = None, overrides: Iterable[str] = ()
) -> GameConfig:
    """The config from ``--preset`` (default ``thesis``) or ``--config FILE``, then ``--set`` overrides."""
    if config is not None:
        if preset_name is not None:
            raise ValueError("give either --preset or --config, not both")
        cfg = load_toml(config)
    else:
        cfg = preset(preset_name or "thesis")
    overrides = list(overrides)
    return apply_overrides(cfg, overrides) if overrides else cfg


def _args_config(args: argparse.Namespace) -> GameConfig:
    return resolve_cli_config(args.preset, args.config, args.set or ())


# --------------------------------------------------------------------------------------------
# play


@dataclass
class MatchResult:
    """The outcome of :func:`play_match`."""

    winner: int  # 0 blue, 1 red, 2 draw
    reason: str  # "capture", "elimination" or "time limit"
    steps: int
    ground_left: tuple[int, int]  # alive ground units of blue and red at the end
    kills: tuple[int, int]  # enemy units killed by blue and by red
    frames: list[np.ndarray]

    def summary(self, blue: str, red: str) -> str:
        """One line, e.g.

        ``blue (astar) won by capture at step 37 — 3 blue and 1 red ground units left; kills: blue 3, red 1``.
        """
        names = (blue, red)
        if self.winner in (0, 1):
            head = (
                f"{TEAM_NAMES[self.winner]} ({names[self.winner]}) won by {self.reason} at step {self.steps}"
            )
        else:
            head = f"draw ({blue} vs {red}) by {self.reason} at step {self.steps}"
        b, r = self.ground_left
        return (
            f"{head} — {b} blue and {r} red ground units left; "
            f"kills: blue {self.kills[0]}, red {self.kills[1]}"
        )


def _policy_seed(seed: int, team: int) -> np.ndarray:
    """Independent (N=1,) int64 seeds for the two sides of a match."""
    s = np.random.SeedSequence([seed, 1 + team]).generate_state(1, np.uint64)[0] >> np.uint64(2)
    return np.array([int(s)], np.int64)


def play_match(
    cfg: GameConfig,
    blue: PolicySource,
    red: PolicySource,
    seed: int = 0,
    render: bool = True,
    team_view: int | None = 0,
    cell: int = 24,
) -> MatchResult:
    """Play one game of ``blue`` against ``red`` on an :class:`~hrlctf.game.engine.Engine` (N = 1).

    With ``render``, every state (the initial one and one per step) is drawn with
    :func:`~hrlctf.game.render.render_frame` (``team_view``'s observation beside the map).
    """
    from .game.engine import Engine
    from .game.render import render_frame
    from .game.state import REASONS

    if seed < 0:
        raise ValueError(f"seed = {seed} is not allowed; expected an integer >= 0")
    engine = Engine(cfg)
    state = engine.new_state(1, seeds=seed)
    lay = state.layout
    sides = (lay.team_slice(0), lay.team_slice(1))
    policies = (blue, red)
    mask = np.ones(1, np.bool_)
    for t, p in enumerate(policies):
        p.seed(_policy_seed(seed, t))
        p.reset(state, mask)
    actions = np.zeros((1, lay.n_units), np.int8)
    frames = [render_frame(state, 0, team_view, cfg, cell)] if render else []
    kills = [0, 0]
    for _ in range(cfg.max_steps + 1):
        if state.done[0]:
            break
        for t, p in enumerate(policies):
            a = np.asarray(p.act(state))
            n_side = sides[t].stop - sides[t].start
            if a.shape != (1, n_side):
                raise ValueError(
                    f"the {TEAM_NAMES[t]} policy returned actions of shape {a.shape}; expected (1, {n_side})"
                )
            actions[:, sides[t]] = a
        res = engine.step(state, actions)
        kills[0] += int(res.died[0, sides[1]].sum())
        kills[1] += int(res.died[0, sides[0]].sum())
        if render:
            frames.append(render_frame(state, 0, team_view, cfg, cell, events=res))
    ground = state.alive[0] & ~lay.is_air
    return MatchResult(
        winner=int(state.winner[0]),
        reason=REASONS[int(state.reason[0])],
        steps=int(state.t[0]),
        ground_left=(int(ground[sides[0]].sum()), int(ground[sides[1]].sum())),
        kills=(kills[0], kills[1]),
        frames=frames,
    )


def _policy_game(names: Iterable[str]) -> GameConfig | None:
    """The training game of the first trained policy among ``names`` (None: all are heuristics)."""
    for name in names:
        path = policy_path(name)
        if path is not None:
            _need_torch(name)
            from .rl.policy import load_player

            return load_player(path, None, 0).train_cfg.game
    return None


def _game_for(args: argparse.Namespace, names: Iterable[str]) -> GameConfig:
    """``--preset`` / ``--config`` when given; otherwise the game a trained policy among ``names`` was trained
    on (its field size and units are what it can play), else the thesis preset; then ``--set``."""
    if args.preset is None and args.config is None:
        g = _policy_game(names)
        if g is not None:
            return apply_overrides(g, list(args.set or ()))
    return _args_config(args)


def _cmd_play(args: argparse.Namespace) -> int:
    from .game.render import save_animation

    cfg = _game_for(args, (args.blue, args.red))
    if args.max_steps is not None:
        cfg = cfg.replace(max_steps=args.max_steps)
    if args.fps <= 0:
        raise ValueError(f"--fps {args.fps} is not allowed; expected a number > 0")
    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"--out {args.out!r} is not allowed; expected a .gif or .mp4 file name")
    blue = resolve_policy(args.blue, cfg, 0)
    red = resolve_policy(args.red, cfg, 1)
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


# --------------------------------------------------------------------------------------------
# maps


def _simple_stats(bank: MapBank) -> dict[str, Any]:
    m = len(bank.obstacles)
    cover = bank.obstacles.reshape(m, -1).mean(axis=1)
    free = bank.obstacles == 0
    fb = (free & (bank.territory == 0)).sum(axis=(1, 2))
    fr = (free & (bank.territory == 1)).sum(axis=(1, 2))
    diff = np.abs(fb - fr) / np.maximum(1, fb + fr)
    return {
        "n_maps": m,
        "cover_mean": float(cover.mean()),
        "cover_min": float(cover.min()),
        "cover_max": float(cover.max()),
        "free_diff_mean": float(diff.mean()),
        "free_diff_max": float(diff.max()),
    }


def _stats_lines(stats: dict[str, Any]) -> list[str]:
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


def _cmd_maps(args: argparse.Namespace) -> int:
    from PIL import Image

    from .game import maps as maps_mod
    from .game.render import map_sheet

    cfg = _args_config(args)
    if args.seed is not None:
        cfg = apply_overrides(cfg, [f"map.bank_seed={args.seed}"])
    if args.n < 1:
        raise ValueError(f"--n {args.n} is not allowed; expected at least 1 map")
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".webp"):
        raise ValueError(f"--out {args.out!r} is not allowed; expected an image file name such as maps.png")
    bank = maps_mod.load_bank(cfg.map, min_spawn=min_spawn_cells(cfg))
    sheet = map_sheet(bank, args.n, cols=args.cols, cell=args.cell)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sheet).save(out)
    stats_fn = getattr(maps_mod, "map_stats", None)
    stats = stats_fn(bank) if stats_fn is not None else _simple_stats(bank)
    shown = min(args.n, len(bank))
    print(
        f"{shown} of {len(bank)} maps ({bank.obstacles.shape[1]}x{bank.obstacles.shape[2]}, {bank.symmetry})"
    )
    for line in _stats_lines(stats):
        print(line)
    print(f"wrote {out}")
    return 0


# --------------------------------------------------------------------------------------------
# config


def _cmd_config(args: argparse.Namespace) -> int:
    print(dump_toml(_args_config(args)), end="")
    return 0


# --------------------------------------------------------------------------------------------
# Parser and entry point


def _config_parent() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("game config")
    ex = g.add_mutually_exclusive_group()
    ex.add_argument(
        "--preset", choices=list(PRESETS), default=None, help="start from a preset (default: thesis)"
    )
    ex.add_argument("--config", metavar="FILE.toml", default=None, help="start from a TOML config file")
    g.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="override a config value, e.g. --set max_steps=100 --set red.n_ground=3 (repeatable)",
    )
    return p


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hrlctf`` command."""
    parser = argparse.ArgumentParser(
        prog="hrlctf",
        description="Batched grid Capture-the-Flag for multi-agent RL.",
        epilog="Run 'hrlctf COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"hrlctf {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parent = _config_parent()

    p = sub.add_parser(
        "play",
        parents=[parent],
        help="play one match of two policies and save it as a GIF",
        description="Play one match of two policies (heuristic opponents by name) and save it as a GIF.",
        epilog="example: hrlctf play --blue astar --red patrol --seed 0 --out match.gif",
    )
    p.add_argument("--blue", default="astar", help="blue's policy (default: astar)")
    p.add_argument("--red", default="patrol", help="red's policy (default: patrol)")
    p.add_argument("--seed", type=int, default=0, help="game seed (default: 0)")
    p.add_argument("--out", default="match.gif", help="animation file, .gif or .mp4 (default: match.gif)")
    p.add_argument("--fps", type=float, default=4, help="frames per second (default: 4)")
    p.add_argument("--max-steps", type=int, default=None, help="override the config's step limit")
    p.add_argument("--cell", type=int, default=24, help="pixels per grid cell (default: 24)")
    p.add_argument("--no-obs", action="store_true", help="do not draw blue's observation beside the map")
    p.set_defaults(func=_cmd_play)

    p = sub.add_parser(
        "maps",
        parents=[parent],
        help="draw the first maps of the map bank and print its statistics",
        description="Draw a sheet of the first N maps of the config's map bank and print bank statistics.",
    )
    p.add_argument("--n", type=int, default=16, help="number of maps to draw (default: 16)")
    p.add_argument("--out", default="maps.png", help="image file (default: maps.png)")
    p.add_argument("--seed", type=int, default=None, help="map bank seed (sets map.bank_seed)")
    p.add_argument("--cols", type=int, default=None, help="maps per row (default: about sqrt(n))")
    p.add_argument("--cell", type=int, default=8, help="pixels per grid cell (default: 8)")
    p.set_defaults(func=_cmd_maps)

    p = sub.add_parser(
        "config",
        parents=[parent],
        help="print the resolved game config as TOML",
        description="Print the resolved game config (preset or file, then --set overrides) as TOML.",
    )
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser(
        "train",
        help="train a PPO policy (needs the rl extra: pip install -e '.[rl]')",
        description="Train PPO for the blue team against heuristic opponents; writes a run folder.",
        epilog="example: hrlctf train --preset thesis --steps 5e6 --out runs/ppo-1",
    )
    p.add_argument("--preset", default=None, help="training preset: thesis (default), thesis-net, thesis-tuned, "
                                                  "thesis-kickstart, tiny, sub-attack, sub-scout, sub-defend "
                                                  "(Table 4.1's sub-policies)")
    p.add_argument("--config", default=None, help="a training config TOML file (may start with preset = ...)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. ppo.lr=1e-4 or game.max_steps=100 (repeatable)")
    p.add_argument("--steps", default=None, help="total game steps, e.g. 5e6 (sets total_steps)")
    p.add_argument("--out", default="runs/ppo-1", help="run folder (default: runs/ppo-1)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser(
        "eval",
        help="evaluate a trained policy against heuristics (win/draw/loss with 95%% intervals)",
        description="Play --games games against each opponent; print and write eval.md / eval.json "
        "(eval-deterministic.md / .json with --deterministic).",
        epilog="example: hrlctf eval runs/ppo-1 --opponents random,patrol,astar,defend,roomba --games 500",
    )
    p.add_argument("run", help="run folder, checkpoint or policy file, or a shipped policy: hrl, hrl-fixed, ppo")
    p.add_argument("--opponents", default="random,patrol,astar,defend,roomba", help="comma-separated names")
    p.add_argument("--games", type=int, default=500, help="games per opponent (default: 500)")
    p.add_argument("--seed", type=int, default=10_000, help="seed of the first game (default: 10000)")
    p.add_argument("--deterministic", action="store_true",
                   help="take the most likely action instead of sampling (writes eval-deterministic.*)")
    p.add_argument("--out", default=None, help="folder for eval.md / eval.json (default: the run folder)")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser(
        "library",
        help="bundle trained sub-policy runs into a sub-policy library for the hierarchical controller",
        description="Read the named sub-policy runs (checkpoints with their game, sub-reward, network and steps) and "
                    "write one library file; train an HC over it with --set hc.library=FILE.",
        epilog="example: hrlctf library attack=runs/attack scout=runs/scout defend=runs/defend --out lib.pt",
    )
    p.add_argument("runs", nargs="+", metavar="NAME=RUN", help="a sub-policy name and its run folder (repeatable)")
    p.add_argument("--out", default="subpolicies.pt", help="library file (default: subpolicies.pt)")
    p.set_defaults(func=_cmd_library)

    p = sub.add_parser(
        "sweep",
        help="a full-factorial hyperparameter sweep with heat maps of win rate and training time (Figure 4.3)",
        description="Train one run per combination of the --grid values for the same budget and write sweep.csv, "
                    "sweep.json and, for two keys, fig4_3_sweep.png. Defaults: the thesis's factorials, "
                    "ppo.minibatch x ppo.lr (--method ppo) or hc.c_floor (c_max) x hc.c_delta (--method hc, "
                    "needs --set hc.library=FILE). Finished runs are skipped on a rerun.",
        epilog="example: hrlctf sweep --method ppo --steps 2e5 --out runs/sweep-ppo",
    )
    p.add_argument("--method", choices=["ppo", "hc"], default="ppo", help="which default grid (default: ppo)")
    p.add_argument("--preset", default=None, help="training preset of the base config (default: thesis)")
    p.add_argument("--config", default=None, help="a training config TOML file for the base config")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override the base config")
    p.add_argument("--steps", default=None, help="game steps per run (e.g. 2e5)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept key and its values (repeatable; default: the method's factorial)")
    p.add_argument("--window", type=int, default=64, help="episodes of the moving win rate (default: 64)")
    p.add_argument("--target", type=float, default=0.5, help="win rate that counts as trained (default: 0.5)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default: 1)")
    p.add_argument("--backend", default="local", help="local (default) or ray")
    p.add_argument("--address", default="", help="Ray cluster address for --backend ray")
    p.add_argument("--out", default="runs/sweep", help="output folder (default: runs/sweep)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser(
        "export",
        help="strip a run to a small policy file for playing (network, config, an HC's sub-policies)",
        description="Write the playable part of a run (training config, network, an HC's embedded sub-policy "
                    "library, and its step counts) to one file that play, eval and sim3d read like a run folder.",
        epilog="example: hrlctf export runs/ppo-1 --out ppo-1.pt",
    )
    p.add_argument("run", help="run folder or checkpoint file")
    p.add_argument("--out", required=True, help="policy file to write (.pt)")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser(
        "reproduce",
        help="the thesis's adaptation experiment end to end: sub-policies, HCs, PPO, 8 targets, Table 4.2",
        description="Train the sub-policies, the confidence and fixed-step HCs and flat PPO in the source game, adapt "
                    "each online to the target games, and write Table 4.2 (report/table.md, .csv, report.json). "
                    "Finished runs are skipped, so rerunning the command resumes an interrupted reproduction.",
        epilog="example: hrlctf reproduce --scale quick --out runs/reproduce",
    )
    p.add_argument("--scale", default="quick", help="tiny (minutes, tests), quick (2-core CPU), paper (thesis budgets)")
    p.add_argument("--out", default="runs/reproduce", help="output folder (default: runs/reproduce)")
    p.add_argument("--targets", default=None, help="comma-separated subset of the 8 targets (default: all)")
    p.add_argument("--methods", default=None,
                   help="comma-separated subset of confidence,fixed,ppo,confidence-ft (default: confidence,fixed,ppo; "
                        "confidence-ft: the confidence HC adapted with its sub-policies fine-tuned)")
    p.add_argument("--replicates", type=int, default=None, help="replicates per method and target")
    p.add_argument("--backend", default="local", help="local (default) or ray")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local backend (default: the scale's; quick: 2)")
    p.add_argument("--address", default="", help="Ray cluster address for --backend ray (default: a local Ray)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser(
        "sim3d",
        parents=[parent],
        help="play one match on simulated robots (MuJoCo 3D physics) and film it",
        description="Play one match of two policies on MuJoCo robots (rovers and quadrotors) driven by the planner, "
                    "the CTF emulator and the robot controllers; write an overhead video and print the outcome and "
                    "the real-time factor. Needs the sim3d extra: pip install -e '.[sim3d]'.",
        epilog="example: hrlctf sim3d --blue astar --red patrol --seed 3 --out match3d.mp4",
    )
    _sim3d_common(p)
    p.add_argument("--red", default="patrol", help="red's policy (default: patrol)")
    p.add_argument("--seed", type=int, default=0, help="game seed: the same map and spawns as the 2D game (default: 0)")
    p.add_argument("--out", default="match3d.mp4", help="video file, .mp4 or .gif (default: match3d.mp4)")
    p.add_argument("--no-video", action="store_true", help="do not film (fastest)")
    p.add_argument("--camera", default="overhead", help="camera of the main video: overhead (default) or oblique")
    p.add_argument("--uav-video", default=None, metavar="FILE",
                   help="also film a UAV's downward camera into FILE (.mp4 or .gif)")
    p.add_argument("--uav", default=None, metavar="NAME",
                   help="the UAV of --uav-video (default: blue's first, blue_a0)")
    p.add_argument("--width", type=int, default=480, help="video width in pixels (default: 480)")
    p.add_argument("--height", type=int, default=480, help="video height in pixels (default: 480)")
    p.add_argument("--fps", type=float, default=20, help="video frames per second (default: 20)")
    p.add_argument("--speed", type=float, default=4, help="simulated seconds per video second (default: 4)")
    p.set_defaults(func=_cmd_sim3d)

    p = sub.add_parser(
        "sim3d-eval",
        parents=[parent],
        help="win rates of a policy in 2D and in 3D on the same seeds (the sim-to-sim gap)",
        description="Play --games games of --blue against --red in the 2D game and on the simulated robots, game i "
                    "on seed --seed + i in both (the same map and spawns), and print the win/draw/loss rates side by "
                    "side with Wilson 95%% intervals.",
        epilog="example: hrlctf sim3d-eval --blue astar --red patrol --games 50",
    )
    _sim3d_common(p)
    p.add_argument("--red", default="patrol", help="red's policy (default: patrol)")
    p.add_argument("--games", type=int, default=50, help="games in each world (default: 50)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first game (default: 0)")
    p.add_argument("--out", default=None, metavar="FILE.json", help="also write the rows as JSON")
    p.set_defaults(func=_cmd_sim3d_eval)

    p = sub.add_parser(
        "sim3d-finetune",
        help="continue PPO training of a 2D-trained run on the simulated robots (3D fine-tuning)",
        description="Fine-tune the network of a 2D run (flat PPO or HC) with PPO in the 3D simulation of its game. "
                    "The result is a normal run folder (play, eval, sim3d-eval take it); rerunning the command on "
                    "an unfinished --out resumes it exactly, a finished one is left as it is.",
        epilog="example: hrlctf sim3d-finetune runs/ppo-1 --steps 2000 --out runs/ppo-1-3d",
    )
    p.add_argument("run", help="the 2D run folder (or checkpoint) to start from")
    p.add_argument("--steps", required=True, help="decisions to train, summed over the games (e.g. 2e3)")
    p.add_argument("--out", required=True, help="run folder of the fine-tuned policy")
    p.add_argument("--num-envs", type=int, default=4, help="3D games played at once (default: 4)")
    p.add_argument("--rollout-steps", type=int, default=None, help="decisions per game per update (default: the run's)")
    p.add_argument("--opponents", default=None, help="comma-separated opponents (default: the run's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fine-tuning run (default: 0)")
    p.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE", help="override a 3D setting")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_sim3d_errors(_cmd_sim3d_finetune))
    return parser


def _sim3d_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--blue", default="astar", help="blue's policy: a heuristic or a run folder (default: astar)")
    p.add_argument("--max-steps", type=int, default=None, help="override the config's step limit (decisions)")
    p.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                   help="override a 3D setting, e.g. --sim cell_size=2 --sim gps_noise=0.1 (see docs/sim3d.md)")


def _train_config(args: argparse.Namespace) -> Any:
    from .rl.config import TrainConfig, train_preset

    if args.config is not None:
        if args.preset is not None:
            raise ValueError("give either --preset or --config, not both")
        cfg = load_toml(args.config, base=TrainConfig(), presets=train_preset)
    else:
        cfg = train_preset(args.preset or "thesis")
    overrides = list(args.set)
    if args.steps is not None:
        try:
            steps = int(float(args.steps))
        except ValueError:
            raise ValueError(f"--steps {args.steps!r} is not allowed; expected a number such as 5e6") from None
        overrides.append(f"total_steps={steps}")
    return apply_overrides(cfg, overrides) if overrides else cfg


def _cmd_train(args: argparse.Namespace) -> int:
    from .rl.trainer import Trainer

    out = Path(args.out)
    if args.resume:
        if args.set or args.config or args.preset:
            raise ValueError("--resume continues with the run's saved config; drop --preset/--config/--set")
        tr = Trainer.resume(out)
        if args.steps is not None:
            from dataclasses import replace

            tr.cfg = replace(tr.cfg, total_steps=int(float(args.steps)))
            (out / "config.toml").write_text(dump_toml(tr.cfg))  # the run's saved config stays the truth
        print(f"resuming {out} at step {tr.global_step:,} (iteration {tr.iteration})")
    else:
        if (out / "checkpoint.pt").exists():
            raise ValueError(f"{out} already holds a run; use --resume to continue it or another --out")
        cfg = _train_config(args)
        tr = Trainer(cfg, out)
        print(f"training into {out}: {cfg.total_steps:,} steps, net {cfg.net.preset}, "
              f"opponents {', '.join(cfg.opponents)}, device {tr.device}{' (bf16)' if tr.bf16 else ''}")
    rows = tr.train(progress=not args.no_progress)
    if rows:
        last = rows[-1]
        print(f"done: step {tr.global_step:,}, iteration {tr.iteration}, last win rate {last['win_rate']:.3f}, "
              f"{last['agent_samples_per_s']:,.0f} agent samples/s; checkpoint {out / 'checkpoint.pt'}")
    return 0


def _cmd_library(args: argparse.Namespace) -> int:
    from .rl.hierarchy import SubPolicyLibrary

    runs: dict[str, str] = {}
    for item in args.runs:
        name, sep, run = item.partition("=")
        if not sep or not name or not run:
            raise ValueError(f"{item!r} is not allowed; expected NAME=RUN_FOLDER, e.g. attack=runs/attack")
        if name in runs:
            raise ValueError(f"sub-policy {name!r} is given twice")
        runs[name] = run
    lib = SubPolicyLibrary.from_runs(runs)
    path = lib.save(args.out)
    for name, meta in zip(lib.names, lib.meta, strict=True):
        g = meta["game"]
        print(f"  {name}: {g['blue']['n_ground']} v {g['red']['n_ground']} against {', '.join(meta['opponents'])}, "
              f"sub-reward {meta['sub_reward'] or 'env'}, {meta['steps']:,} steps")
    print(f"wrote {path} ({len(lib)} sub-policies, observations {lib.obs_shape})")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .experiments.sweep import DEFAULT_GRIDS, parse_grid, sweep

    base = _train_config(args)
    if args.method == "hc" and not base.hc.enabled:
        raise ValueError("--method hc sweeps a hierarchical controller: give its sub-policies with "
                         "--set hc.library=FILE (from hrlctf library)")
    grid = parse_grid(args.grid) if args.grid else DEFAULT_GRIDS[args.method]
    rows = sweep(base, grid, args.out, window=args.window, target=args.target, backend=args.backend,
                 workers=args.workers, address=args.address)
    print((Path(args.out) / "sweep.csv").read_text())
    best = max(rows, key=lambda r: r["win_rate"])
    print(f"best win rate {best['win_rate']:.3f} with {', '.join(f'{k}={v}' for k, v in best['combo'].items())}; "
          f"results in {args.out}")
    return 0


def _cmd_sim3d_finetune(args: argparse.Namespace) -> int:
    from .sim3d.finetune import finetune
    from .sim3d.world import import_mujoco

    try:
        import_mujoco()
    except ImportError as e:
        raise _Sim3DMissing(str(e)) from None
    try:
        steps = int(float(args.steps))
    except ValueError:
        raise ValueError(f"--steps {args.steps!r} is not allowed; expected a number such as 2e3") from None
    out = finetune(args.run, args.out, steps, num_envs=args.num_envs, sim_overrides=args.sim, seed=args.seed,
                   opponents=args.opponents, progress=not args.no_progress, rollout_steps=args.rollout_steps)
    print(f"fine-tuned {args.run} in 3D for {steps:,} decisions: run folder {out}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .rl.pretrained import export_policy

    path = export_policy(args.run, args.out, source=args.run)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .experiments.reproduce import reproduce as run_reproduction
    from .experiments.reproduce import scale_config

    over: dict[str, Any] = {"backend": args.backend, "ray_address": args.address}
    if args.targets:
        over["targets"] = tuple(t.strip() for t in args.targets.split(",") if t.strip())
    if args.methods:
        over["methods"] = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    if args.workers is not None:
        over["workers"] = args.workers
    if args.replicates is not None:
        over["replicates"] = args.replicates
        over["source_replicates"] = min(args.replicates, _scale_source_replicates(args.scale))
    cfg = scale_config(args.scale, **over)
    rep = run_reproduction(cfg, args.out)
    print((Path(args.out) / "report" / "table.md").read_text())
    print(f"done in {rep['minutes']:.1f} min; report in {Path(args.out) / 'report'}")
    return 0


def _scale_source_replicates(scale: str) -> int:
    from .experiments.reproduce import SCALES

    return SCALES[scale].source_replicates if scale in SCALES else 1


def _cmd_eval(args: argparse.Namespace) -> int:
    from .rl.evaluate import evaluate, format_markdown, write_report
    from .rl.policy import load_player, run_checkpoint_path

    names = [n.strip() for n in args.opponents.split(",") if n.strip()]
    if args.games < 1:
        raise ValueError(f"--games {args.games} is not allowed; expected at least 1")
    shipped = args.run in _pretrained_names() and not Path(args.run).exists()
    args.run = str(policy_path(args.run) or args.run)  # a shipped policy's name (hrl, ppo, ...) works too
    probe = load_player(args.run, None, 0, args.deterministic)
    team = 0 if probe.train_cfg.team == "blue" else 1
    cfg = probe.train_cfg.game

    def make(c: GameConfig, t: int) -> Any:
        return load_player(args.run, c, t, args.deterministic)

    rows = evaluate(make, cfg, names, args.games, team=team, seed=args.seed)
    title = f"{args.run} vs heuristics ({args.games} games each{', most likely actions' if args.deterministic else ''})"
    print(format_markdown(rows, title))
    out = Path(args.out) if args.out else (Path(f"eval-{Path(args.run).stem}") if shipped
                                           else run_checkpoint_path(args.run).parent)
    for f in write_report(rows, out, title, stem="eval-deterministic" if args.deterministic else "eval"):
        print(f"wrote {f}")
    return 0


def _sim3d_setup(args: argparse.Namespace) -> tuple[GameConfig, Any]:
    from .sim3d.config import sim_config
    from .sim3d.world import import_mujoco

    try:
        import_mujoco()
    except ImportError as e:
        raise _Sim3DMissing(str(e)) from None
    cfg = _game_for(args, (args.blue, args.red))
    if args.max_steps is not None:
        cfg = cfg.replace(max_steps=args.max_steps)
    return cfg, sim_config(args.sim)


class _Sim3DMissing(Exception):
    """MuJoCo is not installed."""


def _sim3d_errors(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Report a missing MuJoCo or GL backend as one line (exit 1) instead of a traceback."""

    def wrapped(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except _Sim3DMissing as e:
            print(f"hrlctf {args.command}: error: {e}", file=sys.stderr)
            return 1
        except RuntimeError as e:
            if type(e).__name__ != "RenderError":
                raise
            print(f"hrlctf {args.command}: error: {e}", file=sys.stderr)
            return 1

    wrapped.__doc__ = fn.__doc__
    return wrapped


@_sim3d_errors
def _cmd_sim3d(args: argparse.Namespace) -> int:
    """``hrlctf sim3d``: one 3D match, filmed."""
    cfg, sim = _sim3d_setup(args)
    from .sim3d.match import MatchVideo, Sim3DMatch

    if args.seed < 0:
        raise ValueError(f"--seed {args.seed} is not allowed; expected an integer >= 0")
    blue = resolve_policy(args.blue, cfg, 0)
    red = resolve_policy(args.red, cfg, 1)
    videos = []
    if not args.no_video:
        videos.append(MatchVideo(args.out, args.camera, args.width, args.height, args.fps, args.speed))
    if args.uav_video is not None:
        if args.no_video:
            raise ValueError("--uav-video needs video: drop --no-video")
        uav = args.uav or "blue_a0"
        videos.append(MatchVideo(args.uav_video, f"{uav}_cam", args.width, args.height, args.fps, args.speed,
                                 hud=False))
    size = max([1280] + [max(v.width, v.height) for v in videos])
    match = Sim3DMatch(cfg, blue, red, seed=args.seed, sim=sim, offscreen=(size, size))
    cams = {"overhead", "oblique", *(f"{n}_cam" for n, air in zip(match.world.names, match.world.is_air,
                                                                     strict=True) if air)}
    for v in videos:
        if v.camera not in cams:
            raise ValueError(f"camera {v.camera!r} is not in this world; expected one of {', '.join(sorted(cams))}")
    out = match.run(videos)
    names = (args.blue, args.red)
    if out.winner in (0, 1):
        head = f"{TEAM_NAMES[out.winner]} ({names[out.winner]}) won by {out.reason} at step {out.decisions}"
    else:
        head = f"draw ({args.blue} vs {args.red}) by {out.reason} at step {out.decisions}"
    b, r = out.ground_left
    print(f"{head} — {b} blue and {r} red ground units left; kills: blue {out.kills[0]}, red {out.kills[1]}")
    print(f"simulated {out.sim_time:.1f} s in {out.wall_time:.1f} s: real-time factor {out.real_time_factor:.1f}x; "
          f"planner faults: {out.faults}")
    for v in videos:
        print(f"wrote {v.path} ({v.frames} frames, camera {v.camera})")
    return 0


@_sim3d_errors
def _cmd_sim3d_eval(args: argparse.Namespace) -> int:
    """``hrlctf sim3d-eval``: 2D and 3D win rates on the same seeds."""
    import json

    cfg, sim = _sim3d_setup(args)
    from .sim3d.evaluate import format_markdown, sim_to_sim

    if args.games < 1:
        raise ValueError(f"--games {args.games} is not allowed; expected at least 1")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed} is not allowed; expected an integer >= 0")
    resolve_policy(args.blue, cfg, 0)  # fail fast with the list of known policies
    resolve_policy(args.red, cfg, 1)

    def make(name: str) -> Callable[[GameConfig, int], Any]:
        return lambda c, t: resolve_policy(name, c, t)

    def progress(i: int, world: str) -> None:
        print(f"  {world} game {i + 1}/{args.games}", file=sys.stderr, end="\r")

    rows = sim_to_sim(cfg, make(args.blue), make(args.red), args.games, seed=args.seed, sim=sim, progress=progress)
    print(" " * 40, file=sys.stderr, end="\r")
    print(format_markdown(rows, f"{args.blue} (blue) vs {args.red} (red), {args.games} games, seeds {args.seed}.."
                                f"{args.seed + args.games - 1}"))
    if args.out:
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rows, indent=2))
        print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the ``hrlctf`` command with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors (argparse prints them)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except (ConfigError, ValueError) as e:
        msg = " ".join(str(e).split("\n"))
        print(f"hrlctf {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"hrlctf {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
