"""The scout sub-policy's path-length shaping (beyond thesis Table 4.1): which sub-policies get it, and that it is
potential-based, so it changes how fast the scout learns but not what it is paid for a game."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("torch")

from hrlctf.experiments.reproduce import scale_config, sub_policy_config  # noqa: E402
from hrlctf.rl.config import SUB_POLICY_GAMES, train_preset  # noqa: E402
from hrlctf.rl.shaping import ShapingConfig  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402


def test_only_the_scout_is_shaped_and_only_towards_the_enemy_flag():
    for scale in ("tiny", "quick"):
        cfg = scale_config(scale)
        for name in SUB_POLICY_GAMES:
            want = ShapingConfig(attack=1.0) if name == "scout" else ShapingConfig()
            assert sub_policy_config(cfg, name).shaping == want
            assert train_preset(f"sub-{name}").shaping == want


def test_scout_shaping_telescopes_over_each_finished_game(tmp_path):
    """Per agent stream, the shaping terms of a finished game sum to -Phi(s_0) (gamma-weighted): what is added to
    the rewards the scout trains on is the same whatever it does, so the shaped and unshaped games share their
    optimal policies. Checked on a short tiny rollout with gamma = 1, where the sum is exactly -Phi(s_0)."""
    base = replace(sub_policy_config(scale_config("tiny"), "scout"), total_steps=10**9)
    cfg = replace(base, ppo=replace(base.ppo, gamma=1.0, num_envs=2, rollout_steps=64), seed=3)
    shaped = Trainer(cfg, None)
    plain = Trainer(replace(cfg, shaping=ShapingConfig()), None)
    phi0 = shaped._potential(shaped.base.state, cfg.shaping).reshape(-1)
    shaped.collect()
    plain.collect()  # the same seed: the same first actions until the rewards (which only PPO sees) differ
    rs, rp = shaped.rollout.rew.numpy(), plain.rollout.rew.numpy()
    done = shaped.rollout.done.numpy()
    assert rs.shape == rp.shape and np.array_equal(done, plain.rollout.done.numpy())  # the same games
    first_end = np.argmax(done > 0, axis=0)
    ended = np.flatnonzero(done.any(axis=0))  # streams whose first game ended inside the rollout
    assert ended.size >= 1
    for j in ended:
        k = first_end[j]
        assert np.isclose((rs[: k + 1, j] - rp[: k + 1, j]).sum(), -phi0[j], atol=1e-5)
