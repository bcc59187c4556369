"""RLlib recipe: PPO on the PettingZoo env (one policy shared by every unit) for a few hundred steps."""

from __future__ import annotations

import builtins
import os

import numpy as np
import pytest

from hrlctf.envs import parallel_env
from hrlctf.envs.ecosystem import PlanesAsImages, rllib_env


def test_planes_as_images_are_channels_last_float():
    base = parallel_env(preset="tiny")
    env = PlanesAsImages(parallel_env(preset="tiny"))
    a = base.possible_agents[0]
    c, h, w = base.observation_space(a).shape
    assert env.observation_space(a).shape == (h, w, c) and env.observation_space(a).dtype == np.float32
    want, _ = base.reset(seed=4)
    got, _ = env.reset(seed=4)
    assert np.array_equal(got[a], np.moveaxis(want[a], 0, -1).astype(np.float32))
    moves = {x: 1 for x in base.possible_agents}
    want, *_ = base.step(moves)
    got, *_ = env.step(moves)
    assert all(np.array_equal(got[x], np.moveaxis(want[x], 0, -1)) for x in want)
    assert got[a] in env.observation_space(a)


def test_rllib_env_without_rllib_gives_a_one_line_hint(monkeypatch):
    real = builtins.__import__

    def no_rllib(name, *args, **kwargs):
        if name.startswith("ray.rllib"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rllib)
    # the ecosystem extra does not bring RLlib (it pins its own gymnasium): the hint names its own install
    with pytest.raises(ImportError, match=r'pip install "ray\[rllib\]" in an environment of its own') as e:
        rllib_env({"preset": "tiny"})
    assert "\n" not in str(e.value)


def test_rllib_ppo_trains_on_the_parallel_env():
    if os.environ.get("HRLCTF_REQUIRE_RLLIB"):  # .ci/run's RLlib environment: a missing RLlib is a failure
        import ray.rllib  # noqa: F401
    pytest.importorskip("ray.rllib", reason="ray[rllib] is not installed (it pins gymnasium==1.2.2; .ci/run "
                        "runs this test in an environment of its own)", exc_type=ImportError)
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env("hrlctf-tiny", rllib_env)
    env = rllib_env({"preset": "tiny"})
    assert set(env.possible_agents) == set(parallel_env(preset="tiny").possible_agents)
    ray.init(num_cpus=1, include_dashboard=False, ignore_reinit_error=True)
    try:
        config = (
            PPOConfig()
            .environment("hrlctf-tiny", env_config={"preset": "tiny"})
            .env_runners(num_env_runners=0)
            .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *args, **kwargs: "shared")
            .rl_module(model_config=DefaultModelConfig(conv_filters=[[8, [3, 3], 1], [8, [7, 7], 1]]))
            .training(train_batch_size_per_learner=256, minibatch_size=64, num_epochs=1)
            .debugging(seed=0)
        )
        algo = config.build_algo()
        result = algo.train()
        algo.stop()
    finally:
        ray.shutdown()
    assert result["num_env_steps_sampled_lifetime"] >= 256
