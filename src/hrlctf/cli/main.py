"""The ``hrlctf`` parser (every command's options, from the command modules) and the entry point :func:`main`."""

from __future__ import annotations

import argparse
import os
import sys

from .. import __version__
from ..game.config import ConfigError
from . import evaluation, game, nodes, sim3d, training, vehicle
from .configs import config_parent
from .extras import missing_extra

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hrlctf`` command."""
    parser = argparse.ArgumentParser(
        prog="hrlctf",
        description="Batched grid Capture-the-Flag for multi-agent RL.",
        epilog="Run 'hrlctf COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"hrlctf {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parent = config_parent()
    game.add_play(sub, parent)
    game.add_maps(sub, parent)
    game.add_config(sub, parent)
    training.add_train(sub)
    evaluation.add_eval(sub)
    training.add_library(sub)
    training.add_sweep(sub)
    training.add_export(sub)
    training.add_reproduce(sub)
    sim3d.add_sim3d(sub, parent)
    sim3d.add_sim3d_eval(sub, parent)
    sim3d.add_sim3d_finetune(sub)
    nodes.add_launch(sub)
    nodes.add_hitl(sub)
    nodes.add_node(sub)
    nodes.add_topics(sub)
    nodes.add_echo(sub)
    vehicle.add_vehicle(sub)
    return parser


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
    missing = missing_extra(args.command, args)
    if missing is not None:  # before the command creates anything
        print(f"hrlctf {args.command}: error: {missing}", file=sys.stderr)
        return 2
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:  # hrlctf play ... | head -1: the reader has gone; stop quietly
        _silence_stdout()
        return 0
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


def _silence_stdout() -> None:
    """Point stdout at the null device, so the interpreter's final flush into a closed pipe raises nothing."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a real file (e.g. captured by a test)
        pass
