"""The steady-state test of a learning curve: a regression slope over its last blocks, with a stated error rate.

A curve of per-episode win outcomes is cut, from its end, into ``blocks`` consecutive block means of ``block``
episodes each; the ordinary-least-squares slope ``b`` of those means (win rate per block) is bounded on both sides
at confidence ``level``; the curve is **steady** iff the whole interval lies inside ``(-tol, tol)``, i.e.
``|b| + half < tol`` (two one-sided tests, "TOST": a curve still rising, or falling, by ``tol`` per block or more
is declared steady at a given check with probability at most ``1 - level``).

The half-width is the larger of two bounds, so that both error models must agree that the curve is flat:

- ``t_{level, blocks-2} * se_res``: the standard error of ``b`` from the residuals of the fit (exact for normal
  block means of any variance: it holds when the win rate wanders between blocks more than a coin would, as a
  learning policy's does);
- ``z_level * se_bin``: the standard error of ``b`` from the binomial variance ``p (1 - p) / block`` of a block
  mean (``p`` the window's mean; exact for independent Bernoulli outcomes, and not fooled by a few block means
  that happen to lie on a line).

Requiring both (an intersection-union test) keeps the false-stop rate at most ``1 - level`` under either model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SteadyTest", "steady_test", "steady_state", "DEFAULT_BLOCKS", "DEFAULT_TOL", "DEFAULT_LEVEL"]

#: Block means in the fit, the slope tolerance (win rate per block) and the one-sided confidence level.
DEFAULT_BLOCKS = 8
DEFAULT_TOL = 0.01
DEFAULT_LEVEL = 0.95


@dataclass(frozen=True)
class SteadyTest:
    """The outcome of :func:`steady_test` on one curve."""

    slope: float  #: OLS slope of the block means, win rate per block
    lower: float  #: lower confidence bound of the slope
    upper: float  #: upper confidence bound of the slope
    mean: float  #: mean win rate over the window
    episodes: int  #: episodes in the window (``blocks * block``)
    steady: bool  #: ``-tol < lower`` and ``upper < tol``


def _check(outcomes: np.ndarray, block: int, blocks: int, tol: float, level: float) -> np.ndarray:
    for name, v, lo in (("block", block, 1), ("blocks", blocks, 3)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} = {v!r} is not allowed; expected an integer >= {lo}")
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol = {tol!r} is not allowed; expected a finite number > 0 (win rate per block)")
    if not (isinstance(level, int | float) and 0.5 < level < 1):
        raise ValueError(f"level = {level!r} is not allowed; expected a number in (0.5, 1)")
    y = np.asarray(outcomes, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError(f"outcomes has shape {y.shape}; expected a 1-D array of per-episode outcomes")
    if y.size and not (np.isfinite(y).all() and y.min() >= 0.0 and y.max() <= 1.0):
        raise ValueError("outcomes is not allowed; expected per-episode win outcomes, each in [0, 1]")
    return y


def steady_test(outcomes: np.ndarray, block: int, blocks: int = DEFAULT_BLOCKS, tol: float = DEFAULT_TOL,
                level: float = DEFAULT_LEVEL) -> SteadyTest | None:
    """The slope test (module docstring) on the last ``blocks * block`` of ``outcomes``; ``None`` when the curve
    has fewer episodes than that."""
    from scipy.stats import norm
    from scipy.stats import t as student_t

    y = _check(outcomes, block, blocks, tol, level)
    n = blocks * block
    if y.size < n:
        return None
    means = y[-n:].reshape(blocks, block).mean(axis=1)
    x = np.arange(blocks, dtype=np.float64) - (blocks - 1) / 2
    sxx = float(x @ x)
    slope = float(x @ (means - means.mean()) / sxx)
    resid = means - means.mean() - slope * x
    se_res = math.sqrt(float(resid @ resid) / (blocks - 2) / sxx)
    p = float(means.mean())
    se_bin = math.sqrt(max(p * (1.0 - p), 0.0) / block / sxx)
    half = max(float(student_t.ppf(level, blocks - 2)) * se_res, float(norm.ppf(level)) * se_bin)
    lo, hi = slope - half, slope + half
    return SteadyTest(slope=slope, lower=lo, upper=hi, mean=p, episodes=n, steady=bool(-tol < lo and hi < tol))


def steady_state(outcomes: np.ndarray, block: int, blocks: int = DEFAULT_BLOCKS, tol: float = DEFAULT_TOL,
                 level: float = DEFAULT_LEVEL) -> bool:
    """Whether the curve ``outcomes`` (per-episode win outcomes in [0, 1]) is steady: :func:`steady_test` holds
    (``False`` while it has fewer than ``blocks * block`` episodes)."""
    res = steady_test(outcomes, block, blocks, tol, level)
    return res is not None and res.steady
