"""One CTF game as a PettingZoo ``ParallelEnv``: every unit of both teams is an agent.

Agents are named ``"{team}_{kind}_{i}"`` in the engine's unit order: ``blue_ground_0`` ...,
``blue_air_0`` ..., ``red_ground_0`` ..., ``red_air_0`` ... (``i`` counts units of one team and
kind). ``possible_agents`` never changes; ``agents`` holds the units still in play:

* a ground unit killed in a step gets ``terminated=True`` in that step and is absent from
  ``agents`` (and from the dicts of later steps) afterwards;
* when the game ends every agent still in play gets ``terminated=True`` (capture or elimination)
  or ``truncated=True`` (step limit) and ``agents`` becomes empty (a unit killed in the last step
  is terminated, not truncated). UAVs never die, so they leave only at the game's end.

Each agent observes its team's view in that team's *canonical orientation* (red's view rotated 180
degrees) and acts in that frame: ``Discrete(5)`` (stay, up, right, down, left). Under
``cfg.obs.mode == "team"`` the observation is the team frame plus a self channel marking the agent
(``(C + 1, H, W)``), so agents of one team can be told apart; under ``"agent"`` it is the agent's
egocentric crop (``(C', 2H - 1, 2W - 1)``, with a self channel when ``cfg.obs.self_channel``).
Rewards are the engine's per-unit rewards (``StepResult.agent_reward``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo.utils.env import ParallelEnv

from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.maps import MapBank
from ..game.observe import N_CHANNELS, Observer, team_frames
from ..game.rng import game_seeds
from ..game.state import REASONS, GameState, StepResult
from .config import TEAMS, resolve_config
from .decisions import check_decisions
from .gym_env import ENV_VERSION, SEED_MAX, check_options, check_seed, reset_map_ids

__all__ = ["CTFParallelEnv", "parallel_env", "agent_names"]

_WINNERS = ("blue", "red", "draw")
_MOVES = "stay, up, right, down, left"


def agent_names(cfg: GameConfig) -> list[str]:
    """The agent names of ``cfg`` in the engine's unit order (blue ground, blue air, red ground, red air)."""
    names = []
    for team, tc in zip(TEAMS, (cfg.blue, cfg.red), strict=True):
        names += [f"{team}_ground_{i}" for i in range(tc.n_ground)]
        names += [f"{team}_air_{i}" for i in range(tc.n_air)]
    return names


