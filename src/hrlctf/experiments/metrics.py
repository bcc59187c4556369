"""The adaptation metrics of the thesis (§4.3.4, Figure 4.4): delta, tau and sigma from a win-rate curve.

A curve is the win rate logged during online training in the target environment: ``episodes[i]`` training
episodes after the change, ``win[i]`` the moving-average win rate at that point. With ``source`` the
steady-state win rate in the source environment just before the change:

- **delta** (immediate drop) = ``source - win[0]``: the first logged point is the performance right after
  the change;
- **sigma** (steady state) = the mean of the last ``tail`` fraction of the points (default 20 %, as the
  published code);
- **tau** (recovery time) = ``episodes[i]`` of the first point from which the curve stays within ``tol``
  (default 0.02, the thesis's "within 2 %", absolute) of sigma for ``hold`` consecutive points (default 3;
  the published code used 3 logs); **N/A** (``None``) when sigma is not above the win rate right after the
  change ("did not reach a steady-state performance above the initial performance drop"), or when no such
  point exists.

:func:`summarise` gives the mean and a Student-t 95 % interval over replicates, with the number of
replicates where tau was defined.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["AdaptationMetrics", "adaptation_metrics", "summarise", "mean_interval"]


@dataclass(frozen=True)
class AdaptationMetrics:
    """delta, tau (None = N/A) and sigma of one run, plus the two win rates they come from."""

    delta: float
    tau: float | None
    sigma: float
    source: float
    after_change: float

    def to_dict(self) -> dict[str, float | None]:
        """A JSON-ready dict."""
        return asdict(self)


def adaptation_metrics(episodes: Sequence[float], win: Sequence[float], source: float, *, tol: float = 0.02,
                       hold: int = 3, tail: float = 0.2) -> AdaptationMetrics:
    """delta, tau and sigma of one target-environment curve (module docstring)."""
    x = np.asarray(episodes, np.float64)
    y = np.asarray(win, np.float64)
    if x.ndim != 1 or x.shape != y.shape or x.size < 2:
        raise ValueError(f"episodes and win must be 1-D of the same length >= 2; got {x.shape} and {y.shape}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("episodes must be strictly increasing")
    if not np.all(np.isfinite(y)) or y.min() < 0 or y.max() > 1:
        raise ValueError("win rates must be finite numbers in [0, 1]")
    if not 0.0 <= source <= 1.0:
        raise ValueError(f"source = {source!r} is not a win rate in [0, 1]")
    if not (0.0 < tail <= 1.0 and tol >= 0 and hold >= 1):
        raise ValueError("expected 0 < tail <= 1, tol >= 0 and hold >= 1")
    k = max(1, int(math.ceil(tail * y.size)))
    sigma = float(y[-k:].mean())
    after = float(y[0])
    tau: float | None = None
    if sigma > after:
        near = np.abs(y - sigma) <= tol + 1e-12
        h = min(hold, y.size)
        for i in range(y.size - h + 1):
            if near[i:i + h].all():
                tau = float(x[i])
                break
    return AdaptationMetrics(delta=float(source - after), tau=tau, sigma=sigma, source=float(source),
                             after_change=after)


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean and the Student-t ``confidence`` interval ``(mean, lo, hi)``; one value gives ``(v, nan, nan)``."""
    from scipy.stats import t as student_t

    v = np.asarray(values, np.float64)
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(v.mean())
    if v.size == 1:
        return (m, math.nan, math.nan)
    half = float(student_t.ppf(0.5 + confidence / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return (m, m - half, m + half)


def summarise(runs: Sequence[AdaptationMetrics]) -> dict[str, float | int]:
    """Mean and 95 % interval of delta, tau (over the replicates where it is defined) and sigma."""
    out: dict[str, float | int] = {"replicates": len(runs)}
    taus = [r.tau for r in runs if r.tau is not None]
    for name, vals in (("delta", [r.delta for r in runs]), ("tau", taus), ("sigma", [r.sigma for r in runs])):
        m, lo, hi = mean_interval(vals)
        out[name], out[f"{name}_lo"], out[f"{name}_hi"] = m, lo, hi
    out["tau_defined"] = len(taus)
    return out
