"""Trained policies as players (``rl.policy``): read once, shared by every player, state saved and restored."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.envs.opponents import make_opponent  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides, preset  # noqa: E402
from hrlctf.game.engine import Engine  # noqa: E402
from hrlctf.rl.policy import TrainedPolicy, load_player, load_policy  # noqa: E402
from hrlctf.rl.pretrained import pretrained_path  # noqa: E402


@pytest.fixture(scope="module", params=["ppo", "hrl"])
def policy(request) -> TrainedPolicy:
    return load_policy(pretrained_path(request.param))


def _game(policy: TrainedPolicy):
    return apply_overrides(policy.train_cfg.game, ["map.bank_size=8", "max_steps=12"])


def _actions(player, cfg, steps: int, seed: int = 3, state=None, engine=None):
    """Blue ``player`` against random red for ``steps`` steps of two games; returns blue's actions per step."""
    engine = engine or Engine(cfg)
    if state is None:
        state = engine.new_state(2, seeds=seed)
        player.seed(np.array([seed, seed + 1]))
        player.reset(state, np.ones(2, bool))
    red = make_opponent("random", cfg, 1)
    red.seed(np.array([seed, seed + 1]) + 99)
    red.reset(state, np.ones(2, bool))
    out = []
    acts = np.zeros((2, state.layout.n_units), np.int8)
    for _ in range(steps):
        a = player.act(state)
        out.append(a.copy())
        acts[:, state.layout.team_units(0)] = a
        acts[:, state.layout.team_units(1)] = red.act(state)
        engine.step(state, acts)
    return out, state


def test_players_share_the_network_and_play_as_loaded_players(policy):
    cfg = _game(policy)
    a, b = policy.player(cfg, 0), policy.player(cfg, 0)
    assert a.net is b.net is policy.net and a.library is b.library is policy.library
    assert (policy.library is not None) == policy.train_cfg.hc.enabled
    first, _ = _actions(a, cfg, 6)
    again, _ = _actions(b, cfg, 6)  # a second player of the same policy is independent of the first
    fresh, _ = _actions(load_player(policy.run.path, cfg, 0), cfg, 6)
    for x, y, z in zip(first, again, fresh, strict=True):
        assert np.array_equal(x, y) and np.array_equal(x, z)
        assert x.dtype == np.int8 and x.shape == (2, cfg.blue.n_ground + cfg.blue.n_air)


def test_a_player_resumes_from_its_saved_state(policy):
    cfg = _game(policy)
    engine = Engine(cfg)
    p = policy.player(cfg, 0)
    _, state = _actions(p, cfg, 3, engine=engine)
    saved, at = p.get_state(), state.copy()
    rest, _ = _actions(p, cfg, 4, state=state, engine=engine)
    q = policy.player(cfg, 0)
    q.set_state(saved, at)
    resumed, _ = _actions(q, cfg, 4, state=at, engine=engine)
    for x, y in zip(rest, resumed, strict=True):
        assert np.array_equal(x, y)
    assert policy.player(cfg, 0).get_state()["n"] == -1  # not used yet


def test_most_likely_actions_do_not_depend_on_the_seed(policy):
    if policy.train_cfg.hc.enabled and not policy.train_cfg.hc.deterministic_subpolicies:
        pytest.skip("the HC's sub-policies sample their actions")
    cfg = _game(policy)
    one, _ = _actions(policy.player(cfg, 0, deterministic=True), cfg, 4, seed=3)
    p = policy.player(cfg, 0, deterministic=True)
    engine = Engine(cfg)
    state = engine.new_state(2, seeds=3)
    p.seed(np.array([1234, 5678]))
    p.reset(state, np.ones(2, bool))
    two, _ = _actions(p, cfg, 4, state=state, engine=engine)
    for x, y in zip(one, two, strict=True):
        assert np.array_equal(x, y)


def test_a_game_it_was_not_trained_for_is_refused(policy):
    p = policy.player(preset("thesis"), 0)  # 20x20: other observations than its 12x12 training game
    state = Engine(apply_overrides(preset("thesis"), ["map.bank_size=4"])).new_state(1, seeds=0)
    with pytest.raises(ConfigError, match="trained on"):
        p.act(state)
