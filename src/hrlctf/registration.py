"""Gymnasium registration of ``hrlctf/CTF-v<ENV_VERSION>`` (cheap: the env module loads on first make).

``import hrlctf`` registers the id, so ``gymnasium.make("hrlctf/CTF-v0")`` works after it and
``gymnasium.make("hrlctf:hrlctf/CTF-v0")`` works without any import.
"""

from __future__ import annotations

import gymnasium as gym

#: Bumped whenever the rules, rewards, observations or spaces change.
ENV_VERSION = 0
ENV_ID = f"hrlctf/CTF-v{ENV_VERSION}"


def register_envs() -> None:
    """Register :data:`ENV_ID` with Gymnasium (idempotent).

    The entry point is ``hrlctf.envs.gym_env:CTFEnv`` and ``gymnasium.make`` keyword arguments are
    passed to it. ``max_episode_steps`` is not set: the game truncates itself at ``max_steps``.
    """
    if ENV_ID in gym.registry:
        return
    gym.register(id=ENV_ID, entry_point="hrlctf.envs.gym_env:CTFEnv")
