"""The batched engine: seeding, reset, step and the pure interaction function over :class:`GameState`.

``Engine`` holds what does not change between steps (the rules from a :class:`GameConfig`, the map
pool, scratch buffers); the state is a plain :class:`GameState` that ``reset`` and ``step`` update in
place (like EnvPool) so that a step allocates nothing. ``GameState.copy()`` gives a snapshot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import kernels
from .config import ConfigError, GameConfig
from .maps import MapBank, MapError, check_pool, load_bank
from .rng import ENGINE_STREAM, check_seed, game_seeds, seed_states
from .state import GameState, StepResult, UnitLayout, new_state

__all__ = [
    "MapPool", "Engine", "min_spawn_cells", "state_from_positions", "interact", "finish_step", "check_actions",
    "seed_array", "own_bias_of", "PARALLEL_THRESHOLD", "phase_movers",
]

#: Batches at least this large use the ``prange`` kernel (numba ``parallel=True``) by default.
PARALLEL_THRESHOLD = 1024


@dataclass(frozen=True)
class MapPool:
    """A map bank in the flat layout the kernels read (spawn cells as flat indices per team)."""

    bank: MapBank
    spawn_cells: np.ndarray  # (M, 2, K) int32, flat index r * W + c
    spawn_count: np.ndarray  # (M, 2) int32

    @classmethod
    def from_bank(cls, bank: MapBank) -> MapPool:
        """Flatten ``bank``'s spawn masks into per-team cell lists."""
        m, _, h, w = bank.spawn.shape
        flat = bank.spawn.reshape(m, 2, h * w)
        count = flat.sum(axis=2).astype(np.int32)
        k = max(int(count.max()), 1)
        cells = np.zeros((m, 2, k), np.int32)
        for i in range(m):
            for t in range(2):
                idx = np.flatnonzero(flat[i, t])
                cells[i, t, : idx.size] = idx
        return cls(bank=bank, spawn_cells=cells, spawn_count=count)

    def __len__(self) -> int:
        return len(self.bank)

    @property
    def shape(self) -> tuple[int, int]:
        """Map size (H, W)."""
        return int(self.bank.obstacles.shape[1]), int(self.bank.obstacles.shape[2])


def min_spawn_cells(cfg: GameConfig) -> int:
    """Spawn cells each team needs on every map of ``cfg``: its largest unit layer."""
    return max(cfg.blue.n_ground, cfg.red.n_ground, cfg.blue.n_air, cfg.red.n_air, 1)


def _reward_weights(cfg: GameConfig) -> np.ndarray:
    """The reward weight vector the kernels read (layout ``kernels.W_*``)."""
    r = cfg.rewards
    return np.array([r.capture, r.flag_lost, r.kill, r.death, r.step, r.team_weight, r.individual_weight],
                    np.float64)


def check_actions(actions: np.ndarray, shape: tuple[int, ...], name: str = "actions") -> np.ndarray:
    """Validate an action array (integers in 0..4 of exactly ``shape``, any integer dtype and byte order) and
    return it as native int8; a ValueError naming ``name``, the first bad (game, unit) and the allowed values."""
    try:
        a = np.asarray(actions)
    except (ValueError, TypeError):  # ragged lists and the like
        raise ValueError(f"{name} is not an array of shape {shape} (games, units) of integers 0..4") from None
    if a.shape != shape:
        raise ValueError(f"{name} has shape {a.shape}; expected {shape} (games, units)")
    if a.dtype.kind not in "iu":
        raise ValueError(f"{name} has dtype {a.dtype}; expected an integer dtype with values 0..4")
    if a.size and (a.min() < 0 or a.max() > 4):
        where = tuple(int(i) for i in np.argwhere((a < 0) | (a > 4))[0])
        raise ValueError(f"{name} contains {int(a[where])} at {list(where)} (game, unit); allowed actions are 0..4 "
                         "(stay, up, right, down, left)")
    return a.astype(np.int8, copy=False)


