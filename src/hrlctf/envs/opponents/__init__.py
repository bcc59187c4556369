"""Heuristic opponents, batched over ``N`` games (numba kernels, no Python loop over games).

An opponent plays one team (0 blue, 1 red) of every game of a batch. ``act(state)`` returns the
(N, team units) int8 **world-frame** actions (0 stay, 1 up = row-1, 2 right, 3 down, 4 left) of the
team's units in layout order (ground first, then UAVs). Every opponent owns one random stream per
game (SplitMix64, seeded with :func:`hrlctf.game.rng.seed_states` and ``OPPONENT_STREAM``), so game
``k``'s actions depend only on its seed and its own states, never on the batch size or its slot.
Where an opponent draws only to break ties between equally good moves (``stay``, ``astar``, ``defend``,
``raid`` and the teams built from them), ``break_ties("first")`` takes the first of them in action order
instead: its play is then a function of the state alone.

What an opponent reads: the static map (obstacles, territory, flags) and its own units freely;
enemy units only where its team sees them when ``cfg.obs.full`` is False
(:func:`hrlctf.game.observe.team_visibility`).

Moves are judged by where they land: a unit of speed ``s`` runs up to ``s`` cells straight, so the
path-following opponents evaluate the landing cell of each action, and the territory-bound ones
(``patrol``, ``defend``) only take an action when every cell its run could enter is own territory.

Per-game caches: at each new episode (``reset`` or a changed ``state.episode``) the opponent
compares the game's map with the one it saw and, when it changed, recomputes the static
(obstacle-only) BFS distance fields from both flags (``(N, 2, H, W)`` int32) and its own per-map
data. A map edited in place in the middle of an episode is not noticed: call ``reset`` for it.

Opponents (:data:`OPPONENTS`): ``random``, ``stay``, ``patrol``, ``astar``, ``defend``, ``roomba``,
``defend-astar`` (defend first and while intruded, then A*), ``raid`` (to the enemy flag around its
defenders), ``defend-raid`` (``defend-astar`` with nearest-defender guard cells, raiding instead of A*), ``guard-raid``
(``defend-raid`` with a defender on the own flag while it holds), ``watch-raid`` (``guard-raid`` holding only
while an enemy comes near); the last two name their flag sitter with ``sitters(state)`` (:func:`sitter_teams`);
a list of names gives a :class:`SamplerOpponent` (one member drawn per game per episode).

The package: :mod:`.grid` (the numba helpers that judge moves), :mod:`.kernels` (the :class:`~.kernels.Board`
bundle the kernels read, :func:`~.kernels.drivers`), :mod:`.base` (:class:`Opponent`, ``stay``, ``random``), one
module per family (:mod:`.astar`, :mod:`.defend`, :mod:`.patrol` with ``roomba``, :mod:`.raid`, :mod:`.teams` with
the defend-then-attack teams), and here the sampler and the registry.

Adding a map opponent: a module with its per-game kernel ``_foo_game(i, board, buf, rng, out)`` (``@njit``;
``buf`` a ``NamedTuple`` of its own settings and buffers), ``_FOO = drivers(_foo_game)`` and a subclass of
``_MapOpponent`` whose ``_act`` calls ``self._drive(_FOO, state, active, buf, rng, out)``; then import it here
and add its line to :data:`OPPONENTS`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit

from ...game.config import GameConfig
from ...game.rng import OPPONENT_STREAM, uniform
from ...game.state import GameState
from .astar import AStarOpponent
from .base import TIES, Opponent, RandomOpponent, StayOpponent
from .defend import DefendOpponent
from .patrol import PatrolOpponent, RoombaOpponent
from .raid import RaidOpponent
from .teams import DefendThenAttackOpponent, DefendThenRaidOpponent, GuardThenRaidOpponent, WatchThenRaidOpponent

__all__ = [
    "opponent_name",
    "Opponent",
    "RandomOpponent",
    "StayOpponent",
    "PatrolOpponent",
    "AStarOpponent",
    "DefendOpponent",
    "RoombaOpponent",
    "DefendThenAttackOpponent",
    "RaidOpponent",
    "DefendThenRaidOpponent",
    "GuardThenRaidOpponent",
    "WatchThenRaidOpponent",
    "SamplerOpponent",
    "OPPONENTS",
    "TIES",
    "first_ties_allowed",
    "sitter_teams",
    "make_opponent",
]


@njit(cache=True)
def _draw_members(mask, rng, cum, current):
    """Draw a member index per game in ``mask`` with cumulative weights ``cum`` (last = 1)."""
    m = cum.shape[0]
    for i in range(current.shape[0]):
        if mask[i]:
            x = uniform(rng, i)
            k = 0
            while k < m - 1 and x >= cum[k]:
                k += 1
            current[i] = k


class SamplerOpponent(Opponent):
    """Plays one member opponent per game per episode, drawn from the game's own stream.

    ``members``: opponent names or :class:`Opponent` instances of the same team; ``weights``:
    non-negative, not all zero (default uniform). :attr:`current` (N,) gives the index into
    :attr:`names` of the member playing each game in its current episode (-1 before the first);
    :meth:`current_names` the names. Member ``k`` draws from its own stream
    (``OPPONENT_STREAM + 1 + k``), the choice from ``OPPONENT_STREAM``.
    """

    name = "sampler"

    def __init__(
        self,
        cfg: GameConfig,
        team: int,
        members: Sequence[str | Opponent],
        weights: Sequence[float] | None = None,
        parallel: bool | None = None,
    ) -> None:
        super().__init__(cfg, team, parallel)
        if len(members) == 0:
            raise ValueError(f"an opponent sampler needs at least one member; allowed: {', '.join(OPPONENTS)}")
        self.members: list[Opponent] = [
            m if isinstance(m, Opponent) else make_opponent(m, cfg, team, parallel=parallel) for m in members
        ]
        for m in self.members:
            if m.team != self.team:
                raise ValueError(f"member {m!r} plays team {m.team}; the sampler plays team {self.team}")
        for k, m in enumerate(self.members):
            m._stream = OPPONENT_STREAM + 1 + k
        self.names: tuple[str, ...] = tuple(m.name for m in self.members)
        if weights is None:
            weights = [1.0] * len(self.members)
        wts = np.asarray(weights, np.float64)
        if wts.shape != (len(self.members),) or not np.all(np.isfinite(wts)) or (wts < 0).any() or wts.sum() <= 0:
            raise ValueError(
                f"weights = {list(weights)!r} is not allowed; expected {len(self.members)} non-negative "
                "numbers, not all zero"
            )
        self.weights = wts / wts.sum()
        self._cum = np.cumsum(self.weights)
        self._cum[-1] = 1.0
        self.current = np.full(0, -1, np.int64)

    def __repr__(self) -> str:
        return f"SamplerOpponent(team={self.team}, members={list(self.names)})"

    def seed(self, seeds: np.ndarray) -> None:
        """Seed the choice stream and every member's stream from the per-game ``seeds``."""
        super().seed(seeds)
        for m in self.members:
            m.seed(seeds)

    def current_names(self) -> np.ndarray:
        """(N,) names of the members playing each game now ('' before the first episode)."""
        names = np.array([*self.names, ""], dtype=object)
        return names[self.current]

    def get_state(self) -> dict[str, Any]:
        """The sampler's own state (choice stream, :attr:`current`, ...) and its members' states."""
        out = super().get_state()
        out["names"] = list(self.names)
        out["members"] = [m.get_state() for m in self.members]
        return out

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        super()._check_state(state, where)
        names = state.get("names")
        if names != list(self.names):
            raise ValueError(f"{where} mismatch: the state's sampler plays {names}, this one {list(self.names)}")
        saved_w = state["arrays"].get("weights")
        if saved_w is None or saved_w.shape != self.weights.shape or not np.array_equal(saved_w, self.weights):
            raise ValueError(
                f"{where} mismatch: the state's sampler weights are {None if saved_w is None else saved_w.tolist()}, "
                f"this one's {self.weights.tolist()}"
            )
        members = state.get("members")
        if not isinstance(members, list) or len(members) != len(self.members):
            raise ValueError(f"{where} mismatch: the state holds no member states for {list(self.names)}")
        for k, (m, ms) in enumerate(zip(self.members, members, strict=True)):
            m._check_state(ms, f"{where} member {k} ({m.name})")

    def _apply_state(self, state: dict[str, Any]) -> None:
        super()._apply_state(state)
        for m, ms in zip(self.members, state["members"], strict=True):
            m._apply_state(ms)

    def _alloc(self, n: int, h: int, w: int) -> None:
        self.current = np.full(n, -1, np.int64)

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        _draw_members(new, self.rng, self._cum, self.current)

    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        """Prepare the sampler (drawing members at new episodes) and every member."""
        super()._prepare(state, force)
        for opp in self.members:
            opp._prepare(state, force)

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        for k, opp in enumerate(self.members):
            mask = active & (self.current == k)
            if mask.any():
                opp._act(state, mask, out)


