"""Typed batched game state (batch axis first) and the unit layout it uses.

Units of both teams live in one axis ``U`` in a fixed order: blue ground, blue air, red ground,
red air. ``team`` and ``is_air`` describe that layout and are shared by every game of a batch;
everything else has the batch axis ``N`` first.

A ground unit's combat ``strength`` is its base strength plus its team's ``strength_bias``; the bias is also
kept on its own (:attr:`GameState.strength_bias`) because combat counts it for the unit itself as well
(``GameConfig.own_bias``, :mod:`hrlctf.game.kernels`): a lone unit of a team with bias ``b`` fights with
``F = b`` (plus the territory bias at home).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np

from .config import ConfigError, GameConfig

__all__ = [
    "ACTIONS",
    "ACTION_NAMES",
    "BLUE",
    "RED",
    "DRAW",
    "RUNNING",
    "REASONS",
    "UnitLayout",
    "GameState",
    "StepResult",
    "new_state",
    "physical_memory",
    "check_memory",
]

#: Action ids and their (d_row, d_col). Row 0 is the top of the map, so "up" decreases the row.
ACTIONS = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int16)
ACTION_NAMES = ("stay", "up", "right", "down", "left")

BLUE, RED, DRAW, RUNNING = 0, 1, 2, -1
#: End reasons stored in :attr:`GameState.reason`.
REASONS = ("running", "capture", "elimination", "time limit")


@dataclass(frozen=True)
class UnitLayout:
    """Which unit index belongs to which team and type (shared by all games of a batch)."""

    team: np.ndarray  # (U,) int8: 0 blue, 1 red
    is_air: np.ndarray  # (U,) bool
    n_ground: tuple[int, int]
    n_air: tuple[int, int]

    @classmethod
    def from_config(cls, cfg: GameConfig) -> UnitLayout:
        """Build the layout for ``cfg``: blue ground, blue air, red ground, red air."""
        team, air = [], []
        for t, tc in enumerate((cfg.blue, cfg.red)):
            team += [t] * (tc.n_ground + tc.n_air)
            air += [False] * tc.n_ground + [True] * tc.n_air
        return cls(
            team=np.array(team, dtype=np.int8),
            is_air=np.array(air, dtype=np.bool_),
            n_ground=(cfg.blue.n_ground, cfg.red.n_ground),
            n_air=(cfg.blue.n_air, cfg.red.n_air),
        )

    @property
    def n_units(self) -> int:
        """Total number of units ``U``."""
        return int(self.team.shape[0])

    def team_units(self, t: int) -> np.ndarray:
        """Indices (into the unit axis) of team ``t``'s units, ground first."""
        return np.flatnonzero(self.team == t)

    def team_slice(self, t: int) -> slice:
        """The contiguous slice of the unit axis holding team ``t``."""
        nb = self.n_ground[0] + self.n_air[0]
        return slice(0, nb) if t == 0 else slice(nb, self.n_units)


@dataclass
class GameState:
    """The state of ``N`` games. Arrays are numpy; the engine updates them in place.

    Map fields are per game because every game may play a different map of the pool. Unit
    capabilities are per game and per unit so adaptation knobs can change them for some games only.
    """

    layout: UnitLayout
    obstacles: np.ndarray  # (N, H, W) uint8
    territory: np.ndarray  # (N, H, W) int8: 0 blue, 1 red, 2 neutral
    flags: np.ndarray  # (N, 2, 2) int16: [game, team, (row, col)]
    map_id: np.ndarray  # (N,) int32: index into the map pool
    pos: np.ndarray  # (N, U, 2) int16 (row, col)
    alive: np.ndarray  # (N, U) bool
    speed: np.ndarray  # (N, U) int8: cells per acting step
    period: np.ndarray  # (N, U) int8: acts when t % period == 0
    strength: np.ndarray  # (N, U) float32: combat strength including the team's strength bias
    strength_bias: np.ndarray  # (N, U) float32: the team's strength bias inside strength (0 for UAVs)
    vision: np.ndarray  # (N, U) float32: Euclidean vision radius (<=)
    attack_range: np.ndarray  # (N, U) float32: Euclidean attack range (<)
    t: np.ndarray  # (N,) int32: steps played in the current episode
    done: np.ndarray  # (N,) bool: episode over (terminated or truncated)
    winner: np.ndarray  # (N,) int8: -1 running, 0 blue, 1 red, 2 draw
    reason: np.ndarray  # (N,) int8: index into REASONS
    rng: np.ndarray  # (N,) uint64: per-game random stream
    episode: np.ndarray  # (N,) int64: episodes started in this slot

    @property
    def n_games(self) -> int:
        """Batch size ``N``."""
        return int(self.pos.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """Map size (H, W)."""
        return int(self.obstacles.shape[1]), int(self.obstacles.shape[2])

    def copy(self) -> GameState:
        """A deep copy (the layout is immutable and shared)."""
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name).copy()
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)
            },
        )

    def take(self, idx: np.ndarray | list[int]) -> GameState:
        """The sub-batch of games ``idx`` (copies)."""
        idx = np.asarray(idx)
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name)[idx].copy()
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)
            },
        )


