"""The steady-state test (:mod:`hrlctf.experiments.steady`): its false-stop rate on rising curves, its power on
flat ones, against the rule it replaced, and its input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("scipy")

from hrlctf.experiments.steady import SteadyTest, steady_state, steady_test  # noqa: E402

BLOCK, BLOCKS, TOL = 1024, 8, 0.01  # the quick and standard scales' blocks (steady_window) and the defaults
N = 1000  # simulated curves per case


def _curves(rng: np.random.Generator, slope: float, n: int = N, p_end: float = 0.6) -> np.ndarray:
    """``n`` Bernoulli curves of ``BLOCKS * BLOCK`` episodes whose win probability rises ``slope`` per block."""
    i = np.arange(BLOCKS * BLOCK)
    p = np.clip(p_end - slope * (i[-1] - i) / BLOCK, 0.0, 1.0)
    return (rng.random((n, i.size)) < p).astype(np.float64)


def _old_rule(y: np.ndarray, block: int, tol: float = 0.02, z: float = 2.0, checks: int = 2) -> bool:
    """The rule this test replaced (adaptation.steady_state before issue 20): the last two blocks' means differ by at
    most max(tol, z * se), at two ends half a block apart."""
    step = block // 2
    for k in range(checks):
        end = y.size - k * step
        a, b = y[end - block:end].mean(), y[end - 2 * block:end - block].mean()
        p = 0.5 * (a + b)
        if abs(a - b) > max(tol, z * math.sqrt(2.0 * p * (1.0 - p) / block)):
            return False
    return True


def _sigma3(p: float, n: int = N) -> float:
    """Three binomial standard errors of a rate ``p`` estimated from ``n`` curves (the sampling tolerance)."""
    return 3.0 * math.sqrt(p * (1.0 - p) / n)


def test_curves_rising_at_the_tolerance_are_stopped_at_most_5_percent_of_the_time():
    rng = np.random.default_rng(20)
    rising = _curves(rng, TOL)
    rate = np.mean([steady_state(y, BLOCK, BLOCKS, TOL) for y in rising])
    # the construction's bound is 5 % (two one-sided 95 % tests; measured 2.9 % with 2000 curves); the
    # simulation's own noise at 5 % with N = 1000 curves is one binomial se = 0.69 %, so 3 se is allowed on top
    assert rate <= 0.05 + _sigma3(0.05)
    falling = _curves(rng, -TOL)  # a falling curve is not steady either
    assert np.mean([steady_state(y, BLOCK, BLOCKS, TOL) for y in falling]) <= 0.05 + _sigma3(0.05)


def test_the_old_rule_stopped_most_curves_that_still_rise_and_the_new_one_none():
    rng = np.random.default_rng(21)
    steep = _curves(rng, 0.03)
    old = np.mean([_old_rule(y, BLOCK) for y in steep])
    new = np.mean([steady_state(y, BLOCK, BLOCKS, TOL) for y in steep])
    assert old > 0.40 + _sigma3(0.5)  # measured 0.56 (the issue: 46-56 %); 3 se at N = 1000 is 4.7 %
    assert new <= _sigma3(0.01)  # three times the tolerance: the bound is ~6 se(b) below; measured 0 of 2000
    gentle = _curves(rng, TOL, n=400)
    assert np.mean([_old_rule(y, BLOCK) for y in gentle]) > 0.5  # measured 0.86 at 0.01 per block


def test_flat_curves_are_declared_steady_at_the_first_check_with_the_stated_power():
    rng = np.random.default_rng(22)
    # power at p = 0.5 (the hardest p: the largest binomial variance), measured 0.952 with 2000 curves; asserted
    # >= 0.90, which is that figure less its own and this sample's 3-se noise (0.014 + 0.021)
    flat = (rng.random((N, BLOCKS * BLOCK)) < 0.5).astype(np.float64)
    assert np.mean([steady_state(y, BLOCK, BLOCKS, TOL) for y in flat]) >= 0.90
    lopsided = (rng.random((400, BLOCKS * BLOCK)) < 0.9).astype(np.float64)  # measured 1.0
    assert np.mean([steady_state(y, BLOCK, BLOCKS, TOL) for y in lopsided]) >= 0.97


def test_the_slope_and_its_bounds_are_those_of_the_block_means():
    block = 64
    line = np.repeat(0.3 + 0.02 * np.arange(BLOCKS), block)  # fractional outcomes on an exact line
    res = steady_test(np.concatenate([np.zeros(10), line]), block)  # only the last BLOCKS blocks count
    assert isinstance(res, SteadyTest) and res.episodes == BLOCKS * block
    assert res.slope == pytest.approx(0.02) and res.mean == pytest.approx(0.37)
    # no residuals: the half-width is the binomial bound z * sqrt(p (1 - p) / block / sum (x - mean x)^2)
    half = 1.6448536 * math.sqrt(0.37 * 0.63 / block / 42.0)
    assert res.upper - res.slope == pytest.approx(half) and res.slope - res.lower == pytest.approx(half)
    assert not res.steady
    # a flat curve: steady once blocks resolve the tolerance (z * sqrt(0.25 / block / 42) < TOL: block >= 162)
    assert steady_test(np.full(BLOCKS * BLOCK, 0.5), BLOCK).steady
    assert not steady_test(np.full(BLOCKS * block, 0.5), block).steady  # 64-episode blocks cannot tell 0.01
    assert steady_test(np.zeros(BLOCKS * block), block).steady  # always lost: no noise, a flat curve
    assert steady_test(np.full(BLOCKS * block - 1, 0.5), block) is None  # too short: no test
    assert not steady_state(np.full(BLOCKS * block - 1, 0.5), block)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"block": 0}, "block"), ({"block": 2.5}, "block"), ({"block": True}, "block"), ({"blocks": 2}, "blocks"),
    ({"tol": 0.0}, "tol"), ({"tol": float("nan")}, "tol"), ({"tol": "0.01"}, "tol"), ({"level": 1.0}, "level"),
    ({"level": 0.5}, "level"), ({"outcomes": np.zeros((4, 4))}, "outcomes"),
    ({"outcomes": np.full(512, 1.5)}, "outcomes"), ({"outcomes": np.full(512, np.nan)}, "outcomes"),
])
def test_bad_inputs_are_refused_in_one_line_naming_them(kwargs, field):
    args = {"outcomes": np.full(512, 0.5), "block": 64, **kwargs}
    with pytest.raises(ValueError, match=f"^{field} ") as e:
        steady_test(**args)
    assert "\n" not in str(e.value)
