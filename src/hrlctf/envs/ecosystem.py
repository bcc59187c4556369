"""Recipes for the PettingZoo env with SuperSuit and RLlib.

:class:`~hrlctf.envs.parallel.CTFParallelEnv` observations are channels-first ``(C, H, W)``
planes and ground units leave ``agents`` when they die. SuperSuit's ``frame_stack_v1`` stacks a
3-axis observation along its *last* axis (the width here), and its vector-env conversion needs a
fixed set of agents, so:

* :func:`channels_last` moves the channels last, after which ``frame_stack_v1`` stacks channels;
* :func:`sb3_vec_env` chains ``black_death_v3`` (dead units observe zeros and their actions are
  ignored), :func:`channels_last`, ``frame_stack_v1`` and SuperSuit's vector-env conversion into
  an SB3 ``VecEnv`` in which every unit of both teams is one env of a shared policy;
* :func:`rllib_env` wraps the env for RLlib (``ray.rllib``'s ``ParallelPettingZooEnv`` over
  :class:`PlanesAsImages`: channels-last float32, what RLlib's CNN encoders take).

Needs ``supersuit`` (and ``stable-baselines3`` for :func:`sb3_vec_env`), or ``ray[rllib]``:
``pip install -e ".[ecosystem]"``.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from .parallel import CTFParallelEnv

__all__ = ["channels_last", "sb3_vec_env", "rllib_env", "PlanesAsImages"]

_HINT = 'pip install -e ".[ecosystem]"'


def _supersuit() -> Any:
    try:
        import supersuit
    except ImportError:
        raise ImportError(f"this recipe needs SuperSuit: {_HINT}") from None
    return supersuit


def channels_last(env: Any) -> Any:
    """``env`` (a PettingZoo env with ``(C, H, W)`` observations) observing ``(H, W, C)`` instead."""
    ss = _supersuit()

    def space(s: gym.spaces.Box) -> gym.spaces.Box:
        if len(s.shape) != 3:
            raise ValueError(f"observation shape = {s.shape!r} is not allowed; expected (C, H, W)")
        return gym.spaces.Box(np.moveaxis(s.low, 0, -1), np.moveaxis(s.high, 0, -1), dtype=s.dtype)

    return ss.observation_lambda_v0(env, lambda obs, _space: np.ascontiguousarray(np.moveaxis(obs, 0, -1)), space)


def sb3_vec_env(env: CTFParallelEnv | None = None, n_stack: int = 4, n_envs: int = 1, **env_kwargs: Any) -> Any:
    """An SB3 ``VecEnv`` over ``n_envs`` copies of ``env`` (or ``parallel_env(**env_kwargs)``).

    Each unit is one sub-env; observations are ``(H, W, n_stack * C')`` (the channels of the last
    ``n_stack`` frames, oldest first). Use it with ``MlpPolicy``, or with ``CnnPolicy`` and
    ``hrlctf.envs.sb3.cnn_policy_kwargs(channels_last=True)``.
    """
    if isinstance(n_stack, bool) or not isinstance(n_stack, int) or n_stack < 1:
        raise ValueError(f"n_stack = {n_stack!r} is not allowed; expected an integer >= 1")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs = {n_envs!r} is not allowed; expected an integer >= 1")
    ss = _supersuit()
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise ImportError(f"sb3_vec_env needs stable-baselines3: {_HINT}") from None
    if env is None:
        env = CTFParallelEnv(**env_kwargs)
    elif env_kwargs:
        raise ValueError(f"give env or env keyword arguments, not both (got {sorted(env_kwargs)})")
    env = channels_last(ss.black_death_v3(env))
    if n_stack > 1:
        env = ss.frame_stack_v1(env, n_stack)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    return _seeded_sb3_wrapper()(ss.concat_vec_envs_v1(vec, n_envs, num_cpus=0, base_class="gymnasium"))


@functools.cache
def _seeded_sb3_wrapper() -> type:
    """SuperSuit's SB3 wrapper with a working ``seed`` (SB3 calls it when a model gets ``seed=``; SuperSuit's
    forwards it to a ``ConcatVecEnv``, which has no ``seed``): the seed goes to the next reset."""
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        _next_seed: int | None = None

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._next_seed = seed
            return [seed] * self.num_envs

        def reset(self, seed: int | None = None, options: dict | None = None) -> Any:
            if seed is not None:
                self._next_seed = seed
            observations, self.reset_infos = self.venv.reset(seed=self._next_seed)
            self._next_seed = None
            return observations

    return SeededSB3VecEnv


class PlanesAsImages(BaseParallelWrapper):
    """A PettingZoo parallel env whose ``(C, H, W)`` uint8 planes are observed as ``(H, W, C)`` float32 images
    (the layout and dtype of RLlib's convolutional encoders)."""

    def __init__(self, env: Any):
        super().__init__(env)
        self._spaces: dict[str, gym.spaces.Box] = {}
        for a in env.possible_agents:
            s = env.observation_space(a)
            if len(s.shape) != 3:
                raise ValueError(f"observation shape = {s.shape!r} is not allowed; expected (C, H, W)")
            self._spaces[a] = gym.spaces.Box(0.0, 1.0, (s.shape[1], s.shape[2], s.shape[0]), np.float32)

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._spaces[agent]

    @staticmethod
    def _images(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: np.moveaxis(o, 0, -1).astype(np.float32) for a, o in obs.items()}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._images(obs), infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return self._images(obs), rewards, terms, truncs, infos


def rllib_env(config: dict[str, Any] | None = None) -> Any:
    """An RLlib multi-agent env: ``ParallelPettingZooEnv(PlanesAsImages(CTFParallelEnv(**config)))``.

    Register it with ``ray.tune.registry.register_env("hrlctf", rllib_env)``.
    """
    try:
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    except ImportError:
        raise ImportError('this recipe needs RLlib, which the ecosystem extra does not bring (it pins its own '
                          'gymnasium): pip install "ray[rllib]" in an environment of its own') from None
    return ParallelPettingZooEnv(PlanesAsImages(CTFParallelEnv(**dict(config or {}))))