#: The opponents by name.
OPPONENTS: dict[str, type[Opponent]] = {
    "random": RandomOpponent,
    "stay": StayOpponent,
    "patrol": PatrolOpponent,
    "astar": AStarOpponent,
    "defend": DefendOpponent,
    "roomba": RoombaOpponent,
    "defend-astar": DefendThenAttackOpponent,
    "raid": RaidOpponent,
    "defend-raid": DefendThenRaidOpponent,
    "guard-raid": GuardThenRaidOpponent,
    "watch-raid": WatchThenRaidOpponent,
}

_ALIASES = {"defense": "defend", "a*": "astar"}


def opponent_name(spec: str) -> str:
    """The canonical name of one opponent entry (``"Random:2"`` -> ``"random"``, ``"defense"`` -> ``"defend"``),
    as a sampled pool reports it (``info["final_opponent"]``)."""
    return _parse_token(spec)[0]


def _parse_token(token: str) -> tuple[str, float | None]:
    """One opponent entry ``NAME`` or ``NAME:WEIGHT`` (a finite weight > 0) as its canonical name and weight;
    ``ValueError`` naming the entry and the allowed form otherwise."""
    name, sep, weight = token.strip().partition(":")
    name = name.strip().lower()
    name = _ALIASES.get(name, name)
    if name not in OPPONENTS:
        raise ValueError(f"unknown opponent {name!r} in {token.strip()!r}; allowed: {', '.join(OPPONENTS)}, each "
                         "optionally with a weight (e.g. 'random:2')")
    if not sep:
        return name, None
    try:
        w = float(weight)
    except ValueError:
        w = math.nan
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"opponent weight {weight.strip()!r} in {token.strip()!r} is not allowed; expected "
                         f"NAME:WEIGHT with a finite number > 0, e.g. '{name}:2'")
    return name, w