class CTFParallelEnv(ParallelEnv):
    """One CTF game with every unit of both teams as a PettingZoo agent (see the module docstring).

    Parameters: ``config`` (a :class:`~hrlctf.game.config.GameConfig`, preset name or TOML path;
    default ``thesis``) or ``preset`` (a preset name), ``overrides`` (``key=value`` strings),
    ``render_mode`` (``None`` or ``"rgb_array"``), ``pool`` (a :class:`~hrlctf.game.maps.MapBank`
    to play on instead of the config's maps).

    ``step(actions)`` takes ``{agent: move}`` for the agents in play; a missing agent stays, an
    action for an agent no longer in play is ignored, an unknown name or a move outside 0..4 raises
    a ValueError. Per-agent infos hold ``team``, ``t``, ``died``, ``killers`` (names of the enemy
    units that had the agent in range when it died), ``captured_flag`` (this agent took the enemy
    flag in this step) and, in the step the game ends, ``winner`` (``"blue"``, ``"red"`` or
    ``"draw"``) and ``reason`` (``"capture"``, ``"elimination"`` or ``"time limit"``).

    ``reset(seed=s)`` seeds the game: everything that follows depends only on ``s`` and the actions
    (no global random state); ``reset()`` continues the game's stream (the first draws a random
    seed). ``options={"map_id": k}`` plays map ``k`` of the pool (other options are ignored).
    :meth:`state` is a global view: blue's full-observability team frame (world orientation).
    :attr:`game` is the live :class:`~hrlctf.game.state.GameState` (``state`` is PettingZoo's
    method name); after editing it call :meth:`observe`.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "name": f"hrlctf_ctf_v{ENV_VERSION}",
        "is_parallelizable": True,
        "render_fps": 8,
    }

    def __init__(
        self,
        config: GameConfig | str | None = None,
        preset: str | None = None,
        overrides: list[str] | tuple[str, ...] = (),
        render_mode: str | None = None,
        pool: MapBank | None = None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed; expected None or 'rgb_array'")
        self.config: GameConfig = resolve_config(config, list(overrides), preset_name=preset, default="thesis")
        self.render_mode = render_mode
        cfg = self.config
        self.engine = Engine(cfg, pool, parallel=False)
        check_decisions(self.engine, (0, 1), "CTFParallelEnv (every unit is an agent)")
        self.game: GameState = self.engine.new_state(1, seeds=0)
        layout = self.game.layout
        self.possible_agents: list[str] = agent_names(cfg)
        self.agents: list[str] = []
        #: Unit index (engine order) of each agent.
        self.unit_index: dict[str, int] = {a: k for k, a in enumerate(self.possible_agents)}
        self._team_of = [int(t) for t in layout.team]
        start = [int(layout.team_slice(t).start) for t in (0, 1)]
        self._slot = [k - start[self._team_of[k]] for k in range(layout.n_units)]  # index within its team
        self_channel = True if cfg.obs.mode == "team" else cfg.obs.self_channel
        self.observers = [
            Observer.for_game(self.game, t, cfg, self_channel=self_channel)
            for t in (0, 1)
        ]
        self.observation_spaces = {
            a: gym.spaces.Box(0, 1, self.observers[self._team_of[k]].shape[1:], np.uint8)
            for k, a in enumerate(self.possible_agents)
        }
        self.action_spaces = {a: gym.spaces.Discrete(5) for a in self.possible_agents}
        h, w = self.game.shape
        self._state_space = gym.spaces.Box(0, 1, (N_CHANNELS, h, w), np.uint8)
        self._state_buf = np.zeros((1, N_CHANNELS, h, w), np.uint8)
        self._acts = np.zeros((1, layout.n_units), np.int8)
        self._result = StepResult.empty(1, layout.n_units)
        self._no_rebuild = np.zeros(1, np.bool_)
        self._events: StepResult | None = None
        self._seeded = False
        self._started = False

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gym.spaces.Box:
        """The (cached) observation space of ``agent``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Discrete:
        """The (cached) action space of ``agent``: ``Discrete(5)`` in its team's canonical frame."""
        return self.action_spaces[agent]

    @property
    def state_space(self) -> gym.spaces.Box:
        """The space of :meth:`state`."""
        return self._state_space

    # ------------------------------------------------------------------ API
    def _observations(self, names: list[str]) -> dict[str, np.ndarray]:
        outs = [o.out for o in self.observers]
        return {a: outs[self._team_of[k]][0, self._slot[k]].copy() for a in names for k in (self.unit_index[a],)}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """Start a new game; returns ``(observations, infos)`` for every agent."""
        if seed is not None:
            seed = check_seed(seed)
        options = {k: v for k, v in check_options(options).items() if k == "map_id"}  # others are ignored
        map_ids = reset_map_ids(options, len(self.engine.pool))
        if seed is not None or not self._seeded:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] % SEED_MAX)
            self.engine.seed(self.game, game_seeds(seed, 1))
            self._seeded = True
        self.engine.reset(self.game, None, map_ids)
        for o in self.observers:
            o.observe(self.game)
        self.agents = list(self.possible_agents)
        self._events = None
        self._started = True
        m = int(self.game.map_id[0])
        infos = {a: {"team": TEAMS[self._team_of[k]], "t": 0, "map_id": m} for k, a in enumerate(self.agents)}
        return self._observations(self.agents), infos

    def _write_actions(self, actions: dict[str, Any]) -> None:
        if not isinstance(actions, dict):
            raise ValueError(f"actions = {actions!r} is not allowed; expected a dict {{agent name: move 0..4}}")
        acts = self._acts
        acts[:] = 0
        index = self.unit_index
        for name, a in actions.items():
            k = index.get(name) if isinstance(name, str) else None
            if k is None:
                raise ValueError(f"unknown agent {name!r}; agents are {', '.join(self.possible_agents)}")
            if isinstance(a, (int, np.integer)) and not isinstance(a, bool):
                v = int(a)
            else:
                try:
                    arr = np.asarray(a)
                except (ValueError, TypeError):  # ragged lists and the like
                    arr = np.asarray(None)
                if arr.size != 1 or arr.dtype.kind not in "iu":
                    raise ValueError(
                        f"action of {name} = {a!r} is not allowed; expected one integer in 0..4 ({_MOVES})"
                    )
                v = int(arr.reshape(()))
            if not 0 <= v <= 4:
                raise ValueError(f"action of {name} = {v} is not allowed; expected 0..4 ({_MOVES})")
            if self._team_of[k] == 1 and v:
                v = (v + 1) % 4 + 1  # red's canonical frame is rotated 180 degrees
            acts[0, k] = v

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance the game one step; returns ``observations, rewards, terminations, truncations, infos``
        for the agents that were in play at the start of the step."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions = {actions!r} is not allowed; expected a dict {{agent name: move 0..4}}")
        if not self.agents:
            return {}, {}, {}, {}, {}
        live = set(self.agents)
        self._write_actions({a: v for a, v in actions.items() if a in live or a not in self.unit_index})
        res = self.engine.step(self.game, self._acts, self._result, validate=False)
        self._events = res
        for o in self.observers:
            o.observe(self.game, self._no_rebuild)
        game_term = bool(res.terminated[0])
        game_trunc = bool(res.truncated[0])
        over = game_term or game_trunc
        t = int(self.game.t[0])
        names = self.possible_agents
        if over:
            winner = _WINNERS[int(self.game.winner[0])]
            reason = REASONS[int(self.game.reason[0])]
        died = res.died[0]
        killers = res.killers[0]
        captured = {int(c) for c in res.captured_by[0] if c >= 0}
        rewards: dict[str, float] = {}
        terms: dict[str, bool] = {}
        truncs: dict[str, bool] = {}
        infos: dict[str, dict[str, Any]] = {}
        stay = []
        for a in self.agents:
            k = self.unit_index[a]
            d = bool(died[k])
            rewards[a] = float(res.agent_reward[0, k])
            terms[a] = d or game_term
            truncs[a] = game_trunc and not d
            info: dict[str, Any] = {
                "team": TEAMS[self._team_of[k]],
                "t": t,
                "died": d,
                "captured_flag": k in captured,
            }
            if d:
                m = int(killers[k])
                info["killers"] = [names[q] for q in range(len(names)) if (m >> q) & 1]
            else:
                info["killers"] = []
            if over:
                info["winner"] = winner
                info["reason"] = reason
            infos[a] = info
            if not (d or over):
                stay.append(a)
        obs = self._observations(self.agents)
        self.agents = stay
        return obs, rewards, terms, truncs, infos

    def observe(self) -> dict[str, np.ndarray]:
        """Rebuild every observation from :attr:`game` and return those of the agents in play.

        Call it after changing the game state from outside (e.g. unit positions).
        """
        for o in self.observers:
            o.refresh(self.game)
        return self._observations(self.agents)

    def state(self) -> np.ndarray:
        """A global view of the game: blue's full-observability team frame (C, H, W), world orientation."""
        team_frames(self.game, 0, True, self._state_buf)
        return self._state_buf[0].copy()

    def render(self) -> np.ndarray | None:
        """An RGB frame (H_px, W_px, 3) uint8 of the game (``render_mode="rgb_array"``); None otherwise."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from ..game.render import render_frame

        return render_frame(self.game, 0, team=None, cfg=self.config, events=self._events)

    def close(self) -> None:
        """Nothing to release (may be called any number of times)."""
        return None


def parallel_env(**kwargs: Any) -> CTFParallelEnv:
    """Build a :class:`CTFParallelEnv` (the PettingZoo factory convention); kwargs go to its constructor."""
    return CTFParallelEnv(**kwargs)
