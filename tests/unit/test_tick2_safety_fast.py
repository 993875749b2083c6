"""The tracking tick's safety and setpoint checks computed in the compiled call (issues 13 +
14, branch tick2): ``flight/fast.py`` ``_safety_verdict`` / ``RES.safe``, ``RES.low``,
``RES.sp_ok``, decided by ``SafetyMonitor.check_fast`` and ``OffboardControl.fused_done``.

- Given random and boundary inputs (the geofence's edge to the last bit, NaN, the speed
  and tilt limits, the ages at their limits), when one monitor decides by ``check`` and
  another by ``check_fast`` on the kernel's verdict, then every trip and every persistence
  timer is the same, tick by tick.
- Given a tracking flight that breaks each rule in turn (geofence as a cylinder and as a
  box, too low, too fast, too tilted, sends failing, the link lost), when it is flown on
  the compiled path and on the Python path in lockstep, then every tick is the same to the
  last bit and the same rule ends both flights.
- Given a clean tracking flight, then the compiled path decides every tick without the
  full rules (``SafetyMonitor.check`` and ``OffboardControl._validate`` are not called).
"""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from test_core_fast_tick import HOME_NED_M, POLYGON, _assert_same_tick, _bits, _tracking_flight

from uam_offboard.flight.fast import RES, RES_SIZE, _safety_verdict
from uam_offboard.flight.safety import SafetyMonitor
from uam_offboard.flight.setpoint import OffboardControl
from uam_offboard.frames import ned_to_zup
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.mission import load_mission
from uam_offboard.mission.schema import Geofence

_TIMERS = ("_invalid_since", "_fast_since", "_tilted_since", "_send_failing_since")


def _mission(**safety):
    m = load_mission(POLYGON)
    if safety:
        m = dataclasses.replace(m, safety=dataclasses.replace(m.safety, **safety))
    return m


def _verdict(mon: SafetyMonitor, pos, vel, tilt):
    res = np.zeros(RES_SIZE)
    _safety_verdict(mon.fast_params(), np.asarray(pos, float), np.asarray(vel, float),
                    float(tilt), res)
    return res[RES.safe], res[RES.low]


def _trip(tr):
    return None if tr is None else (tr.kind, tr.message, int(tr.flag), tr.t_s)


@pytest.mark.parametrize("fence", [
    Geofence(radius_m=2.0, max_altitude_m=3.0),
    Geofence(shape="box", min_m=(-1.5, -1.0, -0.5), max_m=(2.0, 1.25, 3.0)),
])
def test_check_fast_decides_as_check_on_random_and_boundary_inputs(fence):
    m = _mission(geofence=fence, max_speed_m_s=1.5, max_tilt_deg=30.0)
    s = m.safety
    full, fast = SafetyMonitor(s), SafetyMonitor(s)
    rng = np.random.default_rng(3)
    r = 2.0
    edge = [
        (r, 0.0, 1.0), (0.0, -r, 3.0), (r / math.sqrt(2.0), r / math.sqrt(2.0), 1.0),
        (np.nextafter(r, 3.0), 0.0, 1.0), (1.2, 1.6, 1.0), (1.2, np.nextafter(1.6, 2), 1.0),
        (2.0, 1.25, 3.0), (-1.5, -1.0, -0.5), (np.nextafter(2.0, 3.0), 0.0, 1.0),
        (0.0, 0.0, np.nextafter(3.0, 4.0)), (0.0, 0.0, s.min_altitude_m - 0.3),
        (0.0, 0.0, np.nextafter(s.min_altitude_m - 0.3, -1.0)), (math.nan, 0.0, 1.0),
        (0.0, math.inf, 1.0), (1e200, 1e200, 1.0),
    ]
    plain = trips = 0
    for k in range(6000):
        t = 0.004 * k
        pos = edge[k % len(edge)] if k % 3 == 0 else tuple(rng.uniform(-2.5, 2.5, 2)) + (
            float(rng.uniform(-0.5, 3.5)),)
        speed = rng.choice([0.0, 1.0, s.max_speed_m_s, np.nextafter(s.max_speed_m_s, 9),
                            2.5, math.nan])
        vel = np.array([speed, 0.0, 0.0]) if k % 2 else rng.normal(0.0, 1.0, 3)
        tilt = rng.choice([0.0, 10.0, s.max_tilt_deg + 15.0,
                           np.nextafter(s.max_tilt_deg + 15.0, 99), 60.0, math.nan])
        age_any = rng.choice([0.002, s.link_lost_s, np.nextafter(s.link_lost_s, 9)],
                             p=[0.98, 0.01, 0.01])
        age_state = rng.choice([0.002, s.stale_telemetry_s,
                                np.nextafter(s.stale_telemetry_s, 9)], p=[0.98, 0.01, 0.01])
        valid = bool(rng.random() > 0.05)
        send_failed = bool(rng.random() < 0.05)
        tracking = bool(rng.random() > 0.2)
        pos = np.asarray(pos, float)
        safe, low = _verdict(fast, pos, vel, tilt)
        a = full.check(t, age_any_s=age_any, state_age_s=age_state, pos_m=pos, vel_m_s=vel,
                       tilt_deg=tilt, control_valid=valid, tracking=tracking,
                       send_failed=send_failed)
        b = fast.check_fast(t, age_any, age_state, valid, tracking, send_failed, safe, low,
                            pos, vel, tilt)
        assert _trip(a) == _trip(b), (k, pos, vel, tilt)
        assert _bits([getattr(full, n) for n in _TIMERS]).tolist() == \
            _bits([getattr(fast, n) for n in _TIMERS]).tolist(), k
        plain += bool(safe)
        trips += a is not None
    assert plain > 300 and trips > 300 and plain + trips < 6000   # both ways exercised