def first_ties_allowed() -> list[str]:
    """The names of the opponents that draw random numbers only to break ties (``break_ties("first")`` allowed)."""
    return [k for k, v in OPPONENTS.items() if v.random_only_on_ties]


def sitter_teams() -> list[str]:
    """The names of the opponents that put one defender on their own flag at times (``sitters(state)``)."""
    return [k for k, v in OPPONENTS.items() if v.has_sitter]


def make_opponent(
    spec: str | list[str] | tuple[str, ...] | Opponent,
    cfg: GameConfig,
    team: int,
    weights: Sequence[float] | None = None,
    parallel: bool | None = None,
) -> Opponent:
    """Build an opponent for ``team`` from a name, a list of names or an instance.

    A name (one of :data:`OPPONENTS`; ``defense`` means ``defend``) gives that opponent; a list or
    tuple of names/instances, or a comma-separated string (``"random,patrol,astar"``; ``name:w``
    tokens give weights), gives a :class:`SamplerOpponent`; an :class:`Opponent` is returned as is.
    Unknown names raise :class:`ValueError` listing the allowed ones.
    """
    if isinstance(spec, Opponent):
        if spec.team != team:
            raise ValueError(f"opponent {spec!r} plays team {spec.team}, not team {team}")
        return spec
    if isinstance(spec, str):
        if "," not in spec:
            name, _ = _parse_token(spec)
            return OPPONENTS[name](cfg, team, parallel=parallel)
        spec = [s for s in spec.split(",") if s.strip()]
    if isinstance(spec, (list, tuple)):
        names: list[str | Opponent] = []
        wts: list[float | None] = []
        for s in spec:
            if isinstance(s, Opponent):
                names.append(s)
                wts.append(None)
            elif isinstance(s, str):
                name, w = _parse_token(s)
                names.append(name)
                wts.append(w)
            else:
                raise TypeError(f"opponent list entry {s!r} is not a name or an Opponent")
        if weights is None and any(w is not None for w in wts):
            weights = [1.0 if w is None else w for w in wts]
        return SamplerOpponent(cfg, team, names, weights=weights, parallel=parallel)
    raise TypeError(f"opponent spec {spec!r} is not allowed; expected a name, a list of names or an Opponent")
