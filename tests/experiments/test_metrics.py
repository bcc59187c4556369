"""delta, tau and sigma against synthetic curves with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("scipy")

from hrlctf.experiments.metrics import adaptation_metrics, mean_interval, summarise  # noqa: E402


def test_recovering_curve():
    # drop from 0.8 to 0.5, linear recovery to 0.7 by episode 4000 (log every 1000), then flat
    x = np.arange(11) * 1000.0
    y = np.array([0.5, 0.55, 0.6, 0.65, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7])
    m = adaptation_metrics(x, y, source=0.8)
    assert m.delta == pytest.approx(0.3)
    assert m.sigma == pytest.approx(0.7)
    assert m.tau == 4000.0  # the first point within 0.02 of sigma that stays there for 3 logs


def test_tau_needs_the_curve_to_stay_near_sigma():
    x = np.arange(10.0)
    y = np.array([0.2, 0.6, 0.3, 0.3, 0.6, 0.6, 0.61, 0.6, 0.59, 0.6])  # touches sigma at 1, stays from 4
    m = adaptation_metrics(x, y, source=0.6, hold=3)
    assert m.sigma == pytest.approx(0.595)
    assert m.tau == 4.0
    assert adaptation_metrics(x, y, source=0.6, hold=1).tau == 1.0


def test_tau_is_na_when_the_steady_state_is_not_above_the_drop():
    x = np.arange(10.0)
    y = np.array([0.5, 0.45, 0.4, 0.4, 0.42, 0.4, 0.4, 0.41, 0.4, 0.4])  # keeps falling after the change
    m = adaptation_metrics(x, y, source=0.7)
    assert m.tau is None and m.delta == pytest.approx(0.2) and m.sigma == pytest.approx(0.4)


def test_negative_delta_when_the_target_is_easier():
    m = adaptation_metrics([0, 1, 2, 3, 4], [0.9, 0.92, 0.95, 0.95, 0.95], source=0.8)
    assert m.delta == pytest.approx(-0.1) and m.tau == 2.0


def test_bad_curves_are_refused():
    with pytest.raises(ValueError, match="increasing"):
        adaptation_metrics([0, 2, 1], [0.1, 0.2, 0.3], source=0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        adaptation_metrics([0, 1], [0.1, 1.2], source=0.5)
    with pytest.raises(ValueError, match="source"):
        adaptation_metrics([0, 1], [0.1, 0.2], source=2.0)


def test_mean_interval_uses_student_t():
    m, lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * np.std([1, 2, 3, 4], ddof=1) / 2  # t(0.975, 3) = 3.1824
    assert m == 2.5 and lo == pytest.approx(2.5 - half) and hi == pytest.approx(2.5 + half)
    assert math.isnan(mean_interval([1.0])[1])


def test_summarise_counts_defined_taus():
    x = np.arange(10.0)
    ok = adaptation_metrics(x, [0.5, 0.6, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7], source=0.8)
    na = adaptation_metrics(x, [0.5, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4], source=0.8)
    s = summarise([ok, na, ok])
    assert s["replicates"] == 3 and s["tau_defined"] == 2 and s["tau"] == ok.tau
    assert s["delta"] == pytest.approx(0.3)
