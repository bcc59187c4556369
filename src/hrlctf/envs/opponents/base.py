"""The opponent base class (allocation, per-map caches, episodes, checkpointing) and the simple opponents.

:class:`Opponent` does the bookkeeping every opponent shares; ``stay`` and ``random`` are the two that need no
map. :class:`_MapOpponent` is the base of the opponents that read the static map fields.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ...game.config import GameConfig
from ...game.engine import PARALLEL_THRESHOLD
from ...game.jit import SerialParallel
from ...game.observe import team_visibility
from ...game.paths import bfs_distances
from ...game.rng import OPPONENT_STREAM, randint, seed_states
from ...game.state import GameState, UnitLayout
from .kernels import Board


@njit(cache=True)
def _check_maps(check, obstacles, territory, flags, c_obst, c_terr, c_flags, changed):
    """For games in ``check``: does the map differ from the cached copy? Update the copy."""
    n, h, w = obstacles.shape
    for i in range(n):
        changed[i] = False
        if not check[i]:
            continue
        ch = False
        for t in range(2):
            for q in range(2):
                if flags[i, t, q] != c_flags[i, t, q]:
                    ch = True
        if not ch:
            for r in range(h):
                for c in range(w):
                    if obstacles[i, r, c] != c_obst[i, r, c] or territory[i, r, c] != c_terr[i, r, c]:
                        ch = True
                        break
                if ch:
                    break
        if ch:
            changed[i] = True
            for t in range(2):
                for q in range(2):
                    c_flags[i, t, q] = flags[i, t, q]
            for r in range(h):
                for c in range(w):
                    c_obst[i, r, c] = obstacles[i, r, c]
                    c_terr[i, r, c] = territory[i, r, c]


@njit(cache=True)
def _static_fields(mask, obstacles, flags, free, fields, queue):
    """Obstacle-only BFS distance fields from both flags for the games in ``mask``."""
    n, h, w = obstacles.shape
    for i in range(n):
        if not mask[i]:
            continue
        for r in range(h):
            for c in range(w):
                free[i, r, c] = 1 if obstacles[i, r, c] == 0 else 0
        for t in range(2):
            bfs_distances(free[i], flags[i, t, 0], flags[i, t, 1], fields[i, t], queue[i])


@njit(cache=True)
def _random_game(i, alive, units, rng, out):
    for k in range(units.shape[0]):
        out[i, k] = randint(rng, i, 5) if alive[i, units[k]] else 0


@njit(cache=True)
def _random_serial(active, alive, units, rng, out):
    for i in range(active.shape[0]):
        if active[i]:
            _random_game(i, alive, units, rng, out)


def _as_mask(mask: np.ndarray | None, n: int) -> np.ndarray:
    if mask is None:
        return np.ones(n, np.bool_)
    m = np.asarray(mask)
    if m.shape != (n,):
        raise ValueError(f"mask has shape {m.shape}; expected ({n},) booleans")
    return np.ascontiguousarray(m, dtype=np.bool_)


#: The ways to break ties between equally good moves (:meth:`Opponent.break_ties`).
TIES = ("random", "first")
_NO_STREAM = np.zeros(0, np.uint64)  # the kernels' "first tie" stream (:func:`_tie`)


class Opponent:
    """Base class of the batched heuristic opponents.

    ``cfg`` gives the observability (``cfg.obs.full``) and the initial unit layout; the layout of
    the states passed in is used (``state.layout.team_units(team)``), so a state with another
    composition just reallocates the buffers. ``parallel`` forces numba's ``prange`` kernels on or
    off (default: on from :data:`hrlctf.game.engine.PARALLEL_THRESHOLD` games, where a kernel has a
    parallel variant).

    Subclasses implement :meth:`_act` (write the actions of the games in ``active``) and, where
    they keep memory, :meth:`_on_episode` / :meth:`_on_map`.
    """

    name: str = "opponent"
    #: whether the opponent needs the per-game static BFS fields from the flags
    needs_maps: bool = False
    #: how ties between equally good moves are broken: ``"random"`` (from the game's stream) or ``"first"``
    #: (the first in action order, up / right / down / left; between the two axes of a straight-line greedy
    #: move, the vertical one): :meth:`break_ties`
    ties: str = "random"
    #: whether the opponent draws random numbers only to break ties, so that ``ties = "first"`` makes its play a
    #: function of the state (:meth:`break_ties` refuses ``"first"`` for the others)
    random_only_on_ties: bool = False
    #: whether the team puts one defender on its own flag at times (``sitters(state)`` says which unit, when)
    has_sitter: bool = False

    def __init__(self, cfg: GameConfig, team: int, parallel: bool | None = None) -> None:
        if team not in (0, 1) or isinstance(team, bool):
            raise ValueError(f"team = {team!r} is not allowed; expected 0 (blue) or 1 (red)")
        self.cfg = cfg
        self.team = int(team)
        self.parallel = parallel
        self.full = bool(cfg.obs.full)
        layout = UnitLayout.from_config(cfg)
        self.units = layout.team_units(self.team).astype(np.int64)
        self.n_units = int(self.units.size)
        self.rng: np.ndarray | None = None
        self._stream = OPPONENT_STREAM
        self._n = -1
        self._shape = (0, 0)
        self._layout_key: tuple[bytes, bytes] | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(team={self.team})"

    # ------------------------------------------------------------------ public API
    def seed(self, seeds: np.ndarray) -> None:
        """Seed game ``i``'s stream from ``seeds[i]`` ((N,) integers) with ``OPPONENT_STREAM``."""
        s = np.asarray(seeds)
        if s.ndim != 1 or s.size == 0 or s.dtype.kind not in "iu":
            raise ValueError(f"seeds must be a non-empty 1-D integer array, got shape {s.shape} dtype {s.dtype}")
        self.rng = seed_states(s.astype(np.int64).astype(np.uint64), self._stream)

    def reset(self, state: GameState, mask: np.ndarray | None = None) -> None:
        """Start new episodes for the games in ``mask`` (all if None): per-episode memory is reset."""
        self._prepare(state, _as_mask(mask, state.n_games))

    def act(self, state: GameState) -> np.ndarray:
        """World-frame actions (N, n_team_units) int8 in 0..4 of this team's units (layout order)."""
        self._prepare(state, None)
        out = np.zeros((state.n_games, self.n_units), np.int8)
        self._act(state, np.logical_not(state.done), out)
        return out

    def break_ties(self, ties: str) -> Opponent:
        """Set :attr:`ties` and return this opponent. ``"first"`` is allowed only where
        :attr:`random_only_on_ties` holds (``stay``, ``astar``, ``defend``, ``raid`` and the teams built from them,
        ``ValueError`` naming those otherwise): their play is then a function of the state, which a policy
        distilled from them can match exactly (:mod:`hrlctf.rl.teacher`)."""
        if ties not in TIES:
            raise ValueError(f"ties = {ties!r} is not allowed; expected one of {', '.join(TIES)}")
        if ties == "first" and not self.random_only_on_ties:
            raise ValueError(f"ties = 'first' is not allowed for {self.name}: it draws random moves, not only "
                             f"tie-breaks; allowed for {', '.join(_tie_free_names())}")
        self.ties = ties
        return self

    def _tie_stream(self) -> np.ndarray:
        """The stream the kernels break ties from: :attr:`rng`, or an empty one with ``ties = "first"``."""
        return _NO_STREAM if self.ties == "first" else self.rng

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """Everything this opponent carries between calls, as plain data (copies).

        Generic over the instance: every numpy array attribute (random streams, per-map caches,
        distance fields, headings, scratch grids, ...) is copied, with the allocation bookkeeping
        (batch size, map shape, unit layout, stream offset). Restore with :meth:`set_state` on an
        opponent of the same kind and team.
        """
        arrays = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        out: dict[str, Any] = {
            "class": type(self).__name__,
            "team": self.team,
            "full": self.full,
            "n": int(self._n),
            "shape": [int(x) for x in self._shape],
            "n_units": int(self.n_units),
            "stream": int(self._stream),
            "arrays": arrays,
        }
        if self._layout_key is not None:
            out["layout_team"] = np.frombuffer(self._layout_key[0], np.int8).copy()
            out["layout_air"] = np.frombuffer(self._layout_key[1], np.bool_).copy()
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned; ``ValueError`` naming the mismatch if ``state``
        comes from another kind of opponent (class, team, observability, sampler members/weights)."""
        self._check_state(state)
        self._apply_state(state)

    def _check_state(self, state: Any, where: str = "opponent") -> None:
        """Raise ``ValueError`` if ``state`` cannot be restored into this opponent (changes nothing)."""
        if not isinstance(state, dict) or not isinstance(state.get("arrays"), dict):
            raise ValueError(f"{where} mismatch: the state holds no opponent state")
        mine = f"{type(self).__name__}(team={self.team})"
        theirs = f"{state.get('class')}(team={state.get('team')})"
        if state.get("class") != type(self).__name__ or state.get("team") != self.team:
            raise ValueError(f"{where} mismatch: the state was saved from {theirs}, this env plays {mine}")
        if bool(state.get("full")) != self.full:
            raise ValueError(
                f"{where} mismatch: the state's {theirs} ran with obs.full = {state.get('full')}, this one with "
                f"{self.full}"
            )
        for k, v in state["arrays"].items():
            if not isinstance(v, np.ndarray):
                raise ValueError(f"{where} mismatch: array {k!r} of the state is a {type(v).__name__}, not an array")

    def _apply_state(self, state: dict[str, Any]) -> None:
        arrays = state["arrays"]
        for k in [k for k, v in vars(self).items() if isinstance(v, np.ndarray) and k not in arrays]:
            if k == "rng":
                self.rng = None
            else:  # a lazily allocated buffer the saved opponent did not have yet
                delattr(self, k)
        if "rng" not in arrays:
            self.rng = None
        for k, v in arrays.items():
            setattr(self, k, np.array(v, copy=True, order="C"))
        self._n = int(state["n"])
        self._shape = tuple(int(x) for x in state["shape"])
        self.n_units = int(state["n_units"])
        self._stream = int(state["stream"])
        if "layout_team" in state:
            team = np.asarray(state["layout_team"], np.int8)
            air = np.asarray(state["layout_air"], np.bool_)
            self._layout_key = (team.tobytes(), air.tobytes())
        else:
            self._layout_key = None

    # ------------------------------------------------------------------ machinery
    def _prepare(self, state: GameState, force: np.ndarray | None) -> None:
        """Allocate for this batch if needed, refresh per-map caches and start new episodes."""
        n = state.n_games
        h, w = state.shape
        lay = state.layout
        key = (lay.team.tobytes(), lay.is_air.tobytes())
        if n != self._n or (h, w) != self._shape or key != self._layout_key:
            self.units = lay.team_units(self.team).astype(np.int64)
            self.n_units = int(self.units.size)
            self._unit_air = lay.is_air[self.units]
            self._layout_key = key
            self._n = n
            self._shape = (h, w)
            self._episode = np.full(n, -1, np.int64)
            if self.needs_maps:
                self._map_id = np.full(n, -1, np.int64)
                self._c_obst = np.zeros((n, h, w), np.uint8)
                self._c_terr = np.zeros((n, h, w), np.int8)
                self._c_flags = np.full((n, 2, 2), -1, np.int16)
                self._changed = np.zeros(n, np.bool_)
                self._fields = np.full((n, 2, h, w), -1, np.int32)
                self._free = np.zeros((n, h, w), np.uint8)
                self._dist = np.zeros((n, h, w), np.int32)
                self._queue = np.zeros((n, h * w), np.int32)
                self._occ = np.zeros((n, h, w), np.uint8)
                self._vis = np.zeros((n, h, w) if not self.full else (1, 1, 1), np.uint8)
            self._alloc(n, h, w)
        if self.rng is None or self.rng.shape[0] != n:
            self.seed(np.arange(n, dtype=np.int64))
        new = state.episode != self._episode
        if force is not None:
            new |= force
        if self.needs_maps:
            check = new | (state.map_id != self._map_id)
            if check.any():
                _check_maps(
                    check,
                    state.obstacles,
                    state.territory,
                    state.flags,
                    self._c_obst,
                    self._c_terr,
                    self._c_flags,
                    self._changed,
                )
                changed = self._changed
                if changed.any():
                    _static_fields(changed, state.obstacles, state.flags, self._free, self._fields, self._queue)
                    self._on_map(state, changed)
                    new |= changed
            self._map_id[:] = state.map_id
        self._episode[:] = state.episode
        if new.any():
            self._on_episode(state, new)

    def _visibility(self, state: GameState) -> np.ndarray:
        if not self.full:
            team_visibility(state, self.team, False, out=self._vis)
        return self._vis

    def _use_parallel(self, n: int) -> bool:
        return self.parallel if self.parallel is not None else n >= PARALLEL_THRESHOLD

    def _alloc(self, n: int, h: int, w: int) -> None:
        """Allocate subclass buffers for ``n`` games of ``h x w``."""

    def _on_map(self, state: GameState, changed: np.ndarray) -> None:
        """Recompute subclass per-map data for the games in ``changed``."""

    def _on_episode(self, state: GameState, new: np.ndarray) -> None:
        """Reset subclass per-episode memory for the games in ``new``."""

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        """Write the actions of the games in ``active`` into ``out`` (other rows are left alone)."""
        raise NotImplementedError


def _tie_free_names() -> list[str]:
    """The names of every opponent class defined so far that draws random numbers only to break ties (the
    registry's :func:`~hrlctf.envs.opponents.first_ties_allowed`, without importing the registry)."""
    names, todo = [], list(Opponent.__subclasses__())
    while todo:
        cls = todo.pop(0)
        todo.extend(cls.__subclasses__())
        if cls.random_only_on_ties and not cls.name.startswith("_") and cls.name not in names:
            names.append(cls.name)
    return names


class StayOpponent(Opponent):
    """Every unit stays (action 0) every step."""

    random_only_on_ties = True
    name = "stay"

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        out[active] = 0


class RandomOpponent(Opponent):
    """Every alive unit draws a uniform action 0..4 every step from its game's stream."""

    name = "random"

    def _act(self, state: GameState, active: np.ndarray, out: np.ndarray) -> None:
        _random_serial(active, state.alive, self.units, self.rng, out)


class _MapOpponent(Opponent):
    """An opponent that uses the static map fields and the occupancy scratch grid."""

    needs_maps = True

    def _board(self, state: GameState) -> Board:
        """The kernels' view of ``state`` (:class:`Board`)."""
        return Board(
            state.obstacles,
            state.territory,
            state.flags,
            state.pos,
            state.alive,
            state.speed,
            state.layout.team,
            state.layout.is_air,
            self.units,
            self.team,
            self._visibility(state),
            self.full,
            self._occ,
            self._fields,
            self._free,
            self._dist,
            self._queue,
        )

    def _drive(self, drivers: SerialParallel, state: GameState, active: np.ndarray, buf: tuple, rng: np.ndarray,
               out: np.ndarray) -> None:
        """Run a family's driver over the games in ``active``, on threads where :meth:`_use_parallel` says so
        (``buf``: the family's own kernel arguments, ``rng``: the stream to draw from)."""
        fn = drivers.parallel if self._use_parallel(state.n_games) else drivers.serial
        fn(active, self._board(state), buf, rng, out)
