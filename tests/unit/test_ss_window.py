"""Issue 15 item 5: where the steady-state window opens is a reading of the paper, offered
both ways (``StudyOptions.ss_window``, ``reproduce --ss-window``). Closed-form traces whose
steady-state error under each reading is known by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uam_offboard.cli import main
from uam_offboard.study.metrics import (
    DEFAULT_SS_WINDOW,
    SS_WINDOWS,
    run_metrics,
    segment_metrics,
    step_floor_m,
)

DT = 1e-3
T = np.arange(0, 10, DT)


def test_the_readings_and_the_default():
    assert SS_WINDOWS == ("arrival", "settle") and DEFAULT_SS_WINDOW == "arrival"
    from uam_offboard.study.runner import StudyOptions

    assert StudyOptions().ss_window == "arrival"
    with pytest.raises(ValueError, match="ss_window"):
        StudyOptions(ss_window="tail")
    with pytest.raises(ValueError, match="ss_window"):
        run_metrics(np.zeros((100, 3)), DT, [(0.0, 0.1)], ss_window="tail")
    with pytest.raises(ValueError, match="ss_window"):
        segment_metrics(np.zeros(100), DT, 0.0, 0.1, "reach", "tail")


def test_exponential_decay_window_opens_at_5_percent_or_at_the_steady_level():
    """e = d exp(-t / tau), d = 1 m, tau = 0.5 s on [0, 10) s. ``settle`` opens at the 5 %
    band, tau ln 20 = 1.498 s, and keeps d tau (1/20 - e^-20) of error over 8.502 s;
    ``arrival`` opens where e is within 0.1 mm of its (~0) steady level, tau ln(1e4) =
    4.605 s, and keeps 1e-4 tau over 5.395 s."""
    d, tau = 1.0, 0.5
    e = d * np.exp(-(T + DT) / tau)   # sampled at the end of each step, as the study's
    t_settle, t_arr = tau * math.log(20.0), tau * math.log(d / 1e-4)
    _, ss_s, band = segment_metrics(e, DT, 0.0, 10.0, "reach", "settle")
    _, ss_a, _ = segment_metrics(e, DT, 0.0, 10.0, "reach", "arrival")
    assert band == pytest.approx(0.05 * d, rel=1e-2)
    assert 10.0 - ss_s.size * DT == pytest.approx(t_settle, abs=2e-3)
    assert 10.0 - ss_a.size * DT == pytest.approx(t_arr, abs=2e-3)
    assert ss_s.mean() == pytest.approx(d * tau * 0.05 / (10.0 - t_settle), rel=2e-3)   # 2.94e-3
    assert ss_a.mean() == pytest.approx(1e-4 * tau / (10.0 - t_arr), rel=2e-3)          # 9.27e-6
    m = run_metrics(np.stack([e, 0 * e, 0 * e], axis=1), DT, [(0.0, 10.0)])
    assert m["steady_state_error_m"] == pytest.approx(ss_a.mean() / 3, rel=1e-9)
    assert m["steady_state_error_by_window_m"]["settle"] == pytest.approx(ss_s.mean() / 3, rel=1e-9)
    assert m["per_axis"]["x"]["ss_window_opens_s"]["arrival"][0] == pytest.approx(t_arr, abs=2e-3)
    assert m["per_axis"]["y"]["ss_window_opens_s"]["arrival"] == [pytest.approx(1.0)]  # 1 s minimum
    m = run_metrics(np.stack([e, 0 * e, 0 * e], axis=1), DT, [(0.0, 10.0)], ss_window="settle")
    assert m["steady_state_error_m"] == pytest.approx(ss_s.mean() / 3, rel=1e-9)


def test_arrival_keeps_an_overshoot_after_the_arrival_settle_keeps_the_braking_too():
    """A 1 m ramp that arrives at t = 2 s, then a 20 mm overshoot over [2.5, 3.0) s (inside
    the 50 mm band, so not part of the transient). ``settle``: the last exit from the 5 %
    band is at 1.9 s; the window holds the ramp's last 50 mm (0.5 x 0.1 s x 0.05 m =
    2.5 mm s) and the overshoot (10 mm s) over 8.1 s. ``arrival``: opens at the arrival
    (1.9998 s) and still holds the overshoot: 10 mm s over 8.0 s."""
    e = np.where(T < 2.0, 1.0 - T / 2.0, 0.0)
    e[(T >= 2.5) & (T < 3.0)] = -0.02
    _, ss_s, _ = segment_metrics(e, DT, 0.0, 10.0, "reach", "settle")
    _, ss_a, _ = segment_metrics(e, DT, 0.0, 10.0, "reach", "arrival")
    assert ss_s.mean() == pytest.approx((0.0025 + 0.01) / 8.1, rel=5e-3)   # 1.54e-3
    assert ss_a.mean() == pytest.approx(0.01 / 8.0, rel=5e-3)              # 1.25e-3
    assert ss_a.max() == pytest.approx(0.02)   # the overshoot is counted, not skipped


def test_window_never_opens_before_1_s_nor_before_the_settle_time():
    """Fast transient: both readings open at the 1 s minimum. Steady level never reached
    again after the band exit (a ramp that ends in the tail): ``arrival`` = ``settle``."""
    e = 0.01 * np.exp(-(T + DT) / 0.05)
    for w in SS_WINDOWS:
        _, ss, _ = segment_metrics(e, DT, 0.0, 10.0, "reach", w)
        assert ss.size == 9000
    for w in SS_WINDOWS:   # a later segment: times are relative to its start
        e2 = np.r_[np.zeros(5000), e[:5000]]
        _, ss, _ = segment_metrics(e2, DT, 5.0, 10.0, "reach", w)
        assert ss.size == 4000
    rise = np.where(T < 9.5, 0.0, (T - 9.5))   # leaves the band at 9.5 s, the tail's level is ~0.25
    _, ss_s, _ = segment_metrics(rise, DT, 0.0, 10.0, "reach", "settle")
    _, ss_a, _ = segment_metrics(rise, DT, 0.0, 10.0, "reach", "arrival")
    assert ss_a.size >= ss_s.size - 1


def test_floor_of_the_square_under_each_reading():
    """An ideal point mass braking bang-bang at the tilt limit: 1.57e-3 m under ``settle``
    (the last 0.25 m of braking is in the window), < 1e-6 m under ``arrival`` (it arrives at
    rest, so nothing but the last 0.1 mm is)."""
    from uam_offboard.study.runner import SQUARE_POINTS

    a = 9.81 * math.tan(math.radians(35.0))
    acc = (a, a, 9.81 - 1.0 / 2.8)
    settle = step_floor_m(SQUARE_POINTS, acc, ss_window="settle")["steady_state_error_m"]
    arrival = step_floor_m(SQUARE_POINTS, acc, ss_window="arrival")["steady_state_error_m"]
    assert 1.4e-3 < settle < 1.7e-3
    assert arrival < 1e-6
    assert step_floor_m(SQUARE_POINTS, acc)["steady_state_error_m"] == arrival


def test_underactuated_square_under_each_reading():
    """CNGFTSM, underactuated square (braking at the rule's 3.5 m/s^2): in calm air the
    arrival window holds 5.0e-5 m (the shaped approach arrives without overshoot) where
    settle holds the braking, 3.4e-3 m; with Eq. 39-40 arrival keeps the overshoots the
    disturbance causes, 4.9e-4 m (inside issue 15's 1e-3 m), settle 4.9e-3 m."""
    from uam_offboard.study.runner import Run, run_one, setpoint_changes

    segs = setpoint_changes("square", 30.0)
    calm = run_one(Run("cngftsm", "square", "underactuated", False))
    m = run_metrics(calm.err[:, 0:3], DT, segs)["steady_state_error_by_window_m"]
    assert m["arrival"] < 2e-4 and m["settle"] > 2e-3, m
    dist = run_one(Run("cngftsm", "square", "underactuated", True))
    m = run_metrics(dist.err[:, 0:3], DT, segs)["steady_state_error_by_window_m"]
    assert 2e-4 < m["arrival"] <= 1e-3 and m["settle"] > 3e-3, m


def test_reproduce_ss_window_flag_and_json(tmp_path):
    path = tmp_path / "r.json"
    assert main(["reproduce", "--quick", "--only", "square", "--variant", "full",
                 "--ss-window", "settle", "--json", str(path), "--jobs", "1"]) == 0
    data = json.loads(path.read_text())
    assert data["settings"]["options"]["ss_window"] == "settle"
    for m in data["variants"]["full"]["square"].values():
        by = m["steady_state_error_by_window_m"]
        assert set(by) == set(SS_WINDOWS)
        assert m["steady_state_error_m"] == by["settle"]
        assert m["ss_window"] == "settle"
        assert set(m["per_axis"]["x"]["ss_window_opens_s"]) == set(SS_WINDOWS)
    with pytest.raises(SystemExit) as ex:   # argparse: bad flag value, exit 2
        main(["reproduce", "--quick", "--ss-window", "tail"])
    assert ex.value.code == 2


@pytest.mark.parametrize("conv_s, settle_min, settle_max", [(0.455, 5e-5, 1e-4),    # CNGFTSM
                                                            (1.031, 4e-3, 8e-3)])   # SM
def test_table_4_square_equals_hover_only_under_arrival(conv_s, settle_min, settle_max):
    """The evidence for the default (docs/reproduce.md): a first-order response that reaches
    the 5 % band at Table 3's square time, on Eq. (41)'s steps, over a 1e-6 m steady level
    (Table 4's CNGFTSM hover). Table 4 gives the square the hover's number (CNGFTSM 1e-6
    both; SM 0.023 / 0.024). ``arrival`` adds ~1e-6 m to the level; ``settle`` adds the
    steps' last 5 % of decay: 7e-5 m for CNGFTSM (70x the paper's square), 6e-3 m for SM."""
    from uam_offboard.study.runner import SQUARE_POINTS, setpoint_changes

    n = 30000
    t = (np.arange(n) + 1) * DT
    tau = conv_s / math.log(20.0)
    e = np.full((n, 3), 1e-6)
    for k in range(1, 6):
        d = SQUARE_POINTS[k] - SQUARE_POINTS[k - 1]
        sl = (t > 5.0 * k) & (t <= 5.0 * k + 5.0)
        for i in range(3):
            e[sl, i] += d[i] * np.exp(-(t[sl] - 5.0 * k) / tau)
    m = run_metrics(e, DT, setpoint_changes("square", 30.0))["steady_state_error_by_window_m"]
    assert m["arrival"] - 1e-6 < 4e-6, m
    assert settle_min < m["settle"] - 1e-6 < settle_max, m


def test_report_shows_table_4_under_both_readings():
    from uam_offboard.study.report import _window_table

    per = {c: {"steady_state_error_by_window_m": {"arrival": 1e-3 * (i + 1), "settle": 2e-3 * (i + 1)}}
           for i, c in enumerate(("cngftsm", "ngftsm", "sm", "smpid"))}
    lines = _window_table({"square": per}, "arrival")
    assert "arrival / settle" in lines[0]
    assert lines[4] == ("| square | 1.00e-03 / 2.00e-03 (1.00e-06) | 2.00e-03 / 4.00e-03 (2.00e-03) | "
                        "3.00e-03 / 6.00e-03 (2.40e-02) | 4.00e-03 / 8.00e-03 (1.50e-02) |")
    assert _window_table({"square": {"sm": {}}}, "arrival") == []   # older JSON: no table
