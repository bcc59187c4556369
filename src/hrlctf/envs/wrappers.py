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

from ..game.observe import EN_A, EN_G, N_CHANNELS, OBST, VIS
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

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """The inner env's state (:meth:`CTFVectorEnv.get_state`) plus this wrapper's own fields.

        The wrapper appends its class name to ``state["wrappers"]`` (innermost first) and stores its
        fields under ``"wrapper.<ClassName>"`` (``"wrapper.<ClassName>.<j>"`` for the ``j``-th repeat
        of a class in the stack).
        """
        state = self.env.get_state()
        names = state["wrappers"]
        names.append(type(self).__name__)
        state[_wrapper_key(names, len(names) - 1)] = self._get_own_state()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` result through the whole stack (call it on the outermost wrapper).

        ``ValueError`` naming the mismatch when the state was saved through another wrapper stack, with
        other wrapper parameters, or from another env (see :meth:`CTFVectorEnv.set_state`); nothing is
        changed then.
        """
        saved = state.get("wrappers") if isinstance(state, dict) else None
        mine = self._stack_names()
        if saved != mine:
            raise ValueError(
                f"wrapper stack mismatch: the state was saved through {saved or 'no wrappers'}, this env is "
                f"wrapped in {mine} (innermost first)"
            )
        self._check_state(state)
        self._apply_state(state)

    def _stack_names(self) -> list[str]:
        names = []
        env: Any = self
        while isinstance(env, VectorWrapper):
            names.append(type(env).__name__)
            env = env.env
        return names[::-1]

    def _own_fields(self, state: dict[str, Any]) -> dict[str, Any]:
        names = self._stack_names()
        key = _wrapper_key(names, len(names) - 1)
        own = state.get(key)
        if not isinstance(own, dict):
            raise ValueError(f"wrapper stack mismatch: the state has no {key!r} fields")
        return own

    def _check_state(self, state: dict[str, Any]) -> None:
        """Raise ``ValueError`` if ``state`` does not fit this stack, innermost first (changes nothing)."""
        check = getattr(type(self.env), "_check_state", None)
        if check is not None:
            check(self.env, state)
        self._check_own_state(self._own_fields(state))

    def _apply_state(self, state: dict[str, Any]) -> None:
        """Restore the inner env, then this wrapper's fields (``state`` already checked)."""
        inner = self.env
        if hasattr(type(inner), "_apply_state"):
            inner._apply_state(state)
        else:
            inner.set_state(state)
        self._set_own_state(self._own_fields(state))

    def _get_own_state(self) -> dict[str, Any]:
        """This wrapper's fields. Default: copies of its numpy array and scalar attributes (a
        subclass keeping other state overrides this and :meth:`_set_own_state`)."""
        out: dict[str, Any] = {}
        for k, v in vars(self).items():
            if k == "env":
                continue
            if isinstance(v, np.ndarray):
                out[k] = v.copy()
            elif isinstance(v, np.generic):
                out[k] = v.item()
            elif isinstance(v, (bool, int, float, str)):
                out[k] = v
        return out

    def _check_own_state(self, own: dict[str, Any]) -> None:
        """Raise ``ValueError`` if ``own`` does not fit this wrapper (changes nothing)."""
        for k, v in own.items():
            cur = vars(self).get(k)
            if isinstance(cur, np.ndarray):
                _check_field(type(self).__name__, k, v, cur)

    def _set_own_state(self, own: dict[str, Any]) -> None:
        """Restore this wrapper's fields from ``own`` (already checked)."""
        for k, v in own.items():
            cur = vars(self).get(k)
            if isinstance(cur, np.ndarray):
                cur[...] = v
            else:
                setattr(self, k, v.copy() if isinstance(v, np.ndarray) else v)


def _wrapper_key(names: list[str], i: int) -> str:
    """State key of the ``i``-th wrapper (innermost first) of a stack of class ``names``."""
    j = names[:i].count(names[i])
    return f"wrapper.{names[i]}" if j == 0 else f"wrapper.{names[i]}.{j}"


def _check_field(wrapper: str, name: str, saved: Any, current: Any) -> None:
    """``ValueError`` unless a saved wrapper field fits the current one (arrays: shape and dtype; else equal)."""
    if isinstance(current, np.ndarray):
        if not isinstance(saved, np.ndarray) or saved.shape != current.shape or saved.dtype != current.dtype:
            got = f"{saved.shape} {saved.dtype}" if isinstance(saved, np.ndarray) else type(saved).__name__
            raise ValueError(f"{wrapper} mismatch: {name} is {got} in the state, {current.shape} {current.dtype} here")
    elif saved != current:
        raise ValueError(f"{wrapper} mismatch: {name} = {saved!r} in the state, {current!r} here")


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
        self._allocate()

    def _assemble(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        c = self._c
        for j in range(self.k):
            src = self._ring[(self._head + 1 + j) % self.k]
            if self._ax == 0:
                self._out[rows, j * c:(j + 1) * c] = src[rows]
            else:
                self._out[rows, :, j * c:(j + 1) * c] = src[rows]
        return self._out

    def _get_own_state(self) -> dict[str, Any]:
        return {"k": self.k, "ring": self._ring.copy(), "head": int(self._head)}

    def _check_own_state(self, own: dict[str, Any]) -> None:
        _check_field("FrameStack", "k", own.get("k"), self.k)
        _check_field("FrameStack", "ring", own.get("ring"), self._ring)

    def _set_own_state(self, own: dict[str, Any]) -> None:
        self._ring[...] = own["ring"]
        self._head = int(own["head"])

    def _allocate(self) -> None:
        env, k = self.env, self.k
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

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset; every slot of the stack holds the first observation (buffers follow a changed
        observation shape, e.g. after ``set_composition``)."""
        obs, info = self.env.reset(seed=seed, options=options)
        if obs.shape[1:] != self._ring.shape[2:]:
            self._allocate()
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
                            r2 = r + dr
                            c2 = c + dc
                            # only onto a cell the team sees, and a ground unit never onto an obstacle
                            if ((dr != 0 or dc != 0) and 0 <= r2 < h and 0 <= c2 < w and obs[i, a, VIS, r2, c2]
                                    and (ch != EN_G or obs[i, a, OBST, r2, c2] == 0)):
                                r = r2
                                c = c2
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
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} = {p!r} is not allowed; expected a probability in 0..1")
        if p_miss + p_misplace > 1.0:
            raise ValueError("p_miss + p_misplace must be at most 1")
        if not isinstance(radius, int) or radius < 0:
            raise ValueError(f"radius = {radius!r} is not allowed; expected an integer >= 0")
        self.p_miss, self.p_misplace, self.radius = float(p_miss), float(p_misplace), radius
        shape = tuple(env.single_observation_space.shape)
        if shape[-3] not in (N_CHANNELS, N_CHANNELS + 1, N_CHANNELS + 2):
            raise ValueError(f"SensorNoise needs single frames of {N_CHANNELS} (+1 self, +1 clock) channels, got "
                             f"{shape[-3]}: "
                             "wrap the env with SensorNoise before FrameStack")
        self._rng = seed_states(np.arange(env.num_envs, dtype=np.int64) + int(seed), 0x0B5E)
        self._channels = np.array([EN_G, EN_A], np.int64)

    def _get_own_state(self) -> dict[str, Any]:
        return {"p_miss": self.p_miss, "p_misplace": self.p_misplace, "radius": self.radius, "rng": self._rng.copy()}

    def _check_own_state(self, own: dict[str, Any]) -> None:
        for name in ("p_miss", "p_misplace", "radius"):
            _check_field("SensorNoise", name, own.get(name), getattr(self, name))
        _check_field("SensorNoise", "rng", own.get("rng"), self._rng)

    def _set_own_state(self, own: dict[str, Any]) -> None:
        self._rng = np.array(own["rng"], copy=True)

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
        idx = info.get("final_idx")
        if idx is not None and len(idx):  # the finished games' last frames are sensed the same way
            fin = info["final_obs"].copy()
            view = fin.reshape(len(idx), -1, *fin.shape[-3:])
            sub = self._rng[idx]
            _noise_kernel(view, self._channels, self.p_miss, self.p_misplace, self.radius, sub)
            self._rng[idx] = sub
            info["final_obs"] = fin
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
        tc = base.config.team(base.team)
        current = min(tc.ground.vision, tc.air.vision) if tc.n_air else tc.ground.vision
        if isinstance(vision, bool) or not isinstance(vision, (int, float)) or not 0 <= vision <= current:
            raise ValueError(f"vision = {vision!r} is not allowed; fog reduces vision: expected a radius in "
                             f"0..{current}")
        self.vision = float(vision)
        team = base.team
        base.adapt(team, unit="ground", when=when, vision=self.vision)
        if base.config.team(team).n_air:
            base.adapt(team, unit="air", when=when, vision=self.vision)

    def _get_own_state(self) -> dict[str, Any]:
        return {"vision": self.vision}

    def _check_own_state(self, own: dict[str, Any]) -> None:
        _check_field("Fog", "vision", own.get("vision"), self.vision)

    def _set_own_state(self, own: dict[str, Any]) -> None:
        """Nothing to restore: the reduced vision lives in the env's config and game arrays."""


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

    def _get_own_state(self) -> dict[str, Any]:
        return {
            "ret": self._ret.copy(),
            "len": self._len.copy(),
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "episodes": self.episodes,
        }

    def _check_own_state(self, own: dict[str, Any]) -> None:
        _check_field("EpisodeStatistics", "ret", own.get("ret"), self._ret)
        _check_field("EpisodeStatistics", "len", own.get("len"), self._len)

    def _set_own_state(self, own: dict[str, Any]) -> None:
        self._ret[...] = own["ret"]
        self._len[...] = own["len"]
        self.wins, self.draws = int(own["wins"]), int(own["draws"])
        self.losses, self.episodes = int(own["losses"]), int(own["episodes"])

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

    def _schedule_key(self) -> list[Any]:
        return [[int(step), sorted(kw)] for step, kw in self.schedule]

    def _get_own_state(self) -> dict[str, Any]:
        return {"schedule": self._schedule_key(), "next": self._next, "steps": self.steps}

    def _check_own_state(self, own: dict[str, Any]) -> None:
        _check_field("AdaptationSchedule", "schedule", own.get("schedule"), self._schedule_key())

    def _set_own_state(self, own: dict[str, Any]) -> None:
        self._next = int(own["next"])
        self.steps = int(own["steps"])

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply due changes, then step."""
        while self._next < len(self.schedule) and self.schedule[self._next][0] <= self.steps:
            kw = dict(self.schedule[self._next][1])
            self.unwrapped.adapt(kw.pop("team"), **kw)
            self._next += 1
        self.steps += 1
        return self.env.step(actions)
