"""Stable-Baselines3 support: a features extractor for the CTF channel planes.

SB3's ``CnnPolicy`` with its default ``NatureCNN`` refuses the CTF observation: the planes are
``uint8`` valued 0/1 (not 0..255 images), and a 20x20 map is below NatureCNN's 36x36 minimum.
:class:`GridCNN` is a small convolutional extractor for such planes; :func:`cnn_policy_kwargs`
gives the ``policy_kwargs`` that use it (and switch SB3's /255 image scaling off)::

    from stable_baselines3 import PPO
    from hrlctf.envs import CTFEnv
    from hrlctf.envs.sb3 import cnn_policy_kwargs

    env = CTFEnv(preset="thesis", opponent="astar")
    model = PPO("CnnPolicy", env, policy_kwargs=cnn_policy_kwargs())
    # or, without convolutions: PPO("MlpPolicy", env)

Needs ``stable-baselines3`` (``pip install -e ".[ecosystem]"``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

try:
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn
except ImportError:  # pragma: no cover - depends on the environment
    raise ImportError(
        'hrlctf.envs.sb3 needs stable-baselines3 (and torch): pip install -e ".[ecosystem]"'
    ) from None

__all__ = ["GridCNN", "cnn_policy_kwargs"]


class GridCNN(BaseFeaturesExtractor):
    """Two 3x3 convolutions (padding 1, so any map size works) and a linear layer over CTF planes.

    ``observation_space`` is a ``Box`` of shape ``(C, H, W)``, or ``(H, W, C)`` with
    ``channels_last=True`` (the layout SuperSuit's ``frame_stack_v1`` stacks along).
    ``features_dim`` is the size of the output features. Planes are taken as they are (0/1 values):
    give SB3 ``normalize_images=False`` (:func:`cnn_policy_kwargs` does).
    """

    def __init__(self, observation_space: gym.spaces.Box, features_dim: int = 128, channels: int = 32,
                 channels_last: bool = False):
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 3:
            raise ValueError(f"observation_space shape = {shape!r} is not allowed; expected 3 axes "
                             "(C, H, W), or (H, W, C) with channels_last=True")
        if features_dim < 1 or channels < 1:
            raise ValueError(f"features_dim = {features_dim!r}, channels = {channels!r}: both must be >= 1")
        super().__init__(observation_space, features_dim)
        self.channels_last = bool(channels_last)
        c, h, w = (shape[2], shape[0], shape[1]) if self.channels_last else shape
        self.convs = nn.Sequential(
            nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(),
            nn.Conv2d(channels, 2 * channels, 3, padding=1), nn.ReLU(),
            nn.Flatten(),
        )
        self.linear = nn.Sequential(nn.Linear(2 * channels * h * w, features_dim), nn.ReLU())

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        x = observations.float()
        if self.channels_last:
            x = x.permute(0, 3, 1, 2)
        return self.linear(self.convs(x))


def cnn_policy_kwargs(features_dim: int = 128, channels: int = 32, channels_last: bool = False) -> dict[str, Any]:
    """``policy_kwargs`` for SB3's ``CnnPolicy`` that use :class:`GridCNN` on the raw 0/1 planes."""
    return {
        "features_extractor_class": GridCNN,
        "features_extractor_kwargs": {"features_dim": features_dim, "channels": channels,
                                      "channels_last": channels_last},
        "normalize_images": False,
    }
