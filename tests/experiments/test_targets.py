"""The "faster" targets: two decisions per step by default, the straight two-cell run on request (issue 20 item 4)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from hrlctf.envs.vector import CTFVectorEnv  # noqa: E402
from hrlctf.experiments.adaptation import FAST_MODES, TARGETS, target_game  # noqa: E402
from hrlctf.game.config import ConfigError, preset  # noqa: E402


@pytest.mark.parametrize("target", [t for t, (_, speed) in TARGETS.items() if speed == "faster"])
def test_a_faster_enemy_takes_two_decisions_per_step_not_a_straight_run(target):
    src = preset("thesis")
    g = target_game(src, target)
    assert (g.red.ground.decisions, g.red.ground.speed) == (2, 1)
    assert g.blue.ground == src.blue.ground and g.red.air == src.red.air
    straight = target_game(src, target, fast_mode="straight")
    assert (straight.red.ground.decisions, straight.red.ground.speed) == (1, 2)
    mirrored = target_game(src, target, enemy="blue")
    assert (mirrored.blue.ground.decisions, mirrored.red.ground.decisions) == (2, 1)


def test_other_targets_keep_one_decision_and_a_bad_fast_mode_is_named():
    for target, (_, speed) in TARGETS.items():
        if speed != "faster":
            assert target_game(preset("thesis"), target).red.ground.decisions == 1
    assert FAST_MODES == ("decisions", "straight")
    with pytest.raises(ConfigError, match=r"fast_mode = 'double' is not allowed; expected one of decisions, straight"):
        target_game(preset("thesis"), "fast", fast_mode="double")


def test_the_fast_target_runs_in_the_training_env_with_one_clock_tick_per_step():
    g = target_game(preset("thesis"), "fast")
    env = CTFVectorEnv(g, num_envs=8, team="blue", opponent=["astar", "patrol", "random"], seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    since = np.zeros(8, np.int64)  # env steps since each game's episode began
    n_ended = 0
    for _ in range(60):
        _, _, te, tr, info = env.step(rng.integers(0, 5, (8, 4)))
        since += 1
        ended = te | tr
        np.testing.assert_array_equal(info["episode_length"][ended], since[ended])
        np.testing.assert_array_equal(env.state.t[~ended], since[~ended])
        n_ended += int(ended.sum())
        since[ended] = 0
    assert n_ended > 0  # the episode-end branch was exercised
