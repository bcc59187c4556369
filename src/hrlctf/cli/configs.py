"""The command line's one config loader: ``--preset`` / ``--config`` / ``--set`` (and ``--steps``) into a config.

Game commands read a :class:`~hrlctf.game.config.GameConfig`, training commands a
:class:`~hrlctf.rl.config.TrainConfig`, both through :func:`hrlctf.envs.config.load_config`; commands that play
trained policies default to the game those were trained on (:func:`game_for`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from ..envs.config import load_config
from ..game.config import PRESETS, GameConfig, apply_overrides

if TYPE_CHECKING:  # pragma: no cover
    from ..players import Policy

__all__ = ["config_parent", "resolve_cli_config", "game_config", "train_config", "game_for", "parse_steps"]


def config_parent() -> argparse.ArgumentParser:
    """The ``game config`` options shared by the game commands (a parent parser)."""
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


def parse_steps(text: str | int, example: str) -> int:
    """A ``--steps`` value (``5e6``, ``2000``; a finite number from 1 to 1e13, a fraction rounded up) as an int;
    ``ValueError`` naming ``--steps`` and ``example`` otherwise (:func:`hrlctf.cli.options.steps`)."""
    from .options import steps

    try:
        return steps(text)
    except argparse.ArgumentTypeError:
        raise ValueError(f"--steps {str(text)!r} is not allowed; expected a finite number of steps from 1 to 1e13, "
                         f"such as {example}") from None


def _one_source(preset_name: str | None, config: str | None) -> None:
    if config is not None and preset_name is not None:
        raise ValueError("give either --preset or --config, not both")


def resolve_cli_config(
    preset_name: str | None = None, config: str | None = None, overrides: Iterable[str] = ()
) -> GameConfig:
    """The config from ``--preset`` (default ``thesis``) or ``--config FILE``, then ``--set`` overrides."""
    _one_source(preset_name, config)
    return load_config(preset_name or None, config, overrides)


def game_config(args: argparse.Namespace) -> GameConfig:
    """The game config of a command's ``--preset`` / ``--config`` / ``--set``."""
    return resolve_cli_config(args.preset, args.config, args.set or ())


def train_config(args: argparse.Namespace) -> Any:
    """The :class:`~hrlctf.rl.config.TrainConfig` of a training command's ``--preset`` / ``--config`` / ``--set``
    and ``--steps`` (``total_steps``). ``--config`` takes a training config (``[game] preset = "scouts"`` picks
    its game) or a game config (the default training config playing that game); ``--set game.preset=NAME``
    swaps the game (:func:`hrlctf.rl.config.load_train_config`)."""
    from ..rl.config import load_train_config

    _one_source(args.preset, args.config)
    overrides = list(args.set)
    if args.steps is not None:
        overrides.append(f"total_steps={parse_steps(args.steps, '5e6')}")
    return load_train_config(args.preset or None, args.config, overrides)


def game_for(args: argparse.Namespace, policies: Iterable[Policy]) -> GameConfig:
    """``--preset`` / ``--config`` when given; otherwise the game the first trained policy among ``policies`` was
    trained on (its field size and units are what it can play), else the thesis preset; then ``--set``."""
    if args.preset is None and args.config is None:
        for p in policies:
            if p.game is not None:
                return apply_overrides(p.game, list(args.set or ()))
    return game_config(args)
