"""Switching rules of the hierarchical controller and the segmented advantage, against hand-worked examples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.rl.ppo import gae, segmented_gae  # noqa: E402
from hrlctf.rl.switching import (  # noqa: E402
    Confidence,
    ConfidenceCode,
    EveryStep,
    FixedStep,
    make_rule,
    uncertainty,
)


def probs_with_u(u: float) -> np.ndarray:
    """A 3-option distribution (p, q, q) whose uncertainty mean(-p ln p) is ``u`` (found by bisection)."""
    lo, hi = 1 / 3, 1.0
    for _ in range(100):
        p = (lo + hi) / 2
        q = (1 - p) / 2
        val = -(p * math.log(p) + 2 * q * math.log(q)) / 3 if q > 0 else 0.0
        lo, hi = (p, hi) if val > u else (lo, p)
    return np.array([p, (1 - p) / 2, (1 - p) / 2])


def test_uncertainty_is_entropy_over_option_count():
    assert uncertainty(np.full(3, 1 / 3)) == pytest.approx(math.log(3) / 3)
    assert uncertainty(np.array([1.0, 0.0, 0.0])) == 0.0
    assert uncertainty(probs_with_u(0.2)) == pytest.approx(0.2, abs=1e-9)


def test_confidence_code_rule_hand_worked_sequence():
    rule = ConfidenceCode(c_delta=0.01, c_floor=0.10)
    rule.allocate(1, 1)
    us = [0.30, 0.32, 0.305, 0.30, 0.05, 0.12, 0.11, 0.115]
    # step 0: theta 1.0 -> switch (first step always), theta = 0.30
    # step 1: 0.32 >= 0.30 -> no, theta = 0.31;  step 2: 0.305 < 0.31 -> switch, theta = 0.305
    # step 3: 0.30 < 0.305 -> switch, theta = 0.30;  step 4: 0.05 < 0.30 -> switch, theta = 0.05
    # step 5: 0.12 >= 0.05 -> no, theta = max(0.06, 0.10) = 0.10 (the floor)
    # step 6: 0.11 >= 0.10 -> no, theta = 0.11;  step 7: 0.115 >= 0.11 -> no, theta = 0.12
    want = [True, False, True, True, True, False, False, False]
    thetas = [0.30, 0.31, 0.305, 0.30, 0.05, 0.10, 0.11, 0.12]
    for u, w, th in zip(us, want, thetas, strict=True):
        s = rule.step(probs_with_u(u)[None, None])
        assert bool(s[0, 0]) == w, u
        assert rule.theta[0, 0] == pytest.approx(th, abs=1e-9)


def test_confidence_code_threshold_resets_per_game_and_agents_are_independent():
    rule = ConfidenceCode()
    rule.allocate(2, 2)
    p = np.stack([probs_with_u(0.3), probs_with_u(0.3)])[None].repeat(2, 0)  # (2, 2, 3)
    assert rule.step(p).all()  # the first step switches everywhere
    p2 = p.copy()
    p2[0, 1] = probs_with_u(0.2)
    s = rule.step(p2)
    assert s.tolist() == [[False, True], [False, False]]
    rule.reset(np.array([False, True]))
    assert rule.theta[1].tolist() == [1.0, 1.0] and rule.theta[0, 0] == pytest.approx(0.31)
    assert rule.step(p)[1].all()  # game 1 started a new episode: switch again


def test_fixed_step_counts_per_agent_from_each_episode_start():
    rule = FixedStep(3)
    rule.allocate(2, 2)
    p = np.full((2, 2, 3), 1 / 3)
    got = [rule.step(p)[:, 0].tolist() for _ in range(4)]
    assert got == [[True, True], [False, False], [False, False], [True, True]]
    rule.reset(np.array([False, True]))  # game 1's episode ends after 4 steps
    got = [rule.step(p)[:, 0].tolist() for _ in range(3)]
    assert got == [[False, True], [False, False], [True, False]]


def test_every_step_and_factory_errors():
    rule = make_rule("every")
    rule.allocate(3, 2)
    assert rule.step(np.full((3, 2, 3), 1 / 3)).all() and isinstance(rule, EveryStep)
    with pytest.raises(ConfigError, match="hc.switching"):
        make_rule("sometimes")
    with pytest.raises(ConfigError, match="hc.fixed_steps"):
        FixedStep(0)
    with pytest.raises(ConfigError, match="hc.c_delta"):
        Confidence(c_delta=-0.1)


@pytest.mark.parametrize("rule", [Confidence(c_max=0.3, c_delta=0.05), ConfidenceCode()], ids=lambda r: r.name)
def test_rule_state_round_trip(rule):
    rule.allocate(1, 2)
    rule.step(np.full((1, 2, 3), 1 / 3))
    saved = rule.get_state()
    a = rule.step(np.stack([probs_with_u(0.2), probs_with_u(0.4)])[None])
    rule.set_state(saved)
    b = rule.step(np.stack([probs_with_u(0.2), probs_with_u(0.4)])[None])
    assert (a == b).all()


def test_segmented_gae_hand_computed():
    g, lam = 0.9, 0.8
    # one stream, 6 steps: segments [0,1,2] and [3,4] end with a done at 4; step 5 starts a new episode
    r = torch.tensor([[1.0], [0.0], [2.0], [0.5], [1.0], [3.0]])
    v = torch.tensor([[0.4], [9.0], [9.0], [0.7], [9.0], [0.2]])  # 9s are never read (not starts)
    d = torch.tensor([[0.0], [0.0], [0.0], [0.0], [1.0], [0.0]])
    s = torch.tensor([[1], [0], [0], [1], [0], [1]], dtype=torch.bool)
    last = torch.tensor([0.6])
    adv, ret = segmented_gae(r, v, d, s, last, g, lam)
    a5 = 3.0 + g * 0.6 - 0.2  # a one-step segment bootstrapped from the value after the rollout
    a3 = 0.5 + g * 1.0 - 0.7  # ends with the episode: no bootstrap, no chaining
    r0 = 1.0 + g * 0.0 + g**2 * 2.0
    a0 = r0 + g**3 * 0.7 - 0.4 + lam * g**3 * a3
    want = torch.tensor([[a0], [0.0], [0.0], [a3], [0.0], [a5]])
    torch.testing.assert_close(adv, want)
    torch.testing.assert_close(ret[s], (want + v)[s])
    assert (ret[~s] == 0).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_segmented_gae_with_a_start_every_step_is_ordinary_gae(t_len, b, seed):
    gen = torch.Generator().manual_seed(seed)
    r = torch.randn(t_len, b, generator=gen)
    v = torch.randn(t_len, b, generator=gen)
    d = (torch.rand(t_len, b, generator=gen) < 0.2).float()
    last = torch.randn(b, generator=gen)
    s = torch.ones(t_len, b, dtype=torch.bool)
    a1, r1 = segmented_gae(r, v, d, s, last, 0.97, 0.9)
    a2, r2 = gae(r, v, d, last, 0.97, 0.9)
    torch.testing.assert_close(a1, a2)
    torch.testing.assert_close(r1, r2)
