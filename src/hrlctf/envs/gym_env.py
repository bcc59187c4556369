"""A single CTF game as a :class:`gymnasium.Env`: the agent controls one team, a heuristic the other.

``CTFEnv`` plays one game at a time, with Gymnasium semantics (no autoreset: after ``terminated``
or ``truncated`` call :meth:`CTFEnv.reset`). The agent's action is one move per unit of its team,
``MultiDiscrete([5] * n_agents)`` (stay, up, right, down, left), in the team's *canonical frame*:
red sees the map rotated 180 degrees (see :mod:`hrlctf.game.observe`), so a policy trained as blue
plays red unchanged.

The environment is registered with Gymnasium as :data:`ENV_ID` (``"hrlctf/CTF-v0"``) when this
module is imported; :func:`register_envs` does the same and may be called any number of times::

    import gymnasium as gym
    import hrlctf.envs.gym_env  # noqa: F401  (registers hrlctf/CTF-v0)

    env = gym.make("hrlctf/CTF-v0", preset="thesis", team="red", opponent="astar")
    # or, without importing first (Gymnasium imports the module):
    env = gym.make("hrlctf.envs.gym_env:hrlctf/CTF-v0", preset="thesis")

(Gymnasium >= 1.0 no longer loads ``gymnasium.envs`` entry points, so the package's entry point
alone does not register the id.)

The version suffix is :data:`ENV_VERSION`; it is bumped whenever the rules, observations, rewards
or spaces change in a way that makes results incomparable with an earlier version.

Speed: one step is a few numba calls on preallocated buffers: the engine's step kernel
(:func:`hrlctf.game.kernels.step_serial`) is called directly with pre-bound arguments, the
opponent's ``_act`` hook writes into a reused buffer, and under full observability the team frame
is updated incrementally (its rate: ``benchmarks/env_throughput.py``). ``_use_kernel = False``
switches to the reference path (``Engine.step``, ``Observer.observe``, ``Opponent.act``), which the
tests compare with the fast one.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numba import njit

from ..game import kernels
from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.maps import MapBank
from ..game.observe import Observer, update_unit_channels
from ..game.rng import check_seed as _check_seed
from ..game.rng import game_seeds
from ..game.state import REASONS, GameState, StepResult
from ..registration import ENV_ID, ENV_VERSION, register_envs
from .config import TEAMS, resolve_config, team_index
from .opponents import Opponent, make_opponent

__all__ = ["CTFEnv", "ENV_VERSION", "ENV_ID", "register_envs"]


#: The largest seed drawn for an unseeded first reset (any seed in ``[0, 2**64)`` may be given).
SEED_MAX = 2**63 - 1


@njit(cache=True)
def _prepare(actions, acts, lo, flip, pos, prev_pos, alive, prev_alive):  # pragma: no cover - numba
    """Check the agent's canonical ``actions`` (0..4), write them in the world frame into
    ``acts[0, lo:lo + n]`` and remember the pre-step positions. Returns the index of the first bad
    action (nothing written then), or -1."""
    n = actions.shape[0]
    for k in range(n):
        a = actions[k]
        if a < 0 or a > 4:
            return k
    for k in range(n):
        a = np.int8(actions[k])
        if flip and a != 0:
            a = np.int8((a + 1) % 4 + 1)  # up<->down, right<->left
        acts[0, lo + k] = a
    for u in range(pos.shape[1]):
        prev_pos[0, u, 0] = pos[0, u, 0]
        prev_pos[0, u, 1] = pos[0, u, 1]
        prev_alive[0, u] = alive[0, u]
    return -1


@njit(cache=True)
def _write_opponent(opp, acts, lo):  # pragma: no cover - numba
    """Write the opponent's world-frame actions into ``acts[0, lo:]``; -1, or the first bad index."""
    n = opp.shape[1]
    for k in range(n):
        a = opp[0, k]
        if a < 0 or a > 4:
            return k
    for k in range(n):
        acts[0, lo + k] = opp[0, k]
    return -1