def seed_array(seeds: np.ndarray | int, n: int) -> np.ndarray:
    """The ``(n,)`` uint64 seeds of ``n`` games: one integer ``s`` gives ``(s + i) mod 2**64``
    (:func:`~hrlctf.game.rng.game_seeds`), an array must hold ``n`` integers in ``[0, 2**64)``; a ValueError
    naming ``seeds`` otherwise."""
    if np.isscalar(seeds):
        return game_seeds(check_seed(seeds, "seeds"), n)
    a = seeds if isinstance(seeds, np.ndarray) else np.array(seeds, dtype=object)  # lists: exact Python ints
    if a.shape != (n,):
        raise ValueError(f"seeds has shape {a.shape}; expected ({n},) or one integer")
    if a.dtype.kind == "O":
        return np.array([check_seed(v, f"seeds[{k}]") for k, v in enumerate(a.tolist())], np.uint64)
    if a.dtype.kind not in "iu":
        raise ValueError(f"seeds has dtype {a.dtype}; expected integers from 0 to 2**64 - 1")
    if a.size and a.dtype.kind == "i" and a.min() < 0:
        raise ValueError(f"seeds contains {int(a.min())}; expected integers from 0 to 2**64 - 1")
    return a.astype(np.uint64)


class Engine:
    """The rules of one :class:`GameConfig` applied to batches of games."""

    def __init__(self, cfg: GameConfig, pool: MapPool | MapBank | None = None, parallel: bool | None = None):
        self.cfg = cfg
        if pool is None:
            pool = load_bank(cfg.map, min_spawn=min_spawn_cells(cfg))
        self.set_pool(pool)
        self.weights = _reward_weights(cfg)
        self.parallel = parallel
        self._scratch: dict[int, tuple[np.ndarray, ...]] = {}
        self._reset_scratch: np.ndarray | None = None
        self._phase_out: dict[tuple[int, int], StepResult] = {}
        self.movers = phase_movers(cfg)
        team = UnitLayout.from_config(cfg).team
        self._phase_teams = [tuple(t for t in (0, 1) if bool(m[team == t].any())) for m in self.movers]

    # ---------------------------------------------------------------- map pool
    def set_pool(self, pool: MapPool | MapBank) -> None:
        """Use ``pool`` for future resets (the adaptation knob "change the map pool").

        Every map is checked against the map rules (:func:`hrlctf.game.maps.check_pool`, with the spawn cells the
        config's teams need): a :class:`~hrlctf.game.maps.MapError` names the first bad map's index and the rule.
        """
        built = isinstance(pool, MapBank)
        if built:
            pool = MapPool.from_bank(pool)
        elif not isinstance(pool, MapPool):
            raise ConfigError(f"pool = {type(pool).__name__} is not allowed; expected a MapBank or a MapPool")
        h, w = pool.shape
        if (h, w) != (self.cfg.map.height, self.cfg.map.width):
            raise ConfigError(
                f"map pool is {h}x{w} but map.height x map.width = {self.cfg.map.height}x{self.cfg.map.width}"
            )
        need = min_spawn_cells(self.cfg)
        if int(pool.spawn_count.min()) < need:
            fewest = pool.spawn_count.min(axis=1)
            i = int(np.argmin(fewest))
            raise MapError(f"map pool: map {i} of {len(pool)} has {int(fewest[i])} spawn cells for a team; "
                           f"{need} needed (the largest unit layer of a team)")
        check_pool(pool.bank, need)
        flat = pool if built else MapPool.from_bank(pool.bank)
        if not (np.array_equal(flat.spawn_count, pool.spawn_count)
                and np.array_equal(flat.spawn_cells, pool.spawn_cells)):
            raise ConfigError("map pool: spawn_cells / spawn_count do not match the bank's spawn masks; build the "
                              "pool with MapPool.from_bank")
        self.pool = pool

    # ---------------------------------------------------------------- state
    def new_state(self, n: int, seeds: np.ndarray | int | None = None) -> GameState:
        """``n`` freshly reset games; game ``i`` is seeded with ``seeds[i]`` (an int ``s`` means s, s+1, ...)."""
        if n < 1:
            raise ValueError(f"n = {n} is not allowed; expected at least 1 game")
        state = new_state(self.cfg, n)
        self.seed(state, seeds)
        self.reset(state)
        return state

    def seed(self, state: GameState, seeds: np.ndarray | int | None, mask: np.ndarray | None = None) -> None:
        """Reseed games: a game's future depends only on its seed and the actions it is given."""
        n = state.n_games
        if seeds is None:
            seeds = np.random.SeedSequence().generate_state(1, np.uint64)[0] % (2**62)
        st = seed_states(seed_array(seeds, n), ENGINE_STREAM)
        if mask is None:
            state.rng[:] = st
        else:
            state.rng[mask] = st[mask]

    def reset(self, state: GameState, mask: np.ndarray | None = None, map_ids: np.ndarray | None = None) -> None:
        """Start new episodes in the games of ``mask`` (all if None), on maps ``map_ids`` (-1: draw one)."""
        n = state.n_games
        mask = np.ones(n, np.bool_) if mask is None else np.asarray(mask, np.bool_)
        if map_ids is None:
            map_ids = np.full(n, -1, np.int64)
        else:
            ids = np.asarray(map_ids)
            if ids.dtype.kind not in "iu" or ids.shape not in ((), (n,)):
                raise ValueError(f"map_ids must be one integer or {n} integers in -1..{len(self.pool) - 1} "
                                 f"(-1: draw a map); got {ids.dtype} of shape {ids.shape}")
            map_ids = np.broadcast_to(ids.astype(np.int64), (n,)).copy()
            if map_ids.size and (map_ids.min() < -1 or map_ids.max() >= len(self.pool)):
                raise ValueError(f"map_ids must be in -1..{len(self.pool) - 1} (-1: draw a map)")
        k = self.pool.spawn_cells.shape[2]
        scratch = self._reset_scratch
        if scratch is None or scratch.shape[0] < n or scratch.shape[1] < k:
            scratch = self._reset_scratch = np.empty((n, k), np.int32)
        b = self.pool.bank
        kernels.reset_games(
            mask, map_ids, b.obstacles, b.territory, b.flags, self.pool.spawn_cells, self.pool.spawn_count,
            state.obstacles, state.territory, state.flags, state.map_id, state.pos, state.alive,
            state.layout.team, state.layout.is_air, state.t, state.done, state.winner, state.reason,
            state.rng, state.episode, scratch,
        )

    @staticmethod
    def new_scratch(n: int, u: int) -> tuple[np.ndarray, ...]:
        """Scratch rows the step kernel needs for ``n`` games of ``u`` units (status, keys, stopped)."""
        return (
            np.zeros((n, u), np.int8),
            np.zeros((n, u), np.int32),
            np.zeros((n, u), np.int32),
            np.zeros((n, u), np.bool_),
        )

    def _buffers(self, n: int, u: int) -> tuple[np.ndarray, ...]:
        if (n, u) not in self._scratch:
            self._scratch[(n, u)] = self.new_scratch(n, u)
        return self._scratch[(n, u)]

    @property
    def n_phases(self) -> int:
        """Decision phases of one game step: the largest ``decisions`` of a unit type with units (1: plain steps)."""
        return len(self.movers)

    def phase_teams(self, phase: int) -> tuple[int, ...]:
        """The teams (0 blue, 1 red) with units that move in decision phase ``phase`` (0 = every team)."""
        return self._phase_teams[phase]

    def step_args(self, state: GameState, actions: np.ndarray, out: StepResult,
                  scratch: tuple[np.ndarray, ...] | None = None) -> tuple:
        """The argument tuple of :func:`kernels.step_serial` / ``step_parallel`` for these arrays (one whole step;
        a :class:`~hrlctf.game.config.ConfigError` if a unit type takes more than one decision per step: such a
        step needs :meth:`step` with ``redecide``).

        Arrays are bound by reference, so a caller stepping one state many times (the single
        Gymnasium env) can bind once and call ``kernels.step_serial(*args)`` each step.
        """
        if self.n_phases > 1:
            raise ConfigError(f"{_fast_field(self.cfg)} > 1 needs a step that asks the team's policy again after "
                              "each decision (Engine.step with redecide=, as CTFVectorEnv and play_match do); "
                              "this caller takes one decision per step")
        return self._phase_args(state, actions, out, scratch, 0)

    def _phase_args(self, state: GameState, actions: np.ndarray, out: StepResult,
                    scratch: tuple[np.ndarray, ...] | None, phase: int) -> tuple:
        n, u = state.n_games, state.layout.n_units
        status, tk, pk, stopped = scratch if scratch is not None else self._buffers(n, u)
        c = self.cfg
        return (
            state.obstacles, state.territory, state.flags, state.pos, state.alive, state.layout.team,
            state.layout.is_air, state.speed, state.period, state.strength, state.attack_range, state.t,
            state.done, state.winner, state.reason, state.rng, actions, float(c.territory_bias), c.max_steps,
            c.end_on_elimination, c.move_conflict == "random", c.blue.n_ground, c.red.n_ground, self.weights,
            status, tk, pk, stopped, out.team_reward, out.agent_reward, out.died, out.killers, out.captured_by,
            out.terminated, out.truncated, own_bias_of(state, c.own_bias), self.movers[phase],
            phase == len(self.movers) - 1,
        )

    def step(self, state: GameState, actions: np.ndarray, out: StepResult | None = None,
             validate: bool = True, redecide: Callable[[GameState, int], np.ndarray] | None = None) -> StepResult:
        """Advance every running game one step with world-frame ``actions`` of shape (N, U).

        Finished games are left untouched (zero rewards) until :meth:`reset`. Returns ``out``
        (allocated if None) filled with this step's rewards and events.

        Where a unit type takes ``decisions = k > 1`` actions per step (:attr:`n_phases` > 1), the step has
        phases: in phase 0 every unit moves with ``actions``; in phase ``p`` = 1 .. k-1 (for games still running)
        ``redecide(state, p)`` gives new (N, U) world-frame actions decided on the state after the phase before,
        and only the units with more than ``p`` decisions move (:attr:`movers`; the other entries are ignored).
        Each phase resolves moves, combat, capture and the game end; the clock ``t`` and the step limit count one
        game step; ``out`` holds the events of all phases (deaths, kills, the first capture of each flag) and the
        sum of their rewards, with the step reward paid once. Without ``redecide`` such a step is a ValueError.
        """
        n, u = state.n_games, state.layout.n_units
        if validate:
            actions = check_actions(actions, (n, u))
        if out is None:
            out = StepResult.empty(n, u)
        if len(self.movers) > 1 and redecide is None:
            raise ValueError(f"{_fast_field(self.cfg)} > 1: Engine.step needs redecide= (the team's policy, asked "
                             "again on the state after each decision)")
        par = self.parallel if self.parallel is not None else n >= PARALLEL_THRESHOLD
        fn = kernels.step_parallel if par else kernels.step_serial
        fn(*self._phase_args(state, actions, out, None, 0))
        for phase in range(1, len(self.movers)):
            running = ~state.done
            if not running.any():
                break
            again = np.asarray(redecide(state, phase))
            again = check_actions(again, (n, u), "redecide's actions") if validate else again.astype(np.int8)
            part = self._phase_out.get((n, u))
            if part is None:
                part = self._phase_out[(n, u)] = StepResult.empty(n, u)
            fn(*self._phase_args(state, again, part, None, phase))
            _add_phase(out, part, running, self.weights)
        return out