@dataclass
class StepResult:
    """What one engine step produced, per game (batch axis first)."""

    team_reward: np.ndarray  # (N, 2) float32: reward of blue and red
    agent_reward: np.ndarray  # (N, U) float32
    died: np.ndarray  # (N, U) bool: killed in this step's combat
    killers: np.ndarray  # (N, U) uint64: bit k set if unit k was an enemy in range of the victim
    captured_by: np.ndarray  # (N, 2) int16: unit that captured team t's flag this step, or -1
    terminated: np.ndarray  # (N,) bool: capture or elimination
    truncated: np.ndarray  # (N,) bool: step limit reached (a draw)

    @classmethod
    def empty(cls, n: int, u: int) -> StepResult:
        """Zeroed output buffers for ``n`` games of ``u`` units."""
        return cls(
            team_reward=np.zeros((n, 2), np.float32),
            agent_reward=np.zeros((n, u), np.float32),
            died=np.zeros((n, u), np.bool_),
            killers=np.zeros((n, u), np.uint64),
            captured_by=np.full((n, 2), -1, np.int16),
            terminated=np.zeros(n, np.bool_),
            truncated=np.zeros(n, np.bool_),
        )


def new_state(cfg: GameConfig, n: int) -> GameState:
    """An un-reset state of ``n`` games for ``cfg``; unit capabilities filled from the config."""
    layout = UnitLayout.from_config(cfg)
    u = layout.n_units
    h, w = cfg.map.height, cfg.map.width
    speed = np.zeros((n, u), np.int8)
    period = np.zeros((n, u), np.int8)
    strength = np.zeros((n, u), np.float32)
    strength_bias = np.zeros((n, u), np.float32)
    vision = np.zeros((n, u), np.float32)
    arange = np.zeros((n, u), np.float32)
    for k in range(u):
        tc = cfg.team(int(layout.team[k]))
        st = tc.air if layout.is_air[k] else tc.ground
        speed[:, k] = st.speed
        period[:, k] = st.period
        bias = 0.0 if layout.is_air[k] else tc.strength_bias
        strength[:, k] = st.strength + bias
        strength_bias[:, k] = bias
        vision[:, k] = st.vision
        arange[:, k] = st.attack_range
    return GameState(
        layout=layout,
        obstacles=np.zeros((n, h, w), np.uint8),
        territory=np.zeros((n, h, w), np.int8),
        flags=np.zeros((n, 2, 2), np.int16),
        map_id=np.zeros(n, np.int32),
        pos=np.zeros((n, u, 2), np.int16),
        alive=np.zeros((n, u), np.bool_),
        speed=speed,
        period=period,
        strength=strength,
        strength_bias=strength_bias,
        vision=vision,
        attack_range=arange,
        t=np.zeros(n, np.int32),
        done=np.ones(n, np.bool_),
        winner=np.full(n, -1, np.int8),
        reason=np.zeros(n, np.int8),
        rng=np.zeros(n, np.uint64),
        episode=np.zeros(n, np.int64),
    )


def physical_memory() -> int:
    """This machine's physical memory in bytes (0 when the system does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return 0


def check_memory(nbytes: int, name: str, value: object, what: str) -> None:
    """Refuse up front (a :class:`ConfigError` naming ``name = value`` and the estimate in GiB) a request whose
    estimated ``nbytes`` for ``what`` exceed the machine's physical memory (:func:`physical_memory`)."""
    total = physical_memory()
    if total and nbytes > total:
        raise ConfigError(f"{name} = {value!r} is not allowed here: {what} would need about {nbytes / 2**30:.1f} GiB "
                          f"but this machine has {total / 2**30:.1f} GiB of memory; use a smaller value")
