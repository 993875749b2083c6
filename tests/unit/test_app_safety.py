"""The app's safety rules: each trips with its own kind and flag, in order of precedence,
only after its persistence time, and not on a healthy tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.flight.safety import (
    GEOFENCE_LOW_MARGIN_M,
    SPEED_PERSIST_S,
    TILT_EXCESS_DEG,
    TILT_PERSIST_S,
    SafetyMonitor,
)
from uam_offboard.mission.schema import Geofence, SafetySpec
from uam_offboard.records import Flag

SPEC = SafetySpec(geofence=Geofence(radius_m=5.0, max_altitude_m=4.0), min_altitude_m=0.5,
                  max_speed_m_s=1.0, max_tilt_deg=25.0, stale_telemetry_s=0.3,
                  link_lost_s=1.0)
OK = dict(age_any_s=0.01, state_age_s=0.01, pos_m=np.array([0.0, 0.0, 2.0]),
          vel_m_s=np.zeros(3), tilt_deg=3.0, control_valid=True, tracking=True)


def check(mon, t=0.0, **changes):
    return mon.check(t, **{**OK, **changes})


def test_healthy_tick_passes():
    assert check(SafetyMonitor(SPEC)) is None


@pytest.mark.parametrize("changes, kind, flag", [
    (dict(age_any_s=1.2, state_age_s=1.2), "link_lost", Flag.LINK_LOST),
    (dict(state_age_s=0.31), "stale_telemetry", Flag.TELEMETRY_STALE),
    (dict(pos_m=np.array([4.0, 3.5, 2.0])), "geofence", Flag.GEOFENCE),
    (dict(pos_m=np.array([0.0, 0.0, 4.1])), "geofence", Flag.GEOFENCE),
    (dict(pos_m=np.array([0.0, 0.0, 0.5 - GEOFENCE_LOW_MARGIN_M - 0.01])), "geofence",
     Flag.GEOFENCE),
])
def test_immediate_rules(changes, kind, flag):
    trip = check(SafetyMonitor(SPEC), t=5.0, **changes)
    assert trip.kind == kind and trip.flag == flag and trip.t_s == 5.0
    assert trip.message


def test_link_lost_takes_precedence_over_stale_and_geofence():
    trip = check(SafetyMonitor(SPEC), age_any_s=2.0, state_age_s=2.0,
                 pos_m=np.array([9.0, 0.0, 2.0]))
    assert trip.kind == "link_lost"
    assert "2.00 s" in trip.message and "> 1 s" in trip.message


def test_low_height_counts_only_while_tracking():
    low = np.array([0.0, 0.0, 0.1])
    assert check(SafetyMonitor(SPEC), pos_m=low, tracking=False) is None
    assert check(SafetyMonitor(SPEC), pos_m=low, tracking=True).kind == "geofence"


@pytest.mark.parametrize("changes, kind, persist", [
    (dict(vel_m_s=np.array([0.0, 1.1, 0.0])), "speed", SPEED_PERSIST_S),
    (dict(tilt_deg=25.0 + TILT_EXCESS_DEG + 1.0), "tilt", TILT_PERSIST_S),
    (dict(control_valid=False), "control_invalid", SPEC.stale_telemetry_s),
])
def test_persistent_rules_need_their_time(changes, kind, persist):
    mon = SafetyMonitor(SPEC)
    assert check(mon, t=10.0, **changes) is None
    assert check(mon, t=10.0 + 0.9 * persist, **changes) is None
    trip = check(mon, t=10.0 + persist + 1e-6, **changes)
    assert trip is not None and trip.kind == kind


def test_persistence_restarts_after_a_good_tick():
    mon = SafetyMonitor(SPEC)
    fast = dict(vel_m_s=np.array([1.5, 0.0, 0.0]))
    check(mon, t=0.0, **fast)
    assert check(mon, t=0.15) is None
    assert check(mon, t=0.16, **fast) is None
    assert check(mon, t=0.16 + SPEED_PERSIST_S * 0.9, **fast) is None


def test_nan_position_is_left_to_the_staleness_and_validity_rules():
    assert check(SafetyMonitor(SPEC), pos_m=np.array([math.nan, 0.0, 2.0])) is None


def test_failing_sends_trip_after_the_stale_telemetry_limit_like_stale_telemetry():
    mon = SafetyMonitor(SPEC)
    for k in range(30):                          # 0 .. 0.29 s of failing sends: not yet
        assert check(mon, t=1.0 + 0.01 * k, send_failed=True) is None
    assert check(mon, t=1.0 + 0.295, send_failed=True) is None
    trip = check(mon, t=1.0 + 0.305, send_failed=True)
    assert trip.kind == "setpoint_send_failed" and trip.flag == Flag.SEND_FAILED
    assert "0.30" in trip.message or "0.31" in trip.message


def test_one_good_send_restarts_the_failing_sends_clock():
    mon = SafetyMonitor(SPEC)
    check(mon, t=0.0, send_failed=True)
    check(mon, t=0.25, send_failed=True)
    assert check(mon, t=0.26) is None             # a send went through
    assert check(mon, t=0.5, send_failed=True) is None
    assert check(mon, t=0.7, send_failed=True) is None
    assert check(mon, t=0.81, send_failed=True).kind == "setpoint_send_failed"
