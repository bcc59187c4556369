"""The faces users and trainers see: the batched vector env, Gymnasium and PettingZoo envs, opponents, wrappers.

Importing this package registers the Gymnasium id ``hrlctf/CTF-v0``.
"""

from .gym_env import ENV_ID, ENV_VERSION, CTFEnv, register_envs
from .parallel import CTFParallelEnv, parallel_env
from .vector import CTFVectorEnv

__all__ = ["ENV_ID", "ENV_VERSION", "CTFEnv", "CTFParallelEnv", "CTFVectorEnv", "parallel_env", "register_envs"]
