"""Which faces of the game can play a unit type that takes several decisions per step (``UnitStats.decisions``).

A face whose agent is asked once per step (the controlled team of :class:`~hrlctf.envs.vector.CTFVectorEnv`,
every agent of the PettingZoo env) refuses such a team with a one-line :class:`~hrlctf.game.config.ConfigError`;
heuristic and learned opponents are asked again in each decision phase (:meth:`hrlctf.game.engine.Engine.step`).
"""

from __future__ import annotations

from ..game.config import ConfigError
from ..game.engine import Engine
from .config import TEAMS

__all__ = ["check_decisions"]


def _field(engine: Engine, team: int, phase: int) -> str:
    tc = engine.cfg.team(team)
    kind = "ground" if tc.ground.decisions > phase and tc.n_ground else "air"
    return f"{TEAMS[team]}.{kind}.decisions = {getattr(tc, kind).decisions}"


def check_decisions(engine: Engine, teams: tuple[int, ...], face: str) -> None:
    """A ConfigError naming the field if a team of ``teams`` (those whose agents ``face`` asks once per step) has
    a unit type taking more than one decision per step."""
    for phase in range(1, engine.n_phases):
        for team in engine.phase_teams(phase):
            if team in teams:
                raise ConfigError(f"{_field(engine, team, phase)} is not allowed for {face}; expected 1 (its "
                                  "agents act once per step; only an opponent may take more decisions per step)")