def test_the_verdict_is_safe_only_when_the_python_rules_pass():
    s = _mission(geofence=Geofence(radius_m=2.0, max_altitude_m=3.0)).safety
    mon = SafetyMonitor(s)
    # exactly on the boundary the rule passes, but the verdict leaves it to the rule
    assert s.geofence.contains((2.0, 0.0, 1.0)) and _verdict(mon, (2.0, 0, 1), (0, 0, 0), 0)[0] == 0
    assert _verdict(mon, (1.9, 0.0, 1.0), (0, 0, 0), 0.0) == (1.0, 0.0)
    assert _verdict(mon, (0.0, 0.0, 3.0), (0, 0, 0), 0.0) == (1.0, 0.0)    # ceiling: in
    assert _verdict(mon, (0.0, 0.0, 1.0), (s.max_speed_m_s, 0, 0), 0.0)[0] == 1.0
    assert _verdict(mon, (0.0, 0.0, 1.0), (s.max_speed_m_s * 1.01, 0, 0), 0.0)[0] == 0.0
    assert _verdict(mon, (0.0, 0.0, 1.0), (0, 0, 0), s.max_tilt_deg + 15.0)[0] == 1.0
    assert _verdict(mon, (0.0, 0.0, 1.0), (0, 0, 0), s.max_tilt_deg + 15.1)[0] == 0.0
    assert _verdict(mon, (0.0, 0.0, 1.0), (math.nan, 0, 0), math.nan)[0] == 1.0  # not over
    assert _verdict(mon, (0.0, 0.0, s.min_altitude_m - 0.31), (0, 0, 0), 0.0) == (1.0, 1.0)
    assert _verdict(mon, (math.nan, 0.0, 1.0), (0, 0, 0), 0.0)[0] == 0.0


def _clean_snapshots(m, n: int, perturb=None):
    rng = np.random.default_rng(11)
    s = TelemetrySnapshot()
    s.armed, s.flight_mode = True, "OFFBOARD"
    s.attitude_seq = 1
    for i in range(n):
        t = 0.004 * (i + 1)
        r = m.reference(t)
        s.pos_ned_m[:] = ned_to_zup(r.pos_m + rng.normal(0.0, 0.003, 3)) + HOME_NED_M
        s.vel_ned_m_s[:] = ned_to_zup(r.vel_m_s + rng.normal(0.0, 0.01, 3))
        q = np.array([1.0, *rng.normal(0.0, 0.01, 3)])
        s.q_ned[:] = q / np.linalg.norm(q)
        s.omega_frd_rad_s[:] = rng.normal(0.0, 0.05, 3)
        s.arm_rad[:] = r.arm_rad
        s.arm_rate_rad_s[:] = 0.0
        s.age_posvel_s = s.age_attitude_s = s.age_rates_s = 0.003
        s.age_any_s, s.age_arm_s = 0.002, 0.01
        if i % 4 != 1:
            s.posvel_seq += 1
        s.t_s, s.posvel_rx_s = t, t - 0.003
        if perturb is not None:
            perturb(i, s)
        yield t, s


def _drift(i, s):          # drifting north, 4 mm a tick from tick 100 on
    if i >= 100:
        s.pos_ned_m[0] += 0.004 * (i - 100)


def _sink(i, s):           # sinking below the tracking minimum from tick 100 on
    if i >= 100:
        s.pos_ned_m[2] += 0.01 * (i - 100)


