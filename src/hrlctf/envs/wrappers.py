"""Wrappers over the batched :class:`~hrlctf.envs.vector.CTFVectorEnv`.

All of them keep the batched interface (``reset`` / ``step`` over ``N`` games, same-step autoreset
with ``info["final_idx"]`` / ``info["final_obs"]``) and compose, e.g.
``FrameStack(SensorNoise(EpisodeStatistics(env)), 4)``.

* :class:`FrameStack` stacks the last ``k`` observations along the channel axis (the first frame
  of an episode is repeated), using a ring buffer: one copy per step.
* :class:`SensorNoise` drops enemy detections (``p_miss``) and misplaces them to a random cell
  within ``radius`` (``p_misplace``), from per-game seeded streams.
* :class:`Fog` reduces the vision radius of the controlled team (partial observability).
* :class:`EpisodeStatistics` reports finished episodes' return, length and outcome in
  ``info["episode"]`` and keeps running totals.
* :class:`AdaptationSchedule` applies adaptation knobs at given step counts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numba import njit

from ..game.observe import EN_A, EN_G
from ..game.rng import randint, seed_states, uniform

__all__ = ["VectorWrapper", "FrameStack", "SensorNoise", "Fog", "EpisodeStatistics", "AdaptationSchedule"]


class VectorWrapper:
    """Base class: forwards everything it does not override to the wrapped env."""

    def __init__(self, env: Any):
        self.env = env

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def unwrapped(self) -> Any:
        """The innermost :class:`CTFVectorEnv`."""
        return getattr(self.env, "unwrapped", self.env)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset all games (see :meth:`CTFVectorEnv.reset`)."""
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all games (see :meth:`CTFVectorEnv.step`)."""
        return self.env.step(actions)


def _channel_axis(obs_shape: tuple[int, ...]) -> int:
    """Axis of the channel dimension in one game's observation: (C,H,W) -> 0, (A,C,H,W) -> 1."""
    return len(obs_shape) - 3


