"""The 3D simulation as a :class:`gymnasium.Env` with the 2D env's observation and action spaces.

:class:`Sim3DEnv` has exactly the spaces of :class:`hrlctf.envs.gym_env.CTFEnv` for the same config and
team (the 2D game's observations, built by the emulator from the robots' localised cells; one move 0..4
per agent in the team's canonical frame), so a policy trained in 2D runs unchanged and can be fine-tuned
here. One ``step`` is one decision: the agent's moves and the opponent's are resolved by the 2D engine into
waypoints, the robots drive and fly until every one has arrived (or the planner's timeout), and the
emulator closes the step with the 2D game's rewards. Registered as :data:`ENV_ID_3D`
(``"hrlctf/CTF3D-v0"``) when this module is imported.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ..envs.opponents import Opponent, make_opponent
from ..envs.vector import resolve_config, team_index
from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.maps import MapBank
from ..game.observe import Observer, to_world_actions
from ..game.state import REASONS
from .config import SimConfig, sim_config
from .match import Sim3DMatch

__all__ = ["Sim3DEnv", "ENV_ID_3D"]

#: The Gymnasium id of the 3D env.
ENV_ID_3D = "hrlctf/CTF3D-v0"
_SEED_MAX = 2**62 - 1


class Sim3DEnv(gym.Env):
    """One CTF game on simulated robots; the agent controls ``team``, a heuristic ``opponent`` the other team.

    ``config`` / ``preset`` / ``overrides`` / ``team`` / ``opponent`` / ``pool`` as in
    :class:`~hrlctf.envs.gym_env.CTFEnv` (default: the ``thesis`` preset); ``sim`` (a :class:`SimConfig`) and
    ``sim_overrides`` (``key=value``) set the 3D world. ``render_mode="rgb_array"`` renders ``camera``
    (``overhead``, ``oblique`` or ``<uav>_cam``) at ``render_size`` (width, height).

    ``info`` (every step): ``winner``, ``reason``, ``t`` (decisions), ``team_reward``, ``died`` (U,),
    ``captured_by`` (2,), as in the 2D env, plus ``sim_time`` (simulated seconds so far) and ``faults``
    (planner faults so far). The live match is :attr:`match` (world, controllers, emulator, planner).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: GameConfig | str | None = None, preset: str | None = None,
                 overrides: list[str] | tuple[str, ...] = (), team: int | str = "blue",
                 opponent: str | list[str] | Opponent = "random", sim: SimConfig | None = None,
                 sim_overrides: list[str] | tuple[str, ...] = (), render_mode: str | None = None,
                 pool: MapBank | None = None, camera: str = "overhead", render_size: tuple[int, int] = (320, 320)):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed; expected None or 'rgb_array'")
        self.config: GameConfig = resolve_config(config, list(overrides), preset_name=preset, default="thesis")
        self.sim = sim_config(sim_overrides, sim)
        self.team = team_index(team)
        self.render_mode = render_mode
        self.camera = camera
        self.render_size = tuple(int(v) for v in render_size)
        self.engine = Engine(self.config, pool, parallel=False)
        self.opponent: Opponent = make_opponent(opponent, self.config, 1 - self.team, parallel=False)
        probe = self.engine.new_state(1, seeds=0)
        lay = probe.layout
        self.agent_units = lay.team_units(self.team)
        self.enemy_units = lay.team_units(1 - self.team)
        self.n_agents = int(self.agent_units.size)
        shape = Observer.for_game(probe, self.team, self.config).shape
        self.observation_space = gym.spaces.Box(0, 1, shape, np.uint8)
        self.action_space = gym.spaces.MultiDiscrete(np.full(self.n_agents, 5, np.int64))
        self.match: Sim3DMatch | None = None
        self.observer: Observer | None = None
        self._camera = None
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Build the world of a new game: ``seed`` is the game seed (the 2D game's reset with that seed: its map
        and spawns) and seeds the opponent; without one a seed is drawn from the env's generator."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset option {sorted(options)[0]!r}; Sim3DEnv takes none")
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= _SEED_MAX:
                raise ValueError(f"seed = {seed!r} is not allowed; expected an integer in 0..2**62-1")
            game_seed = int(seed)
        else:
            game_seed = int(self.np_random.integers(0, _SEED_MAX))
        self._close_camera()
        stay = make_opponent("stay", self.config, self.team)  # the agent's side: its moves come from step()
        sides = (stay, self.opponent) if self.team == 0 else (self.opponent, stay)
        w, h = self.render_size
        size = max(1280, w, h)
        self.match = Sim3DMatch(self.config, sides[0], sides[1], seed=game_seed, sim=self.sim, engine=self.engine,
                                offscreen=(size, size))
        st = self.match.emulator.state
        self.opponent.seed(np.array([game_seed], np.int64))
        self.opponent.reset(st, np.ones(1, np.bool_))
        self.observer = self.match.emulator.observer(self.team)
        self._needs_reset = False
        obs = self.observer.observe(st)[0].copy()
        return obs, {"winner": -1, "reason": REASONS[0], "t": 0, "map_id": int(st.map_id[0]), "seed": game_seed}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One decision with ``action`` (one move 0..4 per agent, canonical frame); see the class docstring."""
        if self._needs_reset or self.match is None or self.observer is None:
            raise RuntimeError("call reset() before step(); the episode is over or has not started")
        allowed = f"shape ({self.n_agents},): {self.n_agents} integers in 0..4 (stay, up, right, down, left)"
        try:
            a = np.asarray(action)
        except Exception as e:  # ragged lists and the like
            raise ValueError(f"action {action!r} is not allowed; expected {allowed}") from e
        if a.shape != (self.n_agents,) or a.dtype.kind not in "iu" or (a.size and (a.min() < 0 or a.max() > 4)):
            raise ValueError(f"action {a.tolist()!r} is not allowed; expected {allowed}")
        m = self.match
        st = m.emulator.state
        acts = np.zeros((1, st.layout.n_units), np.int8)
        acts[0, self.agent_units] = to_world_actions(a.astype(np.int8), self.team)
        acts[:, self.enemy_units] = self.opponent.act(st)
        m.decide(acts)
        m.advance(until_decision=True)
        res = m.results[-1]
        terminated, truncated = bool(res.terminated[0]), bool(res.truncated[0])
        if terminated or truncated:
            self._needs_reset = True
        reward = float(res.team_reward[0, self.team])
        obs = self.observer.refresh(st)[0].copy()
        info = {
            "winner": int(st.winner[0]) if m.emulator.done else -1,
            "reason": REASONS[int(st.reason[0])],
            "t": int(st.t[0]),
            "team_reward": reward,
            "died": res.died[0].copy(),
            "captured_by": res.captured_by[0].copy(),
            "sim_time": m.world.time,
            "faults": len(m.faults),
        }
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame of ``camera`` (``render_mode="rgb_array"``); None without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.match is None:
            raise RuntimeError("call reset() before render()")
        if self._camera is None:
            from .render import Camera, check_rendering

            check_rendering()
            w, h = self.render_size
            self._camera = Camera(self.match.world, self.camera, w, h)
        return self._camera.render()

    def _close_camera(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    def close(self) -> None:
        """Free the renderer (may be called any number of times)."""
        self._close_camera()


def register_3d() -> None:
    """Register :data:`ENV_ID_3D` with Gymnasium (any number of times)."""
    if ENV_ID_3D not in gym.registry:
        gym.register(id=ENV_ID_3D, entry_point="hrlctf.sim3d.gym_env:Sim3DEnv")


register_3d()