def own_bias_of(state: GameState, own_bias: bool) -> np.ndarray:
    """The ``(N, U)`` strength bias each unit counts for itself in combat: ``state.strength_bias`` when
    ``own_bias`` (``GameConfig.own_bias``), else zeros (only the other friendly units count)."""
    if not isinstance(own_bias, bool | np.bool_):
        raise ValueError(f"own_bias = {own_bias!r} is not allowed; expected True or False")
    return state.strength_bias if own_bias else np.zeros_like(state.strength_bias)


def phase_movers(cfg: GameConfig) -> list[np.ndarray]:
    """Per decision phase of a step, the (U,) mask of the units that move in it: the units whose type takes more
    decisions than the phase's index (phase 0: every unit). Its length is the largest ``decisions`` in play."""
    layout = UnitLayout.from_config(cfg)
    k = np.array([(cfg.team(int(t)).air if a else cfg.team(int(t)).ground).decisions
                  for t, a in zip(layout.team, layout.is_air, strict=True)], np.int64)
    n = int(k.max()) if k.size else 1
    return [k > p for p in range(n)]


def _fast_field(cfg: GameConfig) -> str:
    """``"red.ground.decisions = 2"``: the first unit type (with units) taking more than one decision per step."""
    for team in ("blue", "red"):
        tc = getattr(cfg, team)
        for kind, n in (("ground", tc.n_ground), ("air", tc.n_air)):
            k = getattr(tc, kind).decisions
            if n and k > 1:
                return f"{team}.{kind}.decisions = {k}"
    return "decisions"


