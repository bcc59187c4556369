"""hrlctf: hierarchical multi-agent reinforcement learning for Capture the Flag."""

__version__ = "0.1.0"
