"""Table 4.2's Markdown: intervals for δ and σ, τ with the count of replicates it rests on, bold τ only from 3."""

from __future__ import annotations

import math

from hrlctf.experiments.reproduce import TAU_BOLD_MIN, format_table


def _summary(delta: float, tau: float, k: int, sigma: float, n: int = 4) -> dict:
    return {"replicates": n, "delta": delta, "delta_lo": delta - 0.1, "delta_hi": delta + 0.1,
            "tau": tau if k else math.nan, "tau_lo": math.nan, "tau_hi": math.nan, "tau_defined": k,
            "sigma": sigma, "sigma_lo": sigma - 0.05, "sigma_hi": sigma + 0.05}


def _row(**methods: dict) -> dict:
    return {"target": "strong", "strength": "stronger", "speed": "same", **methods}


def test_tau_shows_its_count_and_is_bold_only_on_enough_replicates():
    assert TAU_BOLD_MIN == 3
    # fixed HC's τ is lower but rests on 2 of 4 replicates: the bold goes to confidence HC's (3 of 4)
    table = format_table([_row(confidence=_summary(0.1, 200, 3, 0.4), fixed=_summary(0.2, 50, 2, 0.3),
                               ppo=_summary(0.3, 0, 0, 0.5))], ["confidence", "fixed", "ppo"])
    cells = [c.strip() for c in table.splitlines()[2].strip("|").split("|")]
    assert cells[:2] == ["Strong", "-"]
    assert cells[2:5] == ["**0.100** [0.00, 0.20]", "**200** (3/4)", "0.400 [0.35, 0.45]"]
    assert cells[5:8] == ["0.200 [0.10, 0.30]", "50 (2/4)", "0.300 [0.25, 0.35]"]
    assert cells[8:11] == ["0.300 [0.20, 0.40]", "N/A (0/4)", "**0.500** [0.45, 0.55]"]


def test_no_tau_is_bold_when_none_rests_on_three_replicates():
    table = format_table([_row(confidence=_summary(0.1, 200, 2, 0.4), fixed=_summary(0.2, 50, 1, 0.3))],
                         ["confidence", "fixed"])
    line = table.splitlines()[2]
    assert "200 (2/4)" in line and "50 (1/4)" in line and line.count("**") == 4  # δ and σ only


def test_a_single_replicate_has_no_interval():
    s = _summary(0.1, 20, 1, 0.4, n=1)
    s.update(delta_lo=math.nan, delta_hi=math.nan, sigma_lo=math.nan, sigma_hi=math.nan)
    line = format_table([_row(confidence=s)], ["confidence"]).splitlines()[2]
    assert line == "| Strong | - | 0.100 | 20 (1/1) | 0.400 |"
