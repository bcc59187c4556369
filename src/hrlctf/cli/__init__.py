"""The ``hrlctf`` command line: argument parsing, one module per command group.

Commands::

    hrlctf play --blue astar --red patrol --seed 0 --out match.gif   # watch two policies play
    hrlctf maps --n 16 --out maps.png                                # a sheet of the map bank
    hrlctf config --preset scouts --set max_steps=100                # the resolved config as TOML
    hrlctf sim3d --blue astar --red patrol --seed 3 --out match3d.mp4   # the same on MuJoCo robots
    hrlctf sim3d-eval --blue astar --red patrol --games 50            # 2D vs 3D win rates (sim-to-sim gap)
    hrlctf --version

Every game command takes ``--preset NAME`` (default ``thesis``) or ``--config FILE.toml``, plus any number
of ``--set key=value`` overrides (:mod:`hrlctf.cli.configs`). Bad input (config errors, unknown policies, bad
values: every number and list option has a range, said in its help) prints one line to stderr and exits with code 2,
before the command creates or overwrites anything; so does a command whose optional extra is not installed
(:mod:`hrlctf.cli.extras`, checked before the command creates anything: ``pip install -e ".[rl]"``). Output into a
closed pipe (``hrlctf config | head -1``) ends quietly.

Modules: :mod:`~hrlctf.cli.main` (the parser and :func:`main`), :mod:`~hrlctf.cli.configs` (the config loader),
:mod:`~hrlctf.cli.extras` (the extras each command needs), :mod:`~hrlctf.cli.options` (the checks of the options'
values: seeds, steps, frame rates, ranges, name lists), :mod:`~hrlctf.cli.output` (result files written whole or not at
all), :mod:`~hrlctf.cli.game` (``play``, ``maps``,
``config``), :mod:`~hrlctf.cli.training` (``train``, ``library``, ``sweep``, ``export``, ``reproduce``),
:mod:`~hrlctf.cli.evaluation` (``eval``) and :mod:`~hrlctf.cli.sim3d` (``sim3d``, ``sim3d-eval``,
``sim3d-finetune``). Policies are looked up by name in :mod:`hrlctf.players`; the
names below are kept here for existing imports.
"""

from __future__ import annotations

from .. import players
from ..envs.config import TEAMS as TEAM_NAMES  # noqa: F401  (kept for existing imports)
from ..envs.match import MatchResult, play_match
from ..game.config import GameConfig
from ..players import PolicyResolver, PolicySource, policy_path  # noqa: F401  (kept for existing imports)
from .configs import resolve_cli_config
from .main import build_parser, main

__all__ = ["main", "build_parser", "PolicySource", "PolicyResolver", "POLICY_SOURCES", "register_policy_source",
           "known_policies", "resolve_policy", "resolve_cli_config", "play_match", "MatchResult"]

#: The resolvers of :mod:`hrlctf.players` (the same list, unless replaced here, e.g. by a test).
POLICY_SOURCES: list[PolicyResolver] = players.POLICY_SOURCES


def register_policy_source(resolver: PolicyResolver, first: bool = False) -> None:
    """:func:`hrlctf.players.register_policy_source` on :data:`POLICY_SOURCES`."""
    players.register_policy_source(resolver, first, sources=POLICY_SOURCES)


def known_policies() -> list[str]:
    """:func:`hrlctf.players.known_policies` of :data:`POLICY_SOURCES`."""
    return players.known_policies(POLICY_SOURCES)


def resolve_policy(name: str, cfg: GameConfig, team: int) -> PolicySource:
    """:func:`hrlctf.players.resolve_policy` through :data:`POLICY_SOURCES`."""
    return players.resolve_policy(name, cfg, team, sources=POLICY_SOURCES)

