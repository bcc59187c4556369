"""The 3D commands: ``sim3d`` (one match on MuJoCo robots, filmed), ``sim3d-eval`` (2D vs 3D win rates),
``sim3d-finetune`` (PPO of a 2D run continued on the robots). A missing MuJoCo (naming the sim3d extra) or GL
backend is one line, exit 1, checked before a command creates anything; the rl extra of ``sim3d-finetune`` is
checked before that (:mod:`hrlctf.cli.extras`, exit 2)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..game.config import GameConfig
from . import options as opt
from .configs import game_for, parse_steps
from .output import write_text_atomically

__all__ = ["add_sim3d", "add_sim3d_eval", "add_sim3d_finetune"]

Subparsers = Any  # argparse's private _SubParsersAction

#: The largest ``--width`` / ``--height`` of a 3D video (MuJoCo renders it offscreen at that size).
MAX_VIDEO_SIDE = 4096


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


def _need_mujoco() -> None:
    from ..sim3d.world import import_mujoco

    try:
        import_mujoco()
    except ImportError as e:
        raise _Sim3DMissing(str(e)) from None


def _sim3d_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--blue", default="astar", help="blue's policy: a heuristic or a run folder (default: astar)")
    p.add_argument("--max-steps", type=opt.int_range(1, 1_000_000, "sets max_steps"), default=None,
                   help="override the config's step limit (decisions, 1 to 1000000)")
    p.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                   help="override a 3D setting, e.g. --sim cell_size=2 --sim gps_noise=0.1 (see docs/sim3d.md)")
    p.add_argument("--red", default="patrol", help="red's policy (default: patrol)")


def _sim3d_setup(args: argparse.Namespace) -> tuple[GameConfig, Any, tuple[Any, Any]]:
    """The game, the 3D settings and the two policies (each read once) of a 3D command."""
    from ..players import open_policies
    from ..sim3d.config import sim_config

    _need_mujoco()
    policies = open_policies(args.blue, args.red)
    cfg = game_for(args, policies)
    if args.max_steps is not None:
        cfg = cfg.replace(max_steps=args.max_steps)
    return cfg, sim_config(args.sim), policies


def add_sim3d(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``hrlctf sim3d``."""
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
    p.add_argument("--seed", type=opt.seed, default=0,
                   help="game seed: the same map and spawns as the 2D game (default: 0)")
    p.add_argument("--out", default="match3d.mp4", help="video file, .mp4 or .gif (default: match3d.mp4)")
    p.add_argument("--no-video", action="store_true", help="do not film (fastest)")
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record every message of the match to MCAP (ROS 2 schemas, CDR; needs the nodes extra)")
    p.add_argument("--camera", default="overhead", help="camera of the main video: overhead (default) or oblique")
    p.add_argument("--uav-video", default=None, metavar="FILE",
                   help="also film a UAV's downward camera into FILE (.mp4 or .gif)")
    p.add_argument("--uav", default=None, metavar="NAME",
                   help="the UAV of --uav-video (default: blue's first, blue_a0)")
    p.add_argument("--width", type=opt.int_range(16, MAX_VIDEO_SIDE), default=480,
                   help=f"video width in pixels, 16 to {MAX_VIDEO_SIDE} (default: 480)")
    p.add_argument("--height", type=opt.int_range(16, MAX_VIDEO_SIDE), default=480,
                   help=f"video height in pixels, 16 to {MAX_VIDEO_SIDE} (default: 480)")
    p.add_argument("--fps", type=opt.number_range(*opt.FPS_RANGE), default=20,
                   help=f"video frames per second, {opt.FPS_RANGE[0]:g} to {opt.FPS_RANGE[1]:g} (default: 20)")
    p.add_argument("--speed", type=opt.number_range(0.0, 1000.0, lo_open=True), default=4,
                   help="simulated seconds per video second, > 0 and <= 1000 (default: 4)")
    p.set_defaults(func=_cmd_sim3d)


@_sim3d_errors
def _cmd_sim3d(args: argparse.Namespace) -> int:
    """``hrlctf sim3d``: one 3D match, filmed."""
    cfg, sim, policies = _sim3d_setup(args)
    from ..envs.match import match_summary
    from ..sim3d.match import MatchVideo, Sim3DMatch

    blue, red = (p.player(cfg, t) for t, p in enumerate(policies))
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
    if args.record is not None:
        from .extras import has_module, install_hint

        if not (has_module("mcap") and has_module("cyclonedds")):
            raise ValueError(f"--record needs the nodes extra: {install_hint('nodes')}")
    match = Sim3DMatch(cfg, blue, red, seed=args.seed, sim=sim, offscreen=(size, size), record=args.record)
    cams = {"overhead", "oblique", *(f"{n}_cam" for n, air in zip(match.world.names, match.world.is_air,
                                                                     strict=True) if air)}
    for v in videos:
        if v.camera not in cams:
            raise ValueError(f"camera {v.camera!r} is not in this world; expected one of {', '.join(sorted(cams))}")
    out = match.run(videos)
    print(match_summary(out.winner, out.reason, out.decisions, out.ground_left, out.kills, args.blue, args.red))
    print(f"simulated {out.sim_time:.1f} s in {out.wall_time:.1f} s: real-time factor {out.real_time_factor:.1f}x; "
          f"planner faults: {out.faults}")
    for v in videos:
        print(f"wrote {v.path} ({v.frames} frames, camera {v.camera})")
    if match.recorder is not None:
        print(f"wrote {args.record} ({match.recorder.messages} messages)")
    return 0


