"""The native batched environment: ``N`` games, one controlled team, a heuristic opponent.

Observations come in the controlled team's canonical orientation and actions are taken in it too
(see :mod:`hrlctf.game.observe`), so one policy can play either side. Finished games reset
automatically in the same step ("same-step" autoreset): the returned observation of such a game is
the first of its next episode and the last one of the finished episode is in
``info["final_obs"]`` (rows ``info["final_idx"]``; with a sampled opponent pool,
``info["final_opponent"]`` names who played them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from ..game.config import ConfigError, GameConfig, MapConfig, apply_overrides, preset
from ..game.engine import Engine, MapPool, check_actions, min_spawn_cells
from ..game.maps import MapBank, load_bank
from ..game.observe import Observer, to_world_actions
from ..game.state import REASONS, GameState
from .opponents import Opponent, make_opponent

__all__ = ["CTFVectorEnv", "resolve_config", "team_index", "TEAMS"]

TEAMS = ("blue", "red")
_UNIT_FIELDS = ("speed", "period", "strength", "vision", "attack_range")


def resolve_config(config: GameConfig | str | None, overrides: tuple[str, ...] | list[str] = (),
                   preset_name: str | None = None, default: str | None = None) -> GameConfig:
    """A :class:`GameConfig` from a config, a preset name or a TOML path, with overrides applied.

    ``preset_name`` is the keyword form used by the Gymnasium/PettingZoo constructors (``preset=``);
    giving both it and ``config`` is an error. ``default`` names the preset used when neither is given.
    """
    if config is not None and preset_name is not None:
        raise ValueError("give either config= or preset=, not both")
    if config is None:
        config = preset_name if preset_name is not None else default
    if config is None:
        cfg = GameConfig()
    elif isinstance(config, GameConfig):
        cfg = config
    elif isinstance(config, str) and config.endswith(".toml"):
        from ..game.config import load_toml

        cfg = load_toml(config)
    elif isinstance(config, str):
        cfg = preset(config)
    else:
        raise ConfigError(f"config = {config!r} is not allowed; expected a GameConfig, a preset name or a .toml path")
    return apply_overrides(cfg, list(overrides)) if overrides else cfg


def team_index(team: int | str) -> int:
    """0 for ``"blue"``/0, 1 for ``"red"``/1; anything else is a ``ValueError``."""
    if team in (0, "blue"):
        return 0
    if team in (1, "red"):
        return 1
    raise ValueError(f"team = {team!r} is not allowed; expected 'blue' (0) or 'red' (1)")


class CTFVectorEnv:
    """``num_envs`` CTF games stepped together; the agent controls ``team``'s units.

    Parameters: ``config`` (a :class:`GameConfig`, preset name or TOML path), ``num_envs``,
    ``team`` ("blue"/"red"), ``opponent`` (a name from :data:`hrlctf.envs.opponents.OPPONENTS`, a
    list of names to sample per episode, or an :class:`Opponent`), ``seed``, ``overrides``
    (``key=value`` strings), ``pool`` (a :class:`MapBank` to play on instead of the config's maps),
    ``parallel`` (force the numba ``prange`` kernels on/off), ``copy`` (return fresh observation
    arrays instead of the env's buffers).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        config: GameConfig | str | None = "thesis",
        num_envs: int = 1,
        team: int | str = "blue",
        opponent: str | list[str] | Opponent = "random",
        seed: int | None = None,
        overrides: tuple[str, ...] | list[str] = (),
        pool: MapBank | None = None,
        parallel: bool | None = None,
        copy: bool = False,
    ):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is not allowed; expected an integer >= 1")
        self.config = resolve_config(config, overrides)
        self.num_envs = num_envs
        self.team = team_index(team)
        self.copy = copy
        self.parallel = parallel
        self._opponent_spec = opponent
        self.engine = Engine(self.config, pool, parallel=parallel)
        self._pending: list[dict[str, Any]] = []
        self._scheduled: list[tuple[np.ndarray, dict[str, Any]]] = []
        self._composition: GameConfig | None = None
        self._seed = seed
        self._build()
        self.total_steps = 0

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        cfg = self.config
        self.state: GameState = self.engine.new_state(self.num_envs, seeds=0)
        self.layout = self.state.layout
        self.agents = self.layout.team_units(self.team)
        self.n_agents = int(self.agents.size)
        self.enemy_units = self.layout.team_units(1 - self.team)
        self.observer = Observer(
            self.state, self.team, full=cfg.obs.full, mode=cfg.obs.mode, fog_memory=cfg.obs.fog_memory,
            self_channel=cfg.obs.self_channel, parallel=self._use_parallel(),
        )
        spec = self._opponent_spec
        self.opponent = spec if isinstance(spec, Opponent) else make_opponent(spec, cfg, 1 - self.team)
        self.single_observation_space = gym.spaces.Box(0, 1, self.observer.shape, np.uint8)
        self.single_action_space = gym.spaces.MultiDiscrete(np.full(self.n_agents, 5, np.int64))
        self.observation_space = gym.spaces.Box(0, 1, (self.num_envs, *self.observer.shape), np.uint8)
        self.action_space = gym.spaces.MultiDiscrete(np.full((self.num_envs, self.n_agents), 5, np.int64))
        self._actions = np.zeros((self.num_envs, self.layout.n_units), np.int8)
        self._result = None
        self._needs_reset = True

    def _use_parallel(self) -> bool:
        if self.parallel is not None:
            return self.parallel
        from ..game.engine import PARALLEL_THRESHOLD

        return self.num_envs >= PARALLEL_THRESHOLD

    # ------------------------------------------------------------------ gym-like API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start new episodes in all games. ``seed`` seeds game ``i`` with ``seed + i``.

        ``options["map_ids"]`` fixes the map of each game (index into the pool, -1 = draw one).
        """
        if self._composition is not None:
            self.config = self._composition
            self._composition = None
            self.engine = Engine(self.config, self.engine.pool if self._pool_fits() else None, self.parallel)
            self._build()
        if seed is None:
            seed = self._seed
            self._seed = None
        if seed is not None or self._needs_reset:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1)[0])
            self.engine.seed(self.state, int(seed))
            self.opponent.seed(int(seed) + np.arange(self.num_envs, dtype=np.int64))
        map_ids = None if options is None else options.get("map_ids")
        mask = np.ones(self.num_envs, np.bool_)
        self.engine.reset(self.state, mask, map_ids)
        self._apply_scheduled(mask)
        self.opponent.reset(self.state, mask)
        self._needs_reset = False
        obs = self.observer.observe(self.state)
        return self._out(obs), self._info(None)

    def _pool_fits(self) -> bool:
        h, w = self.engine.pool.shape
        return (h, w) == (self.config.map.height, self.config.map.width)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all games with ``actions`` (N, agents) in the controlled team's canonical frame.

        Returns ``obs, rewards (N, agents) float32, terminated (N,), truncated (N,), info``.
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = check_actions(actions, (self.num_envs, self.n_agents))
        acts = self._actions
        acts[:, self.agents] = to_world_actions(a, self.team)
        acts[:, self.enemy_units] = self.opponent.act(self.state)
        res = self.engine.step(self.state, acts, self._result, validate=False)
        self._result = res
        self.total_steps += 1
        done = res.terminated | res.truncated
        info_done = done.copy()
        obs = self.observer.observe(self.state, np.zeros(self.num_envs, np.bool_))
        final_idx = np.flatnonzero(done)
        final_obs = obs[final_idx].copy() if final_idx.size else None
        if final_idx.size and hasattr(self.opponent, "current_names"):
            # which member of a sampled opponent pool played each finished game
            final_opponent = self.opponent.current_names()[final_idx]
        else:
            final_opponent = None
        winner = self.state.winner.copy()
        reason = self.state.reason.copy()
        length = self.state.t.copy()
        if final_idx.size:
            self.engine.reset(self.state, done)
            self._apply_scheduled(done)
            self.opponent.reset(self.state, done)
            obs = self.observer.observe(self.state, done)
        rewards = res.agent_reward[:, self.agents]
        info = self._info(res)
        info["final_idx"] = final_idx
        info["final_obs"] = final_obs
        if final_opponent is not None:
            info["final_opponent"] = final_opponent
        info["winner"] = np.where(info_done, winner, -1).astype(np.int8)
        info["reason"] = np.where(info_done, reason, 0).astype(np.int8)
        info["episode_length"] = np.where(info_done, length, 0)
        return (self._out(obs), rewards.copy(), res.terminated.copy(), res.truncated.copy(), info)

    def _out(self, obs: np.ndarray) -> np.ndarray:
        return obs.copy() if self.copy else obs

    def _info(self, res: Any) -> dict[str, Any]:
        info: dict[str, Any] = {}
        if self._pending:
            info["adaptations"] = self._pending
            self._pending = []
        if res is not None:
            t = self.team
            info["team_reward"] = res.team_reward[:, t].copy()
            info["enemy_reward"] = res.team_reward[:, 1 - t].copy()
            info["died"] = res.died.copy()
            info["killers"] = res.killers.copy()
            info["captured_by"] = res.captured_by.copy()
        return info

    @staticmethod
    def reason_name(code: int) -> str:
        """The end reason for a code in ``info["reason"]``."""
        return REASONS[int(code)]

    # ------------------------------------------------------------------ adaptation knobs
    def adapt(self, team: int | str, unit: str = "ground", when: str = "now", games: np.ndarray | None = None,
              strength_bias: float | None = None, **stats: Any) -> None:
        """Change a team's unit capabilities: ``speed``, ``period``, ``strength``, ``vision``,
        ``attack_range`` of its ``unit`` type ("ground"/"air"), and/or its ``strength_bias``.

        ``when="now"`` applies mid-episode (to ``games``, default all); ``when="reset"`` applies to
        each game at its next episode start. Every change is reported once in ``info["adaptations"]``.
        """
        ti = team_index(team)
        if unit not in ("ground", "air"):
            raise ValueError(f"unit = {unit!r} is not allowed; expected 'ground' or 'air'")
        if when not in ("now", "reset"):
            raise ValueError(f"when = {when!r} is not allowed; expected 'now' or 'reset'")
        bad = set(stats) - set(_UNIT_FIELDS)
        if bad:
            raise ValueError(f"unknown unit stat {sorted(bad)[0]!r}; allowed: {', '.join(_UNIT_FIELDS)}, strength_bias")
        tc = self.config.team(ti)
        new_stats = dataclasses.replace(getattr(tc, unit), **stats)
        new_tc = dataclasses.replace(tc, **{unit: new_stats})
        if strength_bias is not None:
            new_tc = dataclasses.replace(new_tc, strength_bias=float(strength_bias))
        new_cfg = self.config.replace(**{TEAMS[ti]: new_tc})  # validates
        mask = np.ones(self.num_envs, np.bool_) if games is None else np.asarray(games, np.bool_)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"games has shape {mask.shape}; expected ({self.num_envs},) booleans")
        change = {"team": TEAMS[ti], "unit": unit, "when": when, "step": self.total_steps,
                  "games": int(mask.sum()), **stats}
        if strength_bias is not None:
            change["strength_bias"] = float(strength_bias)
        if games is None:
            self.config = new_cfg
        if when == "now":
            self._apply_team(new_cfg, ti, mask)
        else:
            self._scheduled.append((mask.copy(), {"cfg": new_cfg, "team": ti}))
        self._pending.append(change)

    def _apply_team(self, cfg: GameConfig, ti: int, mask: np.ndarray) -> None:
        tc = cfg.team(ti)
        s = self.state
        for k in self.layout.team_units(ti):
            air = bool(self.layout.is_air[k])
            st = tc.air if air else tc.ground
            s.speed[mask, k] = st.speed
            s.period[mask, k] = st.period
            s.strength[mask, k] = st.strength + (0.0 if air else tc.strength_bias)
            s.vision[mask, k] = st.vision
            s.attack_range[mask, k] = st.attack_range

    def _apply_scheduled(self, started: np.ndarray) -> None:
        keep = []
        for mask, ch in self._scheduled:
            now = mask & started
            if now.any():
                self._apply_team(ch["cfg"], ch["team"], now)
            rest = mask & ~started
            if rest.any():
                keep.append((rest, ch))
        self._scheduled = keep

    def set_composition(self, team: int | str, n_ground: int | None = None, n_air: int | None = None) -> None:
        """Change a team's number of ground units / UAVs from the next :meth:`reset` on (all games).

        The number of agents, and so the action space, may change: read the spaces again after reset.
        """
        ti = team_index(team)
        tc = self.config.team(ti)
        changes = {}
        if n_ground is not None:
            changes["n_ground"] = n_ground
        if n_air is not None:
            changes["n_air"] = n_air
        new_cfg = self.config.replace(**{TEAMS[ti]: dataclasses.replace(tc, **changes)})
        self._composition = new_cfg
        self._needs_reset = True
        self._pending.append({"team": TEAMS[ti], "when": "reset", "step": self.total_steps, **changes})

    def set_map_pool(self, pool: MapBank | MapConfig) -> None:
        """Play future episodes on ``pool`` (a :class:`MapBank`, or a :class:`MapConfig` to build one)."""
        if isinstance(pool, MapConfig):
            new_cfg = self.config.replace(map=pool)
            bank = load_bank(pool, min_spawn=min_spawn_cells(new_cfg))
            self.engine.set_pool(MapPool.from_bank(bank))
            self.config = new_cfg
        else:
            self.engine.set_pool(pool)
        self._pending.append({"map_pool": len(self.engine.pool), "when": "reset", "step": self.total_steps})

    # ------------------------------------------------------------------ misc
    def render(self, game: int = 0) -> np.ndarray:
        """An RGB frame of game ``game`` with the controlled team's observation beside it."""
        from ..game.render import render_frame

        return render_frame(self.state, game, team=self.team, cfg=self.config)

    def close(self) -> None:
        """Nothing to release; present for API symmetry."""
        return None
