"""SuperSuit recipes: channels-last frame stacking, black_death_v3, and SB3 training on the PettingZoo env."""

from __future__ import annotations

import numpy as np
import pytest

ss = pytest.importorskip("supersuit", reason='needs supersuit: pip install -e ".[ecosystem]"')
pytest.importorskip("stable_baselines3", reason='needs stable-baselines3: pip install -e ".[ecosystem]"')

from stable_baselines3 import PPO  # noqa: E402

from hrlctf.envs import parallel_env  # noqa: E402
from hrlctf.envs.ecosystem import channels_last, sb3_vec_env  # noqa: E402
from hrlctf.envs.sb3 import GridCNN, cnn_policy_kwargs  # noqa: E402


def test_frame_stack_after_channels_last_stacks_channels():
    env = parallel_env(preset="tiny")
    c, h, w = env.observation_space(env.possible_agents[0]).shape
    stacked = ss.frame_stack_v1(channels_last(env), 3)
    a = env.possible_agents[0]
    assert stacked.observation_space(a).shape == (h, w, 3 * c)
    obs, _ = stacked.reset(seed=0)
    first, _ = env.reset(seed=0)
    # the newest frame is the last C channels; the first reset pads the older frames with zeros
    assert np.array_equal(obs[a][..., -c:], np.moveaxis(first[a], 0, -1))
    assert not obs[a][..., :c].any()


def test_black_death_keeps_dead_units_in_play():
    env = ss.black_death_v3(parallel_env(preset="thesis"))
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    n = len(env.possible_agents)
    for _ in range(200):
        if not env.agents:
            break
        acts = {a: int(rng.integers(5)) for a in env.agents}
        obs, *_ = env.step(acts)
        if env.agents:
            assert len(env.agents) == n  # nobody leaves before the game ends


def test_sb3_trains_on_the_supersuit_vec_env():
    venv = sb3_vec_env(preset="tiny", n_stack=2)
    n_units = venv.num_envs
    model = PPO("CnnPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=cnn_policy_kwargs(features_dim=32, channels=8, channels_last=True))
    model.learn(total_timesteps=64 * n_units * 2)
    assert model.num_timesteps >= 256 and isinstance(model.policy.features_extractor, GridCNN)
    venv.close()


def test_sb3_vec_env_rejects_bad_stack():
    with pytest.raises(ValueError, match="n_stack"):
        sb3_vec_env(preset="tiny", n_stack=0)
