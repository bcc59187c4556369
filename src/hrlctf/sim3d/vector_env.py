"""``N`` independent 3D games behind the batched interface of :class:`~hrlctf.envs.vector.CTFVectorEnv`.

:class:`Sim3DVectorEnv` holds ``num_envs`` :class:`~hrlctf.sim3d.gym_env.Sim3DEnv` games and steps them one
after another in this process (one ``step`` = one decision in every game). It presents what the PPO
:class:`~hrlctf.rl.trainer.Trainer` and the wrappers of :mod:`hrlctf.envs.wrappers` (``FrameStack``) use of the
2D batched env: ``reset(seed=)``, ``step(actions (N, A))`` with same-step autoreset, the spaces, ``agents`` /
``enemy_units`` / ``team`` / ``layout``, a batched :class:`~hrlctf.game.state.GameState` in ``state`` and the
2D env's ``info`` keys, so a policy trained in 2D is fine-tuned on the simulated robots by the same trainer
(:func:`hrlctf.sim3d.finetune.finetune`). The game rules are nowhere copied: each match's emulator calls the
2D engine.

Checkpoints (:meth:`Sim3DVectorEnv.get_state` / :meth:`~Sim3DVectorEnv.set_state`) do not copy MuJoCo,
controller, planner and emulator internals; they store each game's episode seed and the agent actions played
in its current episode, and a restore *replays* them: everything else in a match (physics, GPS noise,
controllers, the opponent's moves and random streams) is a deterministic function of the two. So a resumed
run continues bit for bit on the same machine and software versions; where a replay does not reproduce the
saved game (other MuJoCo or numpy builds, another CPU), the env warns and goes on from the replayed game.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ..envs.config import resolve_config, team_index
from ..envs.env_state import check_state_header, dict_diff
from ..game.config import GameConfig, to_dict
from ..game.engine import check_actions, min_spawn_cells
from ..game.maps import MapBank, load_bank
from ..game.state import REASONS, GameState, UnitLayout, new_state
from .config import SimConfig, sim_config
from .gym_env import Sim3DEnv

__all__ = ["Sim3DVectorEnv", "episode_seed", "STATE_FORMAT_3D"]

#: The ``format`` tag of :meth:`Sim3DVectorEnv.get_state`.
STATE_FORMAT_3D = "hrlctf.Sim3DVectorEnv"
_STATE_VERSION = 1
_STATE_KEYS = ("num_envs", "team", "config", "sim", "opponent", "base_seed", "needs_reset", "total_steps",
               "episodes", "episode_seeds", "actions", "game", "sim_time")
_SEED_SPAN = 2**62


def episode_seed(base: int, game: int, episode: int) -> int:
    """The game seed of episode ``episode`` (0 first) of game ``game`` after ``reset(seed=base)``.

    The first episode of game ``i`` plays seed ``base + i``, as :class:`~hrlctf.envs.vector.CTFVectorEnv`'s
    ``reset(seed=base)`` does (the same map, spawns and opponent streams as the 2D game); later episodes play
    independent seeds derived from ``(base, game, episode)``.
    """
    if episode == 0:
        return (int(base) + int(game)) % _SEED_SPAN
    s = np.random.SeedSequence([int(base), int(game), int(episode)]).generate_state(1, np.uint64)[0]
    return int(s >> np.uint64(2))


def _opponent_names(spec: str | Sequence[str]) -> list[str]:
    """An opponent spec (a name, ``"a,b:2"``, or a list of names) as a list of its tokens."""
    if isinstance(spec, str):
        return [s.strip() for s in spec.split(",") if s.strip()]
    return [str(s) for s in spec]


class Sim3DVectorEnv:
    """``num_envs`` 3D CTF games stepped one after another; the agent controls ``team``'s units.

    Parameters: ``config`` (a :class:`GameConfig`, preset name or TOML path; default ``thesis``), ``num_envs``,
    ``team``, ``opponent`` (a heuristic name, a comma-separated mixture such as ``"random,patrol:2"``, or a
    list of names: a pool sampled per game per episode, as in the 2D env; opponent *instances* are refused
    since every game has its own), ``seed`` (used by the first :meth:`reset` without one), ``overrides``
    (``key=value`` game settings), ``sim`` / ``sim_overrides`` (the 3D world, :class:`SimConfig`), ``pool`` (a
    :class:`MapBank` instead of the config's maps).

    Observations, actions, rewards, ``terminated`` / ``truncated`` and ``info`` (``team_reward``,
    ``enemy_reward``, ``died`` (N, U), ``killers``, ``captured_by`` (N, 2), ``winner``, ``reason``,
    ``episode_length``, ``final_idx``, ``final_obs``, ``final_state``, ``final_opponent`` with an opponent
    pool) are those of :class:`~hrlctf.envs.vector.CTFVectorEnv`, plus ``sim_time`` (N,) simulated seconds
    and ``faults`` (N,) planner faults of the step's decision. Finished games restart in the same step
    (episode seeds: :func:`episode_seed`). :attr:`state` is a batched copy of the games' current 2D states
    (refreshed after every reset and step; ``state.episode`` counts the episodes started in each slot);
    writing to it does not change the games. The live games are :attr:`envs` (each ``envs[i].match``).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: GameConfig | str | None = "thesis", num_envs: int = 1, team: int | str = "blue",
                 opponent: str | Sequence[str] = "random", seed: int | None = None,
                 overrides: Sequence[str] = (), sim: SimConfig | None = None, sim_overrides: Sequence[str] = (),
                 pool: MapBank | None = None):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is not allowed; expected an integer >= 1")
        if not isinstance(opponent, (str, list, tuple)) or not all(isinstance(s, str) for s in opponent):
            raise TypeError(f"opponent = {opponent!r} is not allowed; expected a heuristic name, a comma-separated "
                            "mixture or a list of names (each 3D game builds its own opponent)")
        self._check_seed(seed)
        self.config: GameConfig = resolve_config(config, list(overrides), default="thesis")
        self.sim: SimConfig = sim_config(list(sim_overrides), sim)
        self.num_envs = num_envs
        self.team = team_index(team)
        self._opponent_spec: str | list[str] = opponent if isinstance(opponent, str) else list(opponent)
        bank = pool if pool is not None else load_bank(self.config.map, min_spawn=min_spawn_cells(self.config))
        #: The games (one :class:`Sim3DEnv` each, built on one shared map bank).
        self.envs: list[Sim3DEnv] = [
            Sim3DEnv(self.config, team=self.team, opponent=self._opponent_spec, sim=self.sim, pool=bank)
            for _ in range(num_envs)
        ]
        e0 = self.envs[0]
        self.layout: UnitLayout = UnitLayout.from_config(self.config)
        self.agents = self.layout.team_units(self.team)
        self.n_agents = int(self.agents.size)
        self.enemy_units = self.layout.team_units(1 - self.team)
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self.observation_space = gym.spaces.Box(0, 1, (num_envs, *e0.observation_space.shape), np.uint8)
        self.action_space = gym.spaces.MultiDiscrete(np.full((num_envs, self.n_agents), 5, np.int64))
        #: The games' current 2D states, batched (a copy: see the class docstring).
        self.state: GameState = new_state(self.config, num_envs)
        self._obs = np.zeros(self.observation_space.shape, np.uint8)
        self._seed = seed
        self._base_seed = 0
        self._episodes = np.zeros(num_envs, np.int64)  # episodes started in each slot
        self._episode_seeds = np.zeros(num_envs, np.int64)
        self._history: list[list[np.ndarray]] = [[] for _ in range(num_envs)]  # agent actions of the episode
        self._needs_reset = True
        self.total_steps = 0

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _check_seed(seed: Any) -> None:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= seed < _SEED_SPAN):
            raise ValueError(f"seed = {seed!r} is not allowed; expected an integer in 0..2**62-1")

    def _sync(self, i: int) -> None:
        """Copy game ``i``'s emulator state into row ``i`` of :attr:`state`."""
        st = self.envs[i].match.emulator.state
        for f in dataclasses.fields(st):
            v = getattr(st, f.name)
            if isinstance(v, np.ndarray):
                getattr(self.state, f.name)[i] = v[0]
        self.state.episode[i] = self._episodes[i]

    def _start(self, i: int) -> np.ndarray:
        """Start the next episode of game ``i``; returns its first observation."""
        seed = episode_seed(self._base_seed, i, int(self._episodes[i]))
        obs, _ = self.envs[i].reset(seed=seed)
        self._episode_seeds[i] = seed
        self._episodes[i] += 1
        self._history[i] = []
        self._sync(i)
        return obs

    # ------------------------------------------------------------------ gym-like API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start new episodes in all games. ``seed``: game ``i``'s first episode plays seed ``seed + i`` (the
        2D env's ``reset(seed)`` games) and its later ones :func:`episode_seed`; without a seed the games go on
        with their next episode seeds (the constructor's ``seed``, or a random one, on the first reset)."""
        if options:
            raise ValueError(f"unknown reset option {sorted(options)[0]!r}; Sim3DVectorEnv takes none")
        if seed is None:
            seed = self._seed
            self._seed = None
        self._check_seed(seed)
        if seed is not None or self._needs_reset:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(2))
            self._base_seed = int(seed)
            self._episodes[:] = 0
        for i in range(self.num_envs):
            self._obs[i] = self._start(i)
        self._needs_reset = False
        return self._obs.copy(), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One decision in every game with ``actions`` (N, agents) in the controlled team's canonical frame.

        Returns ``obs, rewards (N, agents) float32, terminated (N,), truncated (N,), info`` (class docstring).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = check_actions(actions, (self.num_envs, self.n_agents))
        n, u, t = self.num_envs, self.layout.n_units, self.team
        rewards = np.zeros((n, self.n_agents), np.float32)
        team_reward = np.zeros((n, 2), np.float32)
        died = np.zeros((n, u), np.bool_)
        killers = np.zeros((n, u), np.uint64)
        captured = np.full((n, 2), -1, np.int16)
        term = np.zeros(n, np.bool_)
        trunc = np.zeros(n, np.bool_)
        winner = np.full(n, -1, np.int8)
        reason = np.zeros(n, np.int8)
        length = np.zeros(n, np.int32)
        sim_time = np.zeros(n)
        faults = np.zeros(n, np.int64)
        final_obs, final_states, final_names = [], [], []
        for i, env in enumerate(self.envs):
            m = env.match
            t0, f0 = m.world.time, len(m.faults)
            obs, _, te, tr, _ = env.step(a[i])
            self._history[i].append(a[i].copy())
            res = m.results[-1]
            rewards[i] = res.agent_reward[0, self.agents]
            team_reward[i] = res.team_reward[0]
            died[i], killers[i], captured[i] = res.died[0], res.killers[0], res.captured_by[0]
            term[i], trunc[i] = te, tr
            sim_time[i], faults[i] = m.world.time - t0, len(m.faults) - f0
            if te or tr:
                st = m.emulator.state
                winner[i], reason[i], length[i] = st.winner[0], st.reason[0], st.t[0]
                ended = st.copy()
                ended.episode[:] = self._episodes[i]
                final_obs.append(obs)
                final_states.append(ended)
                if hasattr(env.opponent, "current_names"):
                    final_names.append(env.opponent.current_names()[0])
                obs = self._start(i)
            else:
                self._sync(i)
            self._obs[i] = obs
        self.total_steps += 1
        final_idx = np.flatnonzero(term | trunc)
        info: dict[str, Any] = {
            "team_reward": team_reward[:, t].copy(),
            "enemy_reward": team_reward[:, 1 - t].copy(),
            "died": died,
            "killers": killers,
            "captured_by": captured,
            "final_idx": final_idx,
            "final_obs": np.stack(final_obs) if final_obs else None,
            "final_state": _stack_states(final_states) if final_states else None,
            "winner": winner,
            "reason": reason,
            "episode_length": length,
            "sim_time": sim_time,
            "faults": faults,
        }
        if final_names:
            info["final_opponent"] = np.array(final_names, dtype=object)
        return self._obs.copy(), rewards, term, trunc, info

    @staticmethod
    def reason_name(code: int) -> str:
        """The end reason for a code in ``info["reason"]``."""
        return REASONS[int(code)]

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """The env's state as plain data, for resumption by replay (see the module docstring).

        Holds the configs (game, sim), the team, the opponent spec, the base seed, the per-game episode
        counters and current episode seeds, the agent actions of each game's current episode ((T_i, A) int8),
        the batched game arrays and each game's simulated time (to check the replay), the step counter and
        whether a reset is due. :func:`hrlctf.envs.vector.state_to_tensors` makes it ``torch.save``-able;
        wrappers add their fields as for the 2D env.
        """
        out: dict[str, Any] = {
            "format": STATE_FORMAT_3D,
            "version": _STATE_VERSION,
            "num_envs": self.num_envs,
            "team": self.team,
            "config": to_dict(self.config),
            "sim": to_dict(self.sim),
            "opponent": _opponent_names(self._opponent_spec),
            "base_seed": int(self._base_seed),
            "needs_reset": bool(self._needs_reset),
            "total_steps": int(self.total_steps),
            "episodes": self._episodes.copy(),
            "episode_seeds": self._episode_seeds.copy(),
            "actions": [np.array(h, np.int8).reshape(len(h), self.n_agents) for h in self._history],
            "game": {f.name: getattr(self.state, f.name).copy() for f in dataclasses.fields(self.state)
                     if isinstance(getattr(self.state, f.name), np.ndarray)},
            "sim_time": np.array([e.match.world.time if e.match is not None else 0.0 for e in self.envs]),
            "wrappers": [],
        }
        if self._seed is not None:
            out["seed"] = int(self._seed)
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` result: rebuild every game from its episode seed and replay its actions.

        The env must have been built with the same game and sim configs, ``num_envs``, team and opponents;
        otherwise ``ValueError`` naming the mismatch (nothing is changed). A replay that does not reproduce the
        saved game exactly (other machine or library builds) gives a ``RuntimeWarning`` and the game goes on
        from where the replay got to (a replay that ends the episode early restarts it from its seed).
        Restore a wrapped env through its outermost wrapper.
        """
        saved = state.get("wrappers") if isinstance(state, dict) else None
        if saved:
            raise ValueError(f"wrapper stack mismatch: the state was saved through wrappers {saved} (innermost "
                             "first), this env has none; restore it through the same wrapper stack")
        self._check_state(state)
        self._apply_state(state)

    def _check_state(self, state: dict[str, Any]) -> None:
        """Raise ``ValueError`` naming the first mismatch if ``state`` cannot be restored (changes nothing)."""
        check_state_header(state, "Sim3DVectorEnv", STATE_FORMAT_3D, _STATE_VERSION, _STATE_KEYS, self.num_envs,
                           self.team)
        for key, mine in (("config", to_dict(self.config)), ("sim", to_dict(self.sim))):
            diff = dict_diff(state[key], mine)
            if diff:
                raise ValueError(f"{key} mismatch (build the env with the settings the state was saved from): "
                                 + "; ".join(diff[:6]) + (f" (and {len(diff) - 6} more)" if len(diff) > 6 else ""))
        if list(state["opponent"]) != _opponent_names(self._opponent_spec):
            raise ValueError(f"opponent mismatch: the state played {list(state['opponent'])}, this env "
                             f"{_opponent_names(self._opponent_spec)}")
        acts = state["actions"]
        if not isinstance(acts, list) or len(acts) != self.num_envs or any(
                not isinstance(h, np.ndarray) or h.ndim != 2 or h.shape[1] != self.n_agents for h in acts):
            raise ValueError(f"actions mismatch: expected {self.num_envs} arrays of shape (T, {self.n_agents})")
        for key in ("episodes", "episode_seeds", "sim_time"):
            if np.shape(state[key]) != (self.num_envs,):
                raise ValueError(f"{key} mismatch: shape {np.shape(state[key])}, expected ({self.num_envs},)")
        game = state["game"]
        for f in dataclasses.fields(self.state):
            cur = getattr(self.state, f.name)
            if isinstance(cur, np.ndarray):
                v = game.get(f.name) if isinstance(game, dict) else None
                if not isinstance(v, np.ndarray) or v.shape != cur.shape or v.dtype != cur.dtype:
                    raise ValueError(f"game array {f.name!r} mismatch: expected {cur.shape} {cur.dtype}")

    def _apply_state(self, state: dict[str, Any]) -> None:
        """Replay ``state`` (already checked by :meth:`_check_state`) into the games."""
        self._base_seed = int(state["base_seed"])
        self._seed = state.get("seed")
        self.total_steps = int(state["total_steps"])
        self._needs_reset = bool(state["needs_reset"])
        if self._needs_reset:  # never reset: nothing to replay
            self._episodes[:] = np.asarray(state["episodes"])
            return
        game = state["game"]
        for i, env in enumerate(self.envs):
            seed = int(state["episode_seeds"][i])
            hist = [np.asarray(a, np.int8) for a in state["actions"][i]]
            obs, _ = env.reset(seed=seed)
            ended_early = False
            for j, a in enumerate(hist):
                obs, _, te, tr, _ = env.step(a)
                if te or tr:  # a saved episode never ends within its history (it would have restarted)
                    warnings.warn(f"game {i} did not replay as saved (its episode ended after {j + 1} of "
                                  f"{len(hist)} decisions); it restarts from its episode seed", RuntimeWarning,
                                  stacklevel=3)
                    obs, _ = env.reset(seed=seed)
                    hist, ended_early = [], True
                    break
            self._episode_seeds[i] = seed
            self._episodes[i] = int(state["episodes"][i])
            self._history[i] = [a.copy() for a in hist]
            self._sync(i)
            self._obs[i] = obs
            same = all(np.array_equal(getattr(self.state, k)[i], v[i]) for k, v in game.items())
            if not ended_early and not (same and env.match.world.time == float(state["sim_time"][i])):
                warnings.warn(f"game {i} did not replay exactly (another machine or MuJoCo/numpy build?); it goes "
                              "on from the replayed game", RuntimeWarning, stacklevel=3)

    def close(self) -> None:
        """Free every game's renderer (may be called any number of times)."""
        for e in self.envs:
            e.close()


def _stack_states(states: list[GameState]) -> GameState:
    """One batched :class:`GameState` of single-game states (same layout), in order."""
    first = states[0]
    return dataclasses.replace(first, **{
        f.name: np.concatenate([getattr(s, f.name) for s in states])
        for f in dataclasses.fields(first) if isinstance(getattr(first, f.name), np.ndarray)
    })