def _add_phase(out: StepResult, part: StepResult, running: np.ndarray, weights: np.ndarray) -> None:
    """Add a later decision phase's result ``part`` into ``out`` (the step so far), for the games ``running`` at
    the phase's start: rewards add up less the step reward (paid once per step), deaths and kills are or-ed, a
    flag's first capture stays, and the game ends if either ended it."""
    r = np.where(running, np.float32(weights[kernels.W_STEP]), np.float32(0.0))
    out.team_reward += part.team_reward - r[:, None]
    out.agent_reward += part.agent_reward - np.float32(weights[kernels.W_TEAM]) * r[:, None]
    out.died |= part.died
    out.killers |= part.killers
    np.copyto(out.captured_by, part.captured_by, where=out.captured_by < 0)
    out.terminated |= part.terminated
    out.truncated |= part.truncated


def interact(state: GameState, territory_bias: float, own_bias: bool = True) -> tuple[GameState, StepResult]:
    """The interaction phase alone (combat, then capture) on a copy of ``state``.

    Pure: ``state`` is not modified. Positions may come from outside (e.g. robots localised onto
    the grid); the random draws come from ``state.rng`` (advanced in the returned copy). ``own_bias`` is
    ``GameConfig.own_bias`` (whether a unit counts its own team's strength bias). Returns the
    new state and a :class:`StepResult` whose ``died``, ``killers`` and ``captured_by`` are filled.
    """
    own = own_bias_of(state, own_bias)
    s = state.copy()
    res = StepResult.empty(s.n_games, s.layout.n_units)
    kernels.interact_serial(
        s.territory, s.flags, s.pos, s.alive, s.layout.team, s.layout.is_air, s.strength, s.attack_range,
        float(territory_bias), s.rng, res.died, res.killers, res.captured_by, own,
    )
    return s, res