def check_seed(seed: Any) -> int:
    """``seed`` as an int in ``[0, 2**64)`` (:func:`hrlctf.game.rng.check_seed`), or a ValueError naming ``seed``."""
    return _check_seed(seed, "seed")


def check_options(options: Any) -> dict[str, Any]:
    """Reset ``options`` as a dict (None: empty), or a ValueError naming ``options``."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options = {options!r} is not allowed; expected None or a dict such as {{'map_id': 0}}")
    return options


def reset_map_ids(options: dict[str, Any] | None, n_maps: int) -> np.ndarray | None:
    """The ``map_ids`` argument of :meth:`Engine.reset` for one game from reset ``options``."""
    options = check_options(options)
    if not options:
        return None
    unknown = set(options) - {"map_id"}
    if unknown:
        raise ValueError(f"unknown reset option {sorted(unknown)[0]!r}; allowed: map_id")
    m = options.get("map_id", -1)
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or not -1 <= m < n_maps:
        raise ValueError(f"map_id = {m!r} is not allowed; expected an integer in -1..{n_maps - 1}")
    return np.array([int(m)], np.int64)


class CTFEnv(gym.Env):
    """One CTF game; the agent controls ``team``, a heuristic ``opponent`` the other team.

    Parameters
    ----------
    config:
        A :class:`~hrlctf.game.config.GameConfig`, a preset name or a TOML path (see
        :func:`~hrlctf.envs.vector.resolve_config`). Default: the ``thesis`` preset.
    preset:
        A preset name, as an alternative to ``config`` (give one of the two).
    overrides:
        ``key=value`` strings applied to the config, e.g. ``["max_steps=100", "obs.full=false"]``.
    team:
        ``"blue"`` / ``"red"`` (or 0 / 1): the team the agent controls.
    opponent:
        The other team's controller: a name of :mod:`hrlctf.envs.opponents` (``random``, ``stay``,
        ``patrol``, ``astar``, ``defend``, ``roomba``), a list of names (one drawn per episode), or an
        :class:`~hrlctf.envs.opponents.Opponent` built for one game.
    render_mode:
        ``None`` or ``"rgb_array"`` (:meth:`render` returns an RGB frame of the map with the agent's
        observation beside it).
    pool:
        A :class:`~hrlctf.game.maps.MapBank` to play on instead of the config's maps.

    Spaces and returns
    ------------------
    ``observation_space`` is ``Box(0, 1, shape, uint8)`` with the shape of the observer for
    ``cfg.obs``: ``(C, H, W)`` in team mode, ``(A, C + 1, H, W)`` in team mode with a self channel,
    ``(A, C', 2H - 1, 2W - 1)`` in agent mode (``A`` agents). ``action_space`` is
    ``MultiDiscrete([5] * A)`` in the team's canonical frame. The reward is the team reward (a
    float). ``terminated`` is a capture or an elimination, ``truncated`` the step limit.

    ``info`` (every step): ``winner`` (-1 running, 0 blue, 1 red, 2 draw), ``reason`` (``"running"``,
    ``"capture"``, ``"elimination"``, ``"time limit"``), ``t`` (steps played), ``team_reward`` (the
    reward, a float), ``agent_reward`` (A,) float32 (the engine's per-unit rewards of the agent's
    units), and in the world unit order of the state (blue ground, blue air, red ground, red air;
    :attr:`agent_units` are the agent's): ``died`` (U,) bool and ``captured_by`` (2,) int16 (the
    unit that took team t's flag this step, or -1). The reset info has ``winner``, ``reason``,
    ``t`` and ``map_id``. Everything else about the last step (the enemy's reward, ``killers``) is
    in :attr:`result`, the engine's :class:`~hrlctf.game.state.StepResult` buffer (overwritten by
    the next step); :attr:`state` is the live :class:`~hrlctf.game.state.GameState`.

    Seeding: ``reset(seed=s)`` seeds the game and the opponent with ``s`` (the same streams as
    game 0 of a :class:`~hrlctf.envs.vector.CTFVectorEnv` reset with seed ``s``), so a trajectory
    depends only on the seed and the actions. ``reset()`` without a seed continues the streams
    (the first one draws a random seed). ``options={"map_id": k}`` plays map ``k`` of the pool.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(
        self,
        config: GameConfig | str | None = None,
        preset: str | None = None,
        overrides: list[str] | tuple[str, ...] = (),
        team: int | str = "blue",
        opponent: str | list[str] | Opponent = "random",
        render_mode: str | None = None,
        pool: MapBank | None = None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed; expected None or 'rgb_array'")
        self.config: GameConfig = resolve_config(config, list(overrides), preset_name=preset, default="thesis")
        self.team: int = team_index(team)
        self.render_mode = render_mode
        cfg = self.config
        self.engine = Engine(cfg, pool, parallel=False)
        self._state: GameState = self.engine.new_state(1, seeds=0)
        layout = self._state.layout
        #: Indices (world unit order) of the agent's units and of the opponent's.
        self.agent_units: np.ndarray = layout.team_units(self.team)
        self.enemy_units: np.ndarray = layout.team_units(1 - self.team)
        self.n_agents = int(self.agent_units.size)
        self._agent_lo = int(layout.team_slice(self.team).start)
        self._enemy_lo = int(layout.team_slice(1 - self.team).start)
        self.observer = Observer.for_game(self._state, self.team, cfg)
        self.opponent: Opponent = make_opponent(opponent, cfg, 1 - self.team, parallel=False)
        # Within an episode Opponent.act() is _prepare() (a no-op between resets, which call
        # opponent.reset) + a fresh zero array + _act(): call the _act hook on our own buffer
        # instead, unless a subclass customised act().
        self._opp_fast = type(self.opponent).act is Opponent.act and hasattr(self.opponent, "_act")
        self._opp_out = np.zeros((1, self.enemy_units.size), np.int8)
        self._opp_active = np.ones(1, np.bool_)
        self.observation_space = gym.spaces.Box(0, 1, self.observer.shape, np.uint8)
        self.action_space = gym.spaces.MultiDiscrete(np.full(self.n_agents, 5, np.int64))
        self._action_shape = (self.n_agents,)
        # preallocated step buffers; the engine kernel is called with pre-bound arguments
        u = layout.n_units
        self._acts = np.zeros((1, u), np.int8)
        self.result = StepResult.empty(1, u)
        self._no_rebuild = np.zeros(1, np.bool_)
        self._fast_obs = cfg.obs.full and cfg.obs.mode == "team" and not cfg.obs.self_channel and not cfg.obs.clock
        self._obs_view = self.observer.out[0]
        self._step_args = self._bind_step_args()
        self._use_kernel = True  # False: go through Engine.step / Observer.observe (reference path)
        self._seeded = False
        self._needs_reset = True
        self._events: StepResult | None = None

    # ------------------------------------------------------------------ internals
    def _bind_step_args(self) -> tuple[Any, ...]:
        """The arguments of :func:`hrlctf.game.kernels.step_serial` for this env's game, as in
        :meth:`Engine.step` (arrays are bound by reference and updated in place)."""
        s = self._state
        u = s.layout.n_units
        return self.engine.step_args(s, self._acts, self.result, Engine.new_scratch(1, u))

    def _bad_action(self, action: Any) -> np.ndarray:
        """Coerce a non-standard action to an integer array or raise a ValueError saying what is allowed."""
        allowed = f"shape {self._action_shape}: {self.n_agents} integers in 0..4 (stay, up, right, down, left)"
        try:
            a = np.asarray(action)
        except Exception:  # ragged lists and the like
            raise ValueError(f"action {action!r} is not allowed; expected {allowed}") from None
        if a.shape != self._action_shape:
            raise ValueError(f"action has shape {a.shape}; expected {allowed}")
        if a.dtype.kind not in "iu":
            raise ValueError(f"action has dtype {a.dtype}; expected {allowed}")
        return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("="))  # native byte order for the kernel

    def _reset_info(self) -> dict[str, Any]:
        s = self._state
        return {
            "winner": int(s.winner[0]),
            "reason": REASONS[int(s.reason[0])],
            "t": int(s.t[0]),
            "map_id": int(s.map_id[0]),
        }

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new game; ``seed`` seeds the game and the opponent (see the class docstring).

        ``options``: ``{"map_id": k}`` plays map ``k`` of the pool (``-1`` or absent: draw one).
        """
        if seed is not None:
            seed = check_seed(seed)
        map_ids = reset_map_ids(options, len(self.engine.pool))
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            game_seed = seed if seed is not None else int(self.np_random.integers(0, SEED_MAX))
            seeds = game_seeds(game_seed, 1)
            self.engine.seed(self._state, seeds)
            self.opponent.seed(seeds)
            self._seeded = True
        self.engine.reset(self._state, None, map_ids)
        self.opponent.reset(self._state, np.ones(1, np.bool_))
        self._needs_reset = False
        self._events = None
        obs = self.observer.observe(self._state)
        return obs[0].copy(), self._reset_info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance the game one step with ``action`` (one move 0..4 per agent, canonical frame)."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step(); the episode is over or has not started")
        a = action
        if (type(a) is not np.ndarray or a.shape != self._action_shape or a.dtype.kind not in "iu"
                or not a.dtype.isnative):
            a = self._bad_action(action)
        s = self._state
        obsv = self.observer
        bad = _prepare(a, self._acts, self._agent_lo, self.team == 1, s.pos, obsv.prev_pos, s.alive, obsv.prev_alive)
        if bad >= 0:
            raise ValueError(
                f"action[{bad}] = {int(a[bad])} is not allowed; allowed actions are 0..4 (stay, up, right, down, left) "
                f"for each of the {self.n_agents} agents"
            )
        if self._opp_fast and self._use_kernel:
            opp = self._opp_out
            self.opponent._act(s, self._opp_active, opp)
        else:
            opp = self.opponent.act(s)
        if _write_opponent(opp, self._acts, self._enemy_lo) >= 0:
            raise ValueError(f"the opponent returned actions {opp!r}; expected world-frame moves 0..4")
        res = self.result
        no = self._no_rebuild
        if self._use_kernel:
            kernels.step_serial(*self._step_args)
            if self._fast_obs:
                update_unit_channels(obsv.prev_pos, obsv.prev_alive, s, self.team, obsv.frames, no)
                obs = self._obs_view.copy()
            else:
                obs = obsv.observe(s, no)[0].copy()
        else:
            self.engine.step(s, self._acts, res)
            obs = obsv.observe(s, no)[0].copy()
        self._events = res
        terminated = bool(res.terminated[0])
        truncated = bool(res.truncated[0])
        if terminated or truncated:
            self._needs_reset = True
        reward = float(res.team_reward[0, self.team])
        info = {
            "winner": int(s.winner[0]),
            "reason": REASONS[int(s.reason[0])],
            "t": int(s.t[0]),
            "team_reward": reward,
            "agent_reward": res.agent_reward[0, self._agent_lo : self._agent_lo + self.n_agents].copy(),
            "died": res.died[0].copy(),
            "captured_by": res.captured_by[0].copy(),
        }
        return obs, reward, terminated, truncated, info

    def observe(self) -> np.ndarray:
        """The agent's observation of the current state, rebuilt from scratch (a fresh array).

        Use it after changing :attr:`state` from outside (e.g. positions of localised robots).
        """
        return self.observer.refresh(self._state)[0].copy()

    def render(self) -> np.ndarray | None:
        """An RGB frame (H_px, W_px, 3) uint8 of the game with the agent's observation beside it
        (``render_mode="rgb_array"``); None without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from ..game.render import render_frame

        return render_frame(self._state, 0, team=self.team, cfg=self.config, events=self._events)

    def close(self) -> None:
        """Nothing to release (may be called any number of times)."""
        return None

    @property
    def state(self) -> GameState:
        """The live one-game :class:`~hrlctf.game.state.GameState`, updated in place by every step.

        Its arrays may be edited (then call :meth:`observe`) but not replaced: the step kernel is
        bound to them.
        """
        return self._state

    @property
    def team_name(self) -> str:
        """``"blue"`` or ``"red"``: the team the agent controls."""
        return TEAMS[self.team]


register_envs()