def add_sim3d_eval(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``hrlctf sim3d-eval``."""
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
    p.add_argument("--games", type=opt.int_range(1, 100_000), default=50,
                   help="games in each world, 1 to 100000 (default: 50)")
    p.add_argument("--seed", type=opt.seed, default=0, help="seed of the first game (default: 0)")
    p.add_argument("--out", default=None, metavar="FILE.json", help="also write the rows as JSON")
    p.set_defaults(func=_cmd_sim3d_eval)


@_sim3d_errors
def _cmd_sim3d_eval(args: argparse.Namespace) -> int:
    """``hrlctf sim3d-eval``: 2D and 3D win rates on the same seeds."""
    import json

    cfg, sim, (blue, red) = _sim3d_setup(args)
    from ..sim3d.evaluate import format_markdown, sim_to_sim

    blue.player(cfg, 0)  # fail fast with the list of known policies
    red.player(cfg, 1)

    def progress(i: int, world: str) -> None:
        print(f"  {world} game {i + 1}/{args.games}", file=sys.stderr, end="\r")

    rows = sim_to_sim(cfg, blue, red, args.games, seed=args.seed, sim=sim, progress=progress)
    print(" " * 40, file=sys.stderr, end="\r")
    print(format_markdown(rows, f"{args.blue} (blue) vs {args.red} (red), {args.games} games, seeds {args.seed}.."
                                f"{args.seed + args.games - 1}"))
    if args.out:
        path = write_text_atomically(Path(args.out), json.dumps(rows, indent=2))
        print(f"wrote {path}")
    return 0


def add_sim3d_finetune(sub: Subparsers) -> None:
    """``hrlctf sim3d-finetune``."""
    p = sub.add_parser(
        "sim3d-finetune",
        help="continue PPO training of a 2D-trained run on the simulated robots (3D fine-tuning)",
        description="Fine-tune the network of a 2D run (flat PPO or HC) with PPO in the 3D simulation of its game. "
                    "The result is a normal run folder (play, eval, sim3d-eval take it); rerunning the command on "
                    "an unfinished --out resumes it exactly, a finished one is left as it is.",
        epilog="example: hrlctf sim3d-finetune runs/ppo-1 --steps 2000 --out runs/ppo-1-3d",
    )
    p.add_argument("run", help="the 2D run folder (or checkpoint) to start from")
    p.add_argument("--steps", type=opt.steps, required=True,
                   help="decisions to train, summed over the games, 1 to 1e13 (e.g. 2e3)")
    p.add_argument("--out", required=True, help="run folder of the fine-tuned policy")
    p.add_argument("--num-envs", type=opt.int_range(1, 1 << 16), default=4,
                   help="3D games played at once, 1 to 65536 (default: 4)")
    p.add_argument("--rollout-steps", type=opt.int_range(1, 100_000), default=None,
                   help="decisions per game per update, 1 to 100000 (default: the run's)")
    p.add_argument("--opponents", type=opt.opponent_list(weights=True), default=None,
                   help="comma-separated opponents, each NAME or NAME:WEIGHT (default: the run's)")
    p.add_argument("--seed", type=opt.seed, default=0, help="seed of the fine-tuning run (default: 0)")
    p.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE", help="override a 3D setting")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sim3d_finetune)


@_sim3d_errors
def _cmd_sim3d_finetune(args: argparse.Namespace) -> int:
    """``hrlctf sim3d-finetune``: continue PPO of a 2D run on the robots."""
    from ..sim3d.finetune import finetune

    _need_mujoco()
    steps = parse_steps(args.steps, "2e3")
    opponents = ",".join(args.opponents) if isinstance(args.opponents, tuple) else args.opponents
    out = finetune(args.run, args.out, steps, num_envs=args.num_envs, sim_overrides=args.sim, seed=args.seed,
                   opponents=opponents, progress=not args.no_progress, rollout_steps=args.rollout_steps)
    print(f"fine-tuned {args.run} in 3D for {steps:,} decisions: run folder {out}")
    return 0
