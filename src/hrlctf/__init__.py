"""hrlctf: hierarchical multi-agent reinforcement learning for Capture the Flag."""

from .registration import ENV_ID, ENV_VERSION, register_envs

__version__ = "0.1.0"
__all__ = ["ENV_ID", "ENV_VERSION", "register_envs", "__version__"]

register_envs()
