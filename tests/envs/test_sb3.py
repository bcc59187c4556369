"""Stable-Baselines3 recipes: SB3's own check_env on CTFEnv, MlpPolicy and GridCNN training a few hundred steps."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3", reason='needs stable-baselines3: pip install -e ".[ecosystem]"')

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402

from hrlctf.envs import CTFEnv  # noqa: E402
from hrlctf.envs.sb3 import GridCNN, cnn_policy_kwargs  # noqa: E402

STEPS = 256


def _env(preset: str = "tiny") -> CTFEnv:
    return CTFEnv(preset=preset, opponent="random")


def test_check_env_passes_sb3_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3 notes the uint8 0/1 planes are not a 0..255 image
        check_env(_env("thesis"), warn=True, skip_render_check=True)


def _learned(policy: str, **kwargs) -> PPO:
    model = PPO(policy, _env(), n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=STEPS)
    assert model.num_timesteps >= STEPS
    return model


def test_mlp_policy_trains():
    model = _learned("MlpPolicy")
    obs, _ = _env().reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and 0 <= int(action[0]) < 5


def test_grid_cnn_trains_where_nature_cnn_refuses():
    with pytest.raises((AssertionError, ValueError)):
        PPO("CnnPolicy", _env("thesis"), device="cpu")  # NatureCNN: not a 0..255 image / too small
    model = _learned("CnnPolicy", policy_kwargs=cnn_policy_kwargs(features_dim=32, channels=8))
    assert isinstance(model.policy.features_extractor, GridCNN)


def test_grid_cnn_channels_last_matches_channels_first():
    import gymnasium as gym
    import torch

    first = GridCNN(gym.spaces.Box(0, 1, (3, 5, 4), np.uint8), features_dim=8, channels=4)
    last = GridCNN(gym.spaces.Box(0, 1, (5, 4, 3), np.uint8), features_dim=8, channels=4, channels_last=True)
    last.load_state_dict(first.state_dict())
    x = torch.randint(0, 2, (2, 3, 5, 4), dtype=torch.uint8)
    assert torch.allclose(first(x), last(x.permute(0, 2, 3, 1)))


def test_grid_cnn_rejects_flat_space_naming_the_field():
    import gymnasium as gym

    with pytest.raises(ValueError, match="observation_space shape"):
        GridCNN(gym.spaces.Box(0, 1, (10,), np.uint8))
