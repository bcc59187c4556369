"""The native batched environment: ``N`` games, one controlled team, a heuristic opponent.

Observations come in the controlled team's canonical orientation and actions are taken in it too
(see :mod:`hrlctf.game.observe`), so one policy can play either side. Finished games reset
automatically in the same step ("same-step" autoreset): the returned observation of such a game is
the first of its next episode and the last one of the finished episode is in
``info["final_obs"]`` (rows ``info["final_idx"]``; ``info["final_state"]`` is the
:class:`~hrlctf.game.state.GameState` of those games as they ended; with a sampled opponent pool,
``info["final_opponent"]`` names who played them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from ..game.config import ConfigError, GameConfig, MapConfig, from_dict, to_dict
from ..game.engine import Engine, MapPool, check_actions, min_spawn_cells
from ..game.maps import MapBank, load_bank
from ..game.observe import Observer, to_world_actions
from ..game.rng import check_seed, game_seeds
from ..game.state import REASONS, GameState, UnitLayout, check_memory, new_state
from .config import TEAMS, resolve_config, team_index
from .decisions import check_decisions
from .env_state import (
    check_array,
    check_state_header,
    dict_diff,
    plain_data,
    pool_digest,
    state_from_tensors,
    state_to_tensors,
)
from .opponents import Opponent, make_opponent

__all__ = ["CTFVectorEnv", "resolve_config", "team_index", "TEAMS", "state_to_tensors", "state_from_tensors"]

_UNIT_FIELDS = ("speed", "period", "strength", "vision", "attack_range")


#: Version of the :meth:`CTFVectorEnv.get_state` format.
STATE_VERSION = 1
_STATE_FORMAT = "hrlctf.CTFVectorEnv"
_STATE_KEYS = (
    "num_envs",
    "team",
    "base_config",
    "config",
    "engine_config",
    "pool_digest",
    "pool_size",
    "total_steps",
    "needs_reset",
    "game",
    "observer",
    "pending",
    "scheduled",
    "opponent",
)


def game_bytes(cfg: GameConfig, team: int = 0) -> int:
    """An estimate of the memory one game of a :class:`CTFVectorEnv` takes: its :class:`GameState` arrays and its
    observer's buffers, twice (the observation handed out is a copy of them at episode ends)."""
    one = new_state(cfg, 1)
    observer = Observer.for_game(one, team, cfg)
    state = sum(getattr(one, f.name).nbytes for f in dataclasses.fields(one)
                if isinstance(getattr(one, f.name), np.ndarray))
    buffers = sum(v.nbytes for v in vars(observer).values() if isinstance(v, np.ndarray))
    return int(state + 2 * buffers)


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
        self._base_config = self.config  # what the env was built with (set_state refuses another)
        self.num_envs = num_envs
        self.team = team_index(team)
        check_memory(num_envs * game_bytes(self.config, self.team), "num_envs", num_envs,
                     f"{num_envs} games of {self.config.map.height}x{self.config.map.width} with their observations")
        self.copy = copy
        self.parallel = parallel
        self._opponent_spec = opponent
        self.engine = Engine(self.config, pool, parallel=parallel)
        check_decisions(self.engine, (self.team,), f"the controlled team {TEAMS[self.team]!r} of CTFVectorEnv")
        self._pending: list[dict[str, Any]] = []
        self._scheduled: list[tuple[np.ndarray, dict[str, Any]]] = []
        self._composition: GameConfig | None = None
        self._seed = None if seed is None else check_seed(seed, "seed")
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
        self.observer = Observer.for_game(self.state, self.team, cfg, parallel=self._use_parallel())
        spec = self._opponent_spec
        self.opponent = spec if isinstance(spec, Opponent) else make_opponent(spec, cfg, 1 - self.team)
        self.single_observation_space = gym.spaces.Box(0, 1, self.observer.shape, np.uint8)
        self.single_action_space = gym.spaces.MultiDiscrete(np.full(self.n_agents, 5, np.int64))
        self.observation_space = gym.spaces.Box(0, 1, (self.num_envs, *self.observer.shape), np.uint8)
        self.action_space = gym.spaces.MultiDiscrete(np.full((self.num_envs, self.n_agents), 5, np.int64))
        self._actions = np.zeros((self.num_envs, self.layout.n_units), np.int8)
        # per-game base strengths and team biases behind state.strength (adapt changes either)
        self._base_strength = np.zeros((self.num_envs, self.layout.n_units), np.float32)
        for k in range(self.layout.n_units):
            tc = cfg.team(int(self.layout.team[k]))
            self._base_strength[:, k] = (tc.air if self.layout.is_air[k] else tc.ground).strength
        self._team_bias = np.tile(np.array([cfg.blue.strength_bias, cfg.red.strength_bias], np.float32),
                                  (self.num_envs, 1))
        self._result = None
        self._needs_reset = True

    def _use_parallel(self) -> bool:
        if self.parallel is not None:
            return self.parallel
        from ..game.engine import PARALLEL_THRESHOLD

        return self.num_envs >= PARALLEL_THRESHOLD

    # ------------------------------------------------------------------ gym-like API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start new episodes in all games. ``seed`` (an integer in ``[0, 2**64)``) seeds game ``i`` with
        ``(seed + i) mod 2**64``.

        ``options["map_ids"]`` fixes the map of each game (index into the pool, -1 = draw one).
        """
        if seed is not None:
            seed = check_seed(seed, "seed")
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options = {options!r} is not allowed; expected None or a dict such as "
                             "{'map_ids': [...]}")
        if self._composition is not None:
            engine = Engine(self._composition, self.engine.pool, self.parallel)
            check_decisions(engine, (self.team,), f"the controlled team {TEAMS[self.team]!r} of CTFVectorEnv")
            self.config, self._composition, self.engine = self._composition, None, engine
            self._build()
        if seed is None:
            seed = self._seed
            self._seed = None
        if seed is not None or self._needs_reset:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1)[0])
            seeds = game_seeds(seed, self.num_envs)
            self.engine.seed(self.state, seeds)
            self.opponent.seed(seeds)
        map_ids = None
        if options:
            unknown = set(options) - {"map_ids"}
            if unknown:
                raise ValueError(f"unknown reset option {sorted(unknown)[0]!r}; allowed: map_ids")
            map_ids = options["map_ids"]
        mask = np.ones(self.num_envs, np.bool_)
        self.engine.reset(self.state, mask, map_ids)
        self._apply_scheduled(mask)
        self.opponent.reset(self.state, mask)
        self._needs_reset = False
        obs = self.observer.observe(self.state)
        return self._out(obs), self._info(None)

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
        res = self.engine.step(self.state, acts, self._result, validate=False, redecide=self._redecide)
        self._result = res
        self.total_steps += 1
        done = res.terminated | res.truncated
        info_done = done.copy()
        obs = self.observer.observe(self.state, np.zeros(self.num_envs, np.bool_))
        final_idx = np.flatnonzero(done)
        final_obs = obs[final_idx].copy() if final_idx.size else None
        final_state = self.state.take(final_idx) if final_idx.size else None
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
        info["final_state"] = final_state
        if final_opponent is not None:
            info["final_opponent"] = final_opponent
        info["winner"] = np.where(info_done, winner, -1).astype(np.int8)
        info["reason"] = np.where(info_done, reason, 0).astype(np.int8)
        info["episode_length"] = np.where(info_done, length, 0)
        return (self._out(obs), rewards.copy(), res.terminated.copy(), res.truncated.copy(), info)

    def _redecide(self, state: GameState, phase: int) -> np.ndarray:
        """A later decision phase of a step (a faster opponent): the opponent decides again on the new state."""
        self._actions[:, self.enemy_units] = self.opponent.act(state)
        return self._actions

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

        Only the named fields change. ``when="now"`` applies mid-episode (to ``games``: a boolean mask
        of shape (N,), default all); ``when="reset"`` applies to each game at its next episode start.
        Changes to all games also update :attr:`config` (the config new episodes use once every
        scheduled change has been applied). Every change is reported once in ``info["adaptations"]``.
        """
        ti = team_index(team)
        if unit not in ("ground", "air"):
            raise ValueError(f"unit = {unit!r} is not allowed; expected 'ground' or 'air'")
        if when not in ("now", "reset"):
            raise ValueError(f"when = {when!r} is not allowed; expected 'now' or 'reset'")
        bad = set(stats) - set(_UNIT_FIELDS)
        if bad:
            raise ValueError(f"unknown unit stat {sorted(bad)[0]!r}; allowed: {', '.join(_UNIT_FIELDS)}, strength_bias")
        if not stats and strength_bias is None:
            raise ValueError(f"adapt() got no change; give one of {', '.join(_UNIT_FIELDS)} or strength_bias")
        if unit == "air" and stats and self.config.team(ti).n_air == 0:
            raise ValueError(f"unit = 'air' but {TEAMS[ti]} has no UAVs (n_air = 0)")
        if games is None:
            mask = np.ones(self.num_envs, np.bool_)
        else:
            mask = np.asarray(games)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(f"games must be a boolean mask of shape ({self.num_envs},); got {mask.dtype} "
                                 f"{mask.shape}")
        new_cfg = self._changed(self.config, ti, unit, stats, strength_bias)  # validates types and ranges
        if self._composition is not None:
            self._composition = self._changed(self._composition, ti, unit, stats, strength_bias)
        change = {"team": TEAMS[ti], "unit": unit, "when": when, "step": self.total_steps,
                  "games": int(mask.sum()), **stats}
        if strength_bias is not None:
            change["strength_bias"] = float(strength_bias)
        if games is None:
            self.config = new_cfg
        entry = {"cfg": new_cfg, "team": ti, "unit": unit, "stats": dict(stats), "strength_bias": strength_bias}
        if when == "now":
            self._apply_change(entry, mask)
        else:
            self._scheduled.append((mask.copy(), entry))
        self._pending.append(change)

    @staticmethod
    def _changed(cfg: GameConfig, ti: int, unit: str, stats: dict[str, Any], bias: float | None) -> GameConfig:
        tc = cfg.team(ti)
        new_tc = dataclasses.replace(tc, **{unit: dataclasses.replace(getattr(tc, unit), **stats)})
        if bias is not None:
            new_tc = dataclasses.replace(new_tc, strength_bias=bias)
        return cfg.replace(**{TEAMS[ti]: new_tc})

    def _apply_change(self, entry: dict[str, Any], mask: np.ndarray) -> None:
        """Write only the changed fields of one adaptation into the games of ``mask``."""
        ti, unit, stats, bias = entry["team"], entry["unit"], entry["stats"], entry["strength_bias"]
        s = self.state
        units = self.layout.team_units(ti)
        typed = units[self.layout.is_air[units] == (unit == "air")]
        rows = np.flatnonzero(mask)
        for name, value in stats.items():
            if name != "strength":
                getattr(s, name)[np.ix_(rows, typed)] = value
        ground = units[~self.layout.is_air[units]]
        if bias is not None or "strength" in stats:
            # effective ground strength = base strength + team bias; keep both per game
            if "strength" in stats:
                self._base_strength[np.ix_(rows, typed)] = stats["strength"]
            if bias is not None:
                self._team_bias[rows, ti] = bias
                s.strength_bias[np.ix_(rows, ground)] = self._team_bias[rows, ti][:, None]
            s.strength[np.ix_(rows, units)] = self._base_strength[np.ix_(rows, units)]
            s.strength[np.ix_(rows, ground)] += self._team_bias[rows, ti][:, None]

    def _apply_scheduled(self, started: np.ndarray) -> None:
        keep = []
        for mask, ch in self._scheduled:
            now = mask & started
            if now.any():
                self._apply_change(ch, now)
            rest = mask & ~started
            if rest.any():
                keep.append((rest, ch))
        self._scheduled = keep

    def set_composition(self, team: int | str, n_ground: int | None = None, n_air: int | None = None) -> None:
        """Change a team's number of ground units / UAVs from the next :meth:`reset` on (all games).

        Calls combine (each starts from the pending composition). The number of agents, and so the
        action space, may change: read the spaces again after reset. Wrappers that size buffers by the
        observation (FrameStack) resize at that reset.
        """
        ti = team_index(team)
        base = self._composition if self._composition is not None else self.config
        tc = base.team(ti)
        changes = {}
        if n_ground is not None:
            changes["n_ground"] = n_ground
        if n_air is not None:
            changes["n_air"] = n_air
        if not changes:
            raise ValueError("set_composition() got no change; give n_ground and/or n_air")
        new_cfg = base.replace(**{TEAMS[ti]: dataclasses.replace(tc, **changes)})  # validates
        need, have = min_spawn_cells(new_cfg), int(self.engine.pool.spawn_count.min())
        if need > have:
            raise ConfigError(f"{TEAMS[ti]}: {changes} needs {need} spawn cells per team but a map of the pool "
                              f"has only {have}; use smaller teams or a larger map")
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

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """The complete state of the env as plain data (arrays are copies), for exact resumption.

        Holds the game arrays (:class:`GameState`), the observer's buffers, the config the env was
        built with, the current one (after adaptation knobs) and the engine's, a digest of the map
        pool (not the maps), pending ``info["adaptations"]`` reports, adaptations scheduled for the
        next episode start, a pending composition change, the step counter, whether a reset is due,
        and the opponent's state. Values are numpy arrays, ints, floats, strs, bools and nested
        dicts/lists of those; :func:`state_to_tensors` makes it ``torch.save``-able. Wrappers add
        their own fields (see :meth:`hrlctf.envs.wrappers.VectorWrapper.get_state`).
        """
        s = self.state
        obs = self.observer
        observer = {
            "frames": obs.frames.copy(),
            "seen": obs.seen.copy(),
            "prev_pos": obs.prev_pos.copy(),
            "prev_alive": obs.prev_alive.copy(),
        }
        if obs.out is not obs.frames:
            observer["out"] = obs.out.copy()
        out: dict[str, Any] = {
            "format": _STATE_FORMAT,
            "version": STATE_VERSION,
            "num_envs": self.num_envs,
            "team": self.team,
            "base_config": to_dict(self._base_config),
            "config": to_dict(self.config),
            "engine_config": to_dict(self.engine.cfg),
            "pool_digest": pool_digest(self.engine.pool),
            "pool_size": len(self.engine.pool),
            "total_steps": int(self.total_steps),
            "needs_reset": bool(self._needs_reset),
            "game": {
                f.name: getattr(s, f.name).copy()
                for f in dataclasses.fields(s)
                if isinstance(getattr(s, f.name), np.ndarray)
            },
            "observer": observer,
            "pending": plain_data(self._pending),
            "base_strength": self._base_strength.copy(),
            "team_bias": self._team_bias.copy(),
            "scheduled": [
                {"games": mask.copy(), "team": int(ch["team"]), "config": to_dict(ch["cfg"]), "unit": ch["unit"],
                 "stats": plain_data(ch["stats"]),
                 "strength_bias": float("nan") if ch["strength_bias"] is None else float(ch["strength_bias"])}
                for mask, ch in self._scheduled
            ],
            "opponent": self.opponent.get_state(),
            "wrappers": [],
        }
        if self._seed is not None:
            out["seed"] = int(self._seed)
        if self._composition is not None:
            out["composition"] = to_dict(self._composition)
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` result so that the env continues exactly as the saved one would.

        The env must have been built with the same config, ``num_envs``, team, opponent, map pool
        and wrappers (none here; restore a wrapped env through its outermost wrapper). Changes made
        since construction (adaptation knobs, a composition change, ``set_map_pool`` with a
        :class:`MapConfig`) are re-applied from the state; a pool given as a :class:`MapBank` must be
        given again. On a mismatch raises ``ValueError`` naming it and leaves the env unchanged.
        """
        saved = state.get("wrappers") if isinstance(state, dict) else None
        if saved:
            raise ValueError(
                f"wrapper stack mismatch: the state was saved through wrappers {saved} (innermost first), "
                "this env has none; restore it through the same wrapper stack"
            )
        self._apply_state(state)

    def _check_state(self, state: dict[str, Any]) -> None:
        """Raise ``ValueError`` naming the first mismatch if ``state`` cannot be restored (changes nothing)."""
        self._prepare_state(state)

    def _apply_state(self, state: dict[str, Any]) -> None:
        """Check ``state`` against this env (raising before any change), then restore it."""
        self._commit_state(state, self._prepare_state(state))

    def _prepare_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Validate ``state`` and decode what :meth:`_commit_state` needs; changes nothing."""
        check_state_header(state, "CTFVectorEnv", _STATE_FORMAT, STATE_VERSION, _STATE_KEYS, self.num_envs,
                           self.team)
        diff = dict_diff(state["base_config"], to_dict(self._base_config))
        if diff:
            more = f" (and {len(diff) - 6} more)" if len(diff) > 6 else ""
            raise ValueError(
                "config mismatch (build the env with the config the state was saved from): "
                + "; ".join(diff[:6])
                + more
            )
        cfg = from_dict(GameConfig, state["config"])
        engine_cfg = from_dict(GameConfig, state["engine_config"])
        composition = from_dict(GameConfig, state["composition"]) if "composition" in state else None
        scheduled = [
            (np.array(e["games"], np.bool_), {
                "cfg": from_dict(GameConfig, e["config"]), "team": int(e["team"]), "unit": str(e["unit"]),
                "stats": dict(e["stats"]),
                "strength_bias": None if e["strength_bias"] != e["strength_bias"] else float(e["strength_bias"]),
            })
            for e in state["scheduled"]
        ]
        for mask, _ in scheduled:
            if mask.shape != (self.num_envs,):
                raise ValueError(f"scheduled adaptation mismatch: games mask of shape {mask.shape}")
        # the map pool: this env's, or one rebuilt from a MapConfig the saved env switched to
        pool = self.engine.pool
        digest = state["pool_digest"]
        if pool_digest(pool) != digest:
            rebuilt = None
            if cfg.map != self.config.map:
                try:
                    bank = load_bank(cfg.map, min_spawn=min_spawn_cells(cfg))
                except Exception:  # cannot be rebuilt here: reported as a pool mismatch below
                    bank = None
                if bank is not None and pool_digest(bank) == digest:
                    rebuilt = MapPool.from_bank(bank)
            if rebuilt is None:
                raise ValueError(
                    f"map pool mismatch: the state was saved on a pool of {state['pool_size']} maps (digest "
                    f"{digest[:12]}), this env plays {len(pool)} maps (digest {pool_digest(pool)[:12]}); build it "
                    "with the same pool= (or set_map_pool the same bank) before set_state"
                )
            pool = rebuilt
        lay = UnitLayout.from_config(engine_cfg)
        rebuild = (lay.n_ground, lay.n_air) != (self.layout.n_ground, self.layout.n_air)
        # the arrays must fit the (possibly rebuilt) batch
        if rebuild:
            target = new_state(engine_cfg, self.num_envs)
            target_obs = Observer.for_game(target, self.team, cfg)
        else:
            target, target_obs = self.state, self.observer
        game = state["game"]
        fields = [f.name for f in dataclasses.fields(target) if isinstance(getattr(target, f.name), np.ndarray)]
        if not isinstance(game, dict) or set(game) != set(fields):
            extra = sorted(set(game) ^ set(fields)) if isinstance(game, dict) else fields
            raise ValueError(f"game state mismatch: arrays {extra} are in one of the state and the env only")
        for f in dataclasses.fields(target):
            cur = getattr(target, f.name)
            if isinstance(cur, np.ndarray):
                check_array(f"game array {f.name!r}", game.get(f.name), cur)
        ob = state["observer"]
        if not isinstance(ob, dict) or not set(ob) <= {"frames", "seen", "prev_pos", "prev_alive", "out"}:
            raise ValueError("observer mismatch: the state's buffers are not frames/seen/prev_pos/prev_alive/out")
        for name in ("frames", "seen", "prev_pos", "prev_alive"):
            check_array(f"observer buffer {name!r}", ob.get(name), getattr(target_obs, name))
        if (target_obs.out is not target_obs.frames) != ("out" in ob):
            raise ValueError("observer mismatch: obs.mode / obs.self_channel / obs.clock differ")
        if "out" in ob:
            check_array("observer buffer 'out'", ob["out"], target_obs.out)
        self.opponent._check_state(state["opponent"])
        return {
            "cfg": cfg,
            "engine_cfg": engine_cfg,
            "pool": pool,
            "rebuild": rebuild,
            "composition": composition,
            "scheduled": scheduled,
        }

    def _commit_state(self, state: dict[str, Any], plan: dict[str, Any]) -> None:
        """Restore a state checked by :meth:`_prepare_state` (``plan`` is what that returned)."""
        cfg, engine_cfg, pool = plan["cfg"], plan["engine_cfg"], plan["pool"]
        game, ob = state["game"], state["observer"]
        self.config = cfg
        if engine_cfg != self.engine.cfg:
            self.engine = Engine(engine_cfg, pool, self.parallel)
        elif pool is not self.engine.pool:
            self.engine.set_pool(pool)
        if plan["rebuild"]:
            self._build()
        for name, arr in game.items():
            getattr(self.state, name)[...] = arr
        for name, arr in ob.items():  # in place: the observer's out may be its frames buffer
            getattr(self.observer, name)[...] = arr
        self.opponent._apply_state(state["opponent"])
        self._pending = plain_data(state["pending"])
        self._base_strength[...] = state["base_strength"]
        self._team_bias[...] = state["team_bias"]
        self._scheduled = plan["scheduled"]
        self._composition = plan["composition"]
        self._seed = state.get("seed")
        self.total_steps = int(state["total_steps"])
        self._needs_reset = bool(state["needs_reset"])

    # ------------------------------------------------------------------ misc
    def render(self, game: int = 0) -> np.ndarray:
        """An RGB frame of game ``game`` with the controlled team's observation beside it."""
        from ..game.render import render_frame

        return render_frame(self.state, game, team=self.team, cfg=self.config)

    def close(self) -> None:
        """Nothing to release; present for API symmetry."""
        return None