class FrameStack(VectorWrapper):
    """Stack the last ``k`` observations along the channel axis: (.., C, H, W) -> (.., k*C, H, W)."""

    def __init__(self, env: Any, k: int = 4):
        super().__init__(env)
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k = {k!r} is not allowed; expected an integer >= 1")
        self.k = k
        shape = tuple(env.single_observation_space.shape)
        self._ax = _channel_axis(shape)
        n = env.num_envs
        self._ring = np.zeros((k, n, *shape), np.uint8)
        self._head = 0
        out_shape = list(shape)
        out_shape[self._ax] *= k
        self._out = np.zeros((n, *out_shape), np.uint8)
        self.single_observation_space = gym.spaces.Box(0, 1, tuple(out_shape), np.uint8)
        self.observation_space = gym.spaces.Box(0, 1, (n, *out_shape), np.uint8)
        self._c = shape[self._ax]

    def _assemble(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        c = self._c
        for j in range(self.k):
            src = self._ring[(self._head + 1 + j) % self.k]
            if self._ax == 0:
                self._out[rows, j * c:(j + 1) * c] = src[rows]
            else:
                self._out[rows, :, j * c:(j + 1) * c] = src[rows]
        return self._out

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset; every slot of the stack holds the first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._ring[:] = obs[None]
        self._head = 0
        return self._assemble(), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step; finished games' stacks restart from their new first observation."""
        obs, rew, term, trunc, info = self.env.step(actions)
        self._head = (self._head + 1) % self.k
        idx = info.get("final_idx")
        if idx is not None and len(idx):
            self._ring[self._head][idx] = info["final_obs"]
            final = self._assemble(idx)[idx]
            info["final_obs"] = final
        self._ring[self._head] = obs
        if idx is not None and len(idx):
            self._ring[:, idx] = obs[idx][None]
        return self._assemble(), rew, term, trunc, info


@njit(cache=True)
def _noise_kernel(obs, channels, p_miss, p_misplace, radius, rng):
    n = obs.shape[0]
    m = obs.shape[1]
    h = obs.shape[3]
    w = obs.shape[4]
    for i in range(n):
        for a in range(m):
            for ch in channels:
                # collect detections first so a misplaced one is not processed twice
                cnt = 0
                for r in range(h):
                    for c in range(w):
                        if obs[i, a, ch, r, c]:
                            cnt += 1
                if cnt == 0:
                    continue
                cells = np.empty(cnt, np.int64)
                k = 0
                for r in range(h):
                    for c in range(w):
                        if obs[i, a, ch, r, c]:
                            cells[k] = r * w + c
                            k += 1
                            obs[i, a, ch, r, c] = 0
                for k in range(cnt):
                    r = cells[k] // w
                    c = cells[k] % w
                    u = uniform(rng, i)
                    if u < p_miss:
                        continue
                    if u < p_miss + p_misplace and radius > 0:
                        for _ in range(16):
                            dr = randint(rng, i, 2 * radius + 1) - radius
                            dc = randint(rng, i, 2 * radius + 1) - radius
                            if (dr != 0 or dc != 0) and 0 <= r + dr < h and 0 <= c + dc < w:
                                r += dr
                                c += dc
                                break
                    obs[i, a, ch, r, c] = 1


class SensorNoise(VectorWrapper):
    """Missing and misplaced enemy detections (thesis §3.3.4 "sensor error").

    Each enemy ground unit / UAV mark in an observation is dropped with probability ``p_miss``, or
    moved to a random cell within ``radius`` (Chebyshev) with probability ``p_misplace``. Draws come
    from per-game streams seeded by ``seed`` (game ``i`` uses ``seed + i``).
    """

    def __init__(self, env: Any, p_miss: float = 0.1, p_misplace: float = 0.1, radius: int = 1, seed: int = 0):
        super().__init__(env)
        for name, p in (("p_miss", p_miss), ("p_misplace", p_misplace)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} = {p!r} is not allowed; expected a probability in 0..1")
        if p_miss + p_misplace > 1.0:
            raise ValueError("p_miss + p_misplace must be at most 1")
        if not isinstance(radius, int) or radius < 0:
            raise ValueError(f"radius = {radius!r} is not allowed; expected an integer >= 0")
        self.p_miss, self.p_misplace, self.radius = float(p_miss), float(p_misplace), radius
        self._rng = seed_states(np.arange(env.num_envs, dtype=np.int64) + int(seed), 0x0B5E)
        self._channels = np.array([EN_G, EN_A], np.int64)

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        view = obs.reshape(n, -1, *obs.shape[-3:])
        _noise_kernel(view, self._channels, self.p_miss, self.p_misplace, self.radius, self._rng[:n])
        return obs

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset (and reseed the noise streams when ``seed`` is given)."""
        if seed is not None:
            self._rng = seed_states(np.arange(self.env.num_envs, dtype=np.int64) + int(seed), 0x0B5E)
        obs, info = self.env.reset(seed=seed, options=options)
        return self._noisy(obs.copy()), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step and corrupt the returned observations."""
        obs, rew, term, trunc, info = self.env.step(actions)
        return self._noisy(obs.copy()), rew, term, trunc, info


class Fog(VectorWrapper):
    """Reduce the controlled team's vision radius (ground and air) to ``vision`` cells.

    Needs partial observability (``obs.full = false``): under full observability vision has no
    effect, so that combination is refused.
    """

    def __init__(self, env: Any, vision: float = 3.0, when: str = "now"):
        super().__init__(env)
        base = self.unwrapped
        if base.config.obs.full:
            raise ValueError("Fog needs partial observability; set obs.full = false in the game config")
        if vision < 0:
            raise ValueError(f"vision = {vision!r} is not allowed; expected a radius >= 0")
        self.vision = float(vision)
        team = base.team
        base.adapt(team, unit="ground", when=when, vision=self.vision)
        if base.config.team(team).n_air:
            base.adapt(team, unit="air", when=when, vision=self.vision)


class EpisodeStatistics(VectorWrapper):
    """Per-episode return (team reward), length and outcome, and running win/draw/loss counts.

    On steps where games finish, ``info["episode"]`` holds arrays over those games:
    ``idx``, ``return``, ``length``, ``outcome`` (+1 win, 0 draw, -1 loss), ``reason``.
    """

    def __init__(self, env: Any):
        super().__init__(env)
        n = env.num_envs
        self._ret = np.zeros(n, np.float64)
        self._len = np.zeros(n, np.int64)
        self.wins = self.draws = self.losses = 0
        self.episodes = 0

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset all games and the running episode accumulators (not the totals)."""
        self._ret[:] = 0
        self._len[:] = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step and record finished episodes."""
        obs, rew, term, trunc, info = self.env.step(actions)
        self._ret += info["team_reward"]
        self._len += 1
        idx = info["final_idx"]
        if len(idx):
            team = self.unwrapped.team
            win = info["winner"][idx]
            outcome = np.where(win == team, 1, np.where(win == 1 - team, -1, 0)).astype(np.int8)
            info["episode"] = {
                "idx": idx,
                "return": self._ret[idx].copy(),
                "length": self._len[idx].copy(),
                "outcome": outcome,
                "reason": info["reason"][idx],
            }
            self.wins += int((outcome == 1).sum())
            self.losses += int((outcome == -1).sum())
            self.draws += int((outcome == 0).sum())
            self.episodes += len(idx)
            self._ret[idx] = 0
            self._len[idx] = 0
        return obs, rew, term, trunc, info

    def summary(self) -> dict[str, float]:
        """Win/draw/loss rates over all finished episodes so far."""
        n = max(self.episodes, 1)
        return {"episodes": self.episodes, "win": self.wins / n, "draw": self.draws / n, "loss": self.losses / n}


class AdaptationSchedule(VectorWrapper):
    """Apply adaptation knobs at given env-step counts: ``schedule = [(step, {"team": "red", "speed": 2}), ...]``.

    Each entry's dict is passed to :meth:`CTFVectorEnv.adapt` once ``step`` batched steps have been
    taken; the change then appears in ``info["adaptations"]``.
    """

    def __init__(self, env: Any, schedule: list[tuple[int, dict[str, Any]]]):
        super().__init__(env)
        self.schedule = sorted(schedule, key=lambda e: e[0])
        for step, kw in self.schedule:
            if "team" not in kw:
                raise ValueError(f"schedule entry at step {step} has no 'team'")
        self._next = 0
        self.steps = 0

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply due changes, then step."""
        while self._next < len(self.schedule) and self.schedule[self._next][0] <= self.steps:
            kw = dict(self.schedule[self._next][1])
            self.unwrapped.adapt(kw.pop("team"), **kw)
            self._next += 1
        self.steps += 1
        return self.env.step(actions)
