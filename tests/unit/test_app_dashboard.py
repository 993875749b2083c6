"""The dashboard says when the pilot took over and when the log is incomplete."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from uam_offboard.app.dashboard import Dashboard


def render(view_changes) -> str:
    d = Dashboard(enabled=True, console=Console(file=io.StringIO(), force_terminal=True,
                                                width=120))
    for k, v in view_changes.items():
        setattr(d.view, k, v)
    return d._render().plain


def test_a_takeover_is_shown_first_and_the_app_says_it_sends_nothing():
    text = render({"takeover": "pilot took over: mode POSCTL"})
    first = text.splitlines()[0]
    assert "PILOT" in first and "mode POSCTL" in first and "sends nothing" in first


def test_a_log_fault_is_shown():
    assert "incomplete: disk full" in render({"log_fault": "disk full"})


def test_a_normal_view_has_neither():
    text = render({})
    assert "PILOT" not in text and "incomplete" not in text


def test_the_views_loop_figures_are_the_last_two_seconds_of_the_rings_wrapped_or_not():
    """update_view reads the last 2 s of the ticker's rings by slices (no index array) and
    its p99 by one partition: the numbers np.mean / np.percentile give over those ticks."""
    import math
    from types import SimpleNamespace as NS

    import numpy as np

    from uam_offboard.app.dashboard import DashboardView
    from uam_offboard.app.tick_io import update_view
    from uam_offboard.app.ticker import TickStats

    rng = np.random.default_rng(2)
    st = TickStats(0.004, capacity=1000)
    st.lateness_s[:] = rng.exponential(2e-4, 1000)
    st.period_meas_s[:] = 0.004 + rng.normal(0, 1e-4, 1000)
    snap = NS(flight_mode="OFFBOARD", armed=True, landed_state="IN_AIR",
              pos_ned_m=np.zeros(3))
    out = NS(pos_error_m=None, setpoint=None)
    for ticks in (700, 1000, 1300, 2999):        # inside the ring, full, wrapped twice
        st.ticks = ticks
        v = DashboardView()
        update_view(v, snap=snap, out=out, eul_ned=(0.0, 0.0, 0.0), home_ned_m=np.zeros(3),
                    stats=st, rate_hz=250.0, phase_name="TRACKING", mission=None,
                    track_t_s=math.nan)
        idx = np.arange(ticks - 500, ticks) % 1000
        assert v.p99_jitter_ms == pytest.approx(np.percentile(st.lateness_s[idx], 99) * 1e3,
                                                rel=1e-12)
        assert v.rate_hz == pytest.approx(1.0 / st.period_meas_s[idx].mean(), rel=1e-12)
