"""The flight summary: the numbers (closed forms) and the JSON keys the issue asks for."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uam_offboard.flight.summary import (
    HOLD_S,
    ErrorSeries,
    build_summary,
    convergence_time,
    format_summary,
    settling_time,
    write_summary,
)


def series(t, e):
    s = ErrorSeries(capacity=4)          # grows past its first capacity
    for ti, ei in zip(t, e, strict=True):
        s.add(float(ti), *map(float, ei))
    return s


def test_settling_time_of_an_exponential_is_tau_ln_20():
    tau = 0.2
    t = np.arange(0.0, 3.0, 0.001)
    e = 0.1 * np.exp(-t / tau)
    # band = 5 % of the peak (the steady envelope is smaller): T = tau ln 20
    assert settling_time(t, e, 0.0, steady_m=1e-4) == pytest.approx(tau * math.log(20), abs=2e-3)
    # a wider steady-state envelope is reached earlier: 0.1 e^(-T/tau) = 0.02
    assert settling_time(t, e, 0.0, steady_m=0.02) == pytest.approx(tau * math.log(5), abs=2e-3)


def test_a_zero_crossing_oscillation_is_not_settled_until_it_stays_inside():
    t = np.arange(0.0, 4.0, 0.001)
    e = 0.1 * np.exp(-t / 1.0) * np.cos(2 * np.pi * 1.0 * t)
    T = settling_time(t, e, 0.0, steady_m=1e-4)
    # the last exit from the 5 mm band is near where the envelope crosses it (t ~ ln 20)
    assert 2.5 < T < math.log(20) + 0.01
    # an error that never comes back inside counts the whole window
    assert settling_time(t, np.full_like(t, 0.1), 0.0, 0.01) == pytest.approx(t[-1])
    assert HOLD_S > 0


def test_convergence_averages_the_axes():
    t = np.arange(0.0, 2.0, 0.001)
    e = np.stack([0.1 * np.exp(-t / 0.1), np.zeros_like(t), 0.1 * np.exp(-t / 0.3)], axis=1)
    mean, axes = convergence_time(series(t, e), 0.0, [1e-4, 1e-4, 1e-4])
    assert axes[1] == 0.0
    assert axes[0] == pytest.approx(0.1 * math.log(20), abs=2e-3)
    assert mean == pytest.approx(np.mean(axes))


def test_summary_has_the_issue_keys_and_is_strict_json(tmp_path):
    t = np.arange(0.0, 10.0, 0.01)
    e = np.stack([0.01 * np.sin(t), -0.02 * np.ones_like(t), np.zeros_like(t)], axis=1)
    d = build_summary(completed=True, tracking=series(t, e), settling=ErrorSeries(),
                      settle_t0_s=math.nan, loop={"rate_hz": 99.9, "p99_jitter_ms": 0.4,
                                                  "overruns": 0},
                      failsafes=[], extra={"mission": "m", "controller": "cngftsm"})
    for key in ("completed", "mean_abs_error_m", "max_abs_error_m", "convergence_time_s",
                "loop", "failsafes"):
        assert key in d
    assert d["mean_abs_error_m"][0] == pytest.approx(np.mean(np.abs(0.01 * np.sin(t))))
    assert d["mean_abs_error_m"][1:] == pytest.approx([0.02, 0.0])
    assert d["max_abs_error_m"][1] == pytest.approx(0.02)
    assert d["convergence_time_s"] is None          # no settling samples: NaN -> null
    path = tmp_path / "s.json"
    write_summary(path, d)
    back = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert back == d
    text = format_summary(d)
    assert "completed" in text and "[" in text and "mm" in text and "none" in text