#: ``max_steps`` given to the end kernel when the step limit must not be checked.
_NO_STEP_LIMIT = int(np.iinfo(np.int32).max)


def finish_step(state: GameState, result: StepResult, cfg: GameConfig, *,
                advance_clock: bool = True) -> tuple[GameState, StepResult]:
    """The end of a step alone (end check, then rewards) on copies: what :meth:`Engine.step` does after
    :func:`interact`'s combat and capture.

    Pure: neither ``state`` nor ``result`` is modified. ``state`` is the state after the step's interaction
    (positions, survivors); ``result`` holds that step's events, i.e. the ``died``, ``killers`` and
    ``captured_by`` of :func:`interact` (for several interactions in one step, as in the 3D emulator, their
    union: ``died`` and ``killers`` or-ed, the first capture of each flag); its other fields are ignored.
    ``cfg`` gives the rules (``end_on_elimination``, ``max_steps``, the teams' ground units) and the reward
    weights. The engine's own kernels decide, so the rules are those of :meth:`Engine.step`:

    * a capture ends the game (both flags at once: a draw); otherwise, with ``end_on_elimination`` and a death
      in ``result``, a team that started with ground units and has none alive loses;
    * the step counter ``t`` advances by one; if the game did not end and ``t`` reaches ``max_steps``, it is
      truncated as a draw;
    * the team and agent rewards of ``result``'s events.

    ``advance_clock=False`` checks capture and elimination only: ``t`` stays and the step limit is not
    checked (an end check in the middle of a step); the rewards are computed all the same.

    Returns the new state (``t``, ``done``, ``winner``, ``reason`` updated) and a new :class:`StepResult` with
    ``result``'s events and ``terminated``, ``truncated``, ``team_reward``, ``agent_reward`` filled. Unlike
    :meth:`Engine.step` no game is skipped: pass games that were still running when the step began (a game
    that this step's events already ended, e.g. by an ``advance_clock=False`` call, gets the same end again).
    Raises ``TypeError`` / ``ValueError`` naming the argument that is of the wrong type or does not match.
    """
    if not isinstance(state, GameState):
        raise TypeError(f"state must be a GameState; got {type(state).__name__}")
    if not isinstance(result, StepResult):
        raise TypeError(f"result must be a StepResult; got {type(result).__name__}")
    if not isinstance(cfg, GameConfig):
        raise TypeError(f"cfg must be a GameConfig; got {type(cfg).__name__}")
    if not isinstance(advance_clock, bool | np.bool_):
        raise TypeError(f"advance_clock must be True or False; got {advance_clock!r}")
    n, u = state.n_games, state.layout.n_units
    layout = UnitLayout.from_config(cfg)
    if not (np.array_equal(layout.team, state.layout.team) and np.array_equal(layout.is_air, state.layout.is_air)):
        raise ValueError(f"cfg has units {layout.n_ground} ground, {layout.n_air} air (blue, red) but state has "
                         f"{state.layout.n_ground} ground, {state.layout.n_air} air")
    for name, shape in (("died", (n, u)), ("killers", (n, u)), ("captured_by", (n, 2))):
        arr = np.asarray(getattr(result, name))
        if arr.shape != shape:
            raise ValueError(f"result.{name} has shape {arr.shape}; expected {shape} for {n} games of {u} units")
    cap = np.asarray(result.captured_by)
    if cap.size and (cap.min() < -1 or cap.max() >= u):
        raise ValueError(f"result.captured_by must hold unit indices in -1..{u - 1} (-1: no capture)")
    s = state.copy()
    out = StepResult.empty(n, u)
    out.died[:] = result.died
    out.killers[:] = result.killers
    out.captured_by[:] = cap
    t = s.t if advance_clock else s.t.copy()
    max_steps = cfg.max_steps if advance_clock else _NO_STEP_LIMIT
    lay, weights = s.layout, _reward_weights(cfg)
    for i in range(n):
        n_dead = int(out.died[i].sum())
        kernels._end_game(i, s.alive, lay.team, lay.is_air, cfg.blue.n_ground, cfg.red.n_ground, out.captured_by,
                          cfg.end_on_elimination, max_steps, t, s.done, s.winner, s.reason, out.terminated,
                          out.truncated, n_dead, True)
        kernels._reward_game(i, lay.team, lay.is_air, out.died, out.killers, out.captured_by, weights,
                             out.team_reward, out.agent_reward, n_dead)
    return s, out