def _fast(i, s):           # too fast for 0.3 s from tick 200 on
    if 200 <= i < 275:
        s.vel_ned_m_s[:] = (3.0, 0.0, 0.0)


def _spike(i, s):          # too fast for a moment only (no trip: the timer restarts)
    if i % 40 < 30 and i >= 100:
        s.vel_ned_m_s[:] = (0.0, 3.0, 0.0)


def _tilted(i, s):         # tilted 60 deg from tick 150 on
    if i >= 150:
        a = math.radians(60.0) / 2.0
        s.q_ned[:] = (math.cos(a), math.sin(a), 0.0, 0.0)


def _silent(i, s):         # the link lost from tick 150 on (the state fresh: the fast path)
    if i >= 150:
        s.age_any_s = 1.0 + 0.004 * (i - 150)


@pytest.mark.parametrize("safety, perturb, send_fail, kind", [
    ({"geofence": Geofence(radius_m=1.2, max_altitude_m=20.0)}, _drift, False, "geofence"),
    ({"geofence": Geofence(shape="box", min_m=(-5.0, -5.0, -1.0), max_m=(1.0, 5.0, 9.0))},
     _drift, False, "geofence"),
    ({"geofence": Geofence(radius_m=20.0, max_altitude_m=20.0), "min_altitude_m": 1.0},
     _sink, False, "geofence"),
    ({"max_speed_m_s": 2.0}, _fast, False, "speed"),
    ({"max_speed_m_s": 2.0}, _spike, False, None),
    ({"max_tilt_deg": 35.0}, _tilted, False, "tilt"),
    ({}, None, True, "setpoint_send_failed"),
    ({}, _silent, False, "link_lost"),
])
def test_each_rule_ends_both_paths_on_the_same_tick(safety, perturb, send_fail, kind):
    m = _mission(**safety)
    fast = _tracking_flight(m, fast=True, lead=0.15, thr_mdl_fac=0.4)
    slow = _tracking_flight(m, fast=False, lead=0.15, thr_mdl_fac=0.4)
    n = 600
    tripped_at = None
    for i, (t, s) in enumerate(_clean_snapshots(m, n, perturb)):
        if send_fail and i >= 120:
            fast.send_result(False)
            slow.send_result(False)
        ob = pickle.loads(pickle.dumps(slow.tick(t, s)))
        oa = fast.tick(t, s)
        _assert_same_tick(fast, slow, oa, ob, (i, t))
        assert fast.machine.failsafes == slow.machine.failsafes, i
        if tripped_at is None and fast.machine.failsafes:
            tripped_at = i
    assert fast.fast_ticks > 100 and slow.fast_ticks == 0
    if kind is None:
        assert not fast.machine.failsafes
    else:
        assert fast.machine.failsafes[0]["kind"] == kind, fast.machine.failsafes
        assert 100 < tripped_at < n
    assert pickle.dumps(fast.summary(loop={}, extra={})) == \
        pickle.dumps(slow.summary(loop={}, extra={}))


def test_a_clean_tracking_tick_needs_neither_the_full_rules_nor_the_validation(monkeypatch):
    m = _mission()
    f = _tracking_flight(m, fast=True, lead=0.15, thr_mdl_fac=0.4)
    calls = {"check": 0, "_validate": 0, "check_fast": 0}

    def counting(cls, name):
        orig = getattr(cls, name)

        def wrapper(self, *a, **k):
            calls[name] += 1
            return orig(self, *a, **k)
        monkeypatch.setattr(cls, name, wrapper)

    counting(SafetyMonitor, "check")
    counting(SafetyMonitor, "check_fast")
    counting(OffboardControl, "_validate")
    n = 400
    for t, s in _clean_snapshots(m, n):
        out = f.tick(t, s)
        assert out.valid and out.send and out.setpoint.reason == ""
    assert f.fast_ticks == n and not f.machine.failsafes
    assert calls == {"check": 0, "_validate": 0, "check_fast": n}


def test_error_series_grows_and_survives_a_pickle_as_one_array():
    from uam_offboard.flight.summary import ErrorSeries
    es = ErrorSeries(capacity=2)
    for k in range(5):
        es.add(0.1 * k, k, -k, 2.0 * k)
    es2 = pickle.loads(pickle.dumps(es))
    es2.add(0.5, 5, -5, 10.0)
    assert es2.n == 6 and es.n == 5
    assert es2.e.tolist() == [[k, -k, 2.0 * k] for k in range(6)]
    assert es2.t.tolist() == [0.1 * k for k in range(5)] + [0.5]