def _exact_ints(name: str, a: np.ndarray, dtype: type[np.integer]) -> np.ndarray:
    """``a`` as ``dtype``, or a ValueError naming ``name`` if a value is not an integer that ``dtype`` holds."""
    info = np.iinfo(dtype)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name} has dtype {a.dtype}; expected integers in {info.min}..{info.max}")
    with np.errstate(invalid="ignore"):
        bad = (a < info.min) | (a > info.max)
        if a.dtype.kind == "f":
            bad |= ~np.isfinite(a) | (a != np.round(a))
    if bad.any():
        raise ValueError(f"{name} holds {a[bad].ravel()[0].item()!r}; expected integers in {info.min}..{info.max}")
    return a.astype(dtype)


def state_from_positions(cfg: GameConfig, obstacles: np.ndarray, territory: np.ndarray, flags: np.ndarray,
                         pos: np.ndarray, alive: np.ndarray | None = None, seeds: np.ndarray | int = 0,
                         t: np.ndarray | int = 0) -> GameState:
    """A :class:`GameState` built from outside, e.g. robots localised onto the grid by the 3D emulator.

    ``obstacles`` / ``territory`` (N, H, W) or (H, W), ``flags`` (N, 2, 2) or (2, 2), ``pos`` (N, U, 2) or
    (U, 2) in the unit order of ``cfg`` (blue ground, blue air, red ground, red air), ``alive`` (N, U) or
    (U,) (default all alive). Unit capabilities come from ``cfg``. The result can be passed to
    :func:`interact`, :func:`hrlctf.game.observe.team_frames` or :meth:`Engine.step`. Raises
    ``ValueError`` naming the first inconsistent input (shape, off-map unit, ground unit on an obstacle
    or sharing a cell).
    """
    layout = UnitLayout.from_config(cfg)
    u = layout.n_units
    obstacles = np.asarray(obstacles)
    batched = obstacles.ndim == 3

    def batch(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a)
        return a if batched else a[None]

    obst = _exact_ints("obstacles", batch(obstacles), np.uint8)
    terr = _exact_ints("territory", batch(territory), np.int8)
    fl, ps = _exact_ints("flags", batch(flags), np.int16), _exact_ints("pos", batch(pos), np.int16)
    n, h, w = obst.shape
    al = np.ones((n, u), np.bool_) if alive is None else batch(alive).astype(np.bool_)
    for name, arr, shape in (("territory", terr, (n, h, w)), ("flags", fl, (n, 2, 2)), ("pos", ps, (n, u, 2)),
                             ("alive", al, (n, u))):
        if arr.shape != shape:
            raise ValueError(f"{name} has shape {arr.shape}; expected {shape} for {u} units on {h}x{w} maps")
    if (h, w) != (cfg.map.height, cfg.map.width):
        raise ValueError(f"maps are {h}x{w} but map.height x map.width = {cfg.map.height}x{cfg.map.width}")
    if not np.isin(terr, (0, 1, 2)).all():
        raise ValueError("territory values must be 0 (blue), 1 (red) or 2 (neutral)")
    for name, p in (("pos", ps), ("flags", fl)):
        if (p < 0).any() or (p[..., 0] >= h).any() or (p[..., 1] >= w).any():
            raise ValueError(f"{name} has a cell off the {h}x{w} map")
    ground = ~layout.is_air
    fr, fc = fl[..., 0].astype(np.int64), fl[..., 1].astype(np.int64)
    if obst[np.arange(n)[:, None], fr, fc].any():
        raise ValueError("a flag stands on an obstacle")
    for i in range(n):
        g = ps[i, ground & al[i]]
        if obst[i, g[:, 0], g[:, 1]].any():
            raise ValueError(f"game {i}: an alive ground unit stands on an obstacle")
        if len({tuple(c) for c in g.tolist()}) != len(g):
            raise ValueError(f"game {i}: two alive ground units share a cell")
    state = new_state(cfg, n)
    state.obstacles[:] = obst
    state.territory[:] = terr
    state.flags[:] = fl
    state.map_id[:] = -1
    state.pos[:] = ps
    state.alive[:] = al
    state.t[:] = t
    state.done[:] = False
    state.rng[:] = seed_states(seed_array(seeds, n), ENGINE_STREAM)
    return state
