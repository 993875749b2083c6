"""The tracking tick's compiled path (flight/fast.py ``tracking_step``, ``Flight._fast_tick``)
against the Python path it replaces (``Flight._python_tick``: ``state_from_telemetry``,
``TrackRef.at``, ``OffboardControl.step``, ``_error_sample``, the tilt in Python), computed:

- two Flights in lockstep on the same synthetic telemetry (noise, NaN positions, stale arm
  joints, no new sample, a stale state, a saturating thrust, the tilt at its limit, the
  lead on and off, PX4's thrust curve linear and not): every TickOut field, the setpoint,
  r(t), the state and the law's memory bit for bit, tick by tick; and the summary;
- seeded offline flights (app/offline.fly_offline: the real loop against the simulator's
  vehicle) of the shipped missions, clean and lossy, with and without the arm's telemetry,
  the lead off, a nonlinear thrust curve: summaries and traces identical, and the compiled
  path really flew (its ticks counted);
- ``observe``'s in-place conversion against ``frames.ned_to_zup``.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.control.layout import pack_reference
from uam_offboard.flight import Flight
from uam_offboard.flight.core import observe
from uam_offboard.flight.sequencer import Observation, Step, TrackRef
from uam_offboard.frames import ned_to_zup
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.model.propulsion import PropulsionParams

ROOT = Path(__file__).resolve().parents[2]
POLYGON = ROOT / "missions" / "polygon_1m8.yaml"
HOME_NED_M = np.array([0.37, -0.21, 0.013])     # not zero: the home terms count


def _bits(x):
    return np.asarray(x, dtype=np.float64).view(np.int64)


def _tracking_flight(m, *, fast: bool, lead, thr_mdl_fac: float) -> Flight:
    f = Flight(m, UamParams.paper(), period_s=0.004, t0_s=0.0, attitude_lead_s=lead)
    f.fast_tick = fast
    f.preflight_done(0.0, TelemetrySnapshot(pos_ned_m=HOME_NED_M.copy(),
                                            vel_ned_m_s=np.zeros(3)),
                     hover_thrust_norm=0.5, thr_mdl_fac=thr_mdl_fac)
    mach = f.machine
    mach.step_, mach.streaming, mach.engaged, mach.adapt = Step.TRACKING, True, True, True
    mach._armed_seen = mach._expect_armed = True
    mach._allowed = frozenset({"OFFBOARD"})
    mach.t_track_s, mach.reference = 0.0, TrackRef(m, 0.0)
    return f


def _snapshots(m, n: int, seed: int):
    """A tracking flight's telemetry, perturbed: yields (t, snapshot) (one object reused,
    as the link's cache does)."""
    rng = np.random.default_rng(seed)
    s = TelemetrySnapshot()
    s.armed, s.flight_mode = True, "OFFBOARD"
    s.attitude_seq = 1
    for i in range(n):
        t = 0.004 * (i + 1)
        r = m.reference(t)
        p = r.pos_m + rng.normal(0.0, 0.02, 3)
        s.pos_ned_m[:] = ned_to_zup(p) + HOME_NED_M
        s.vel_ned_m_s[:] = ned_to_zup(r.vel_m_s + rng.normal(0.0, 0.05, 3))
        q = np.array([1.0, *rng.normal(0.0, 0.02, 3)])
        s.q_ned[:] = q / np.linalg.norm(q)
        s.omega_frd_rad_s[:] = rng.normal(0.0, 0.1, 3)
        s.arm_rad[:] = r.arm_rad + rng.normal(0.0, 0.01, 2)
        s.arm_rate_rad_s[:] = rng.normal(0.0, 0.05, 2)
        age = float(rng.uniform(0.0, 0.06))
        s.age_posvel_s = s.age_attitude_s = s.age_rates_s = age
        s.age_any_s = 0.002
        s.age_arm_s = 0.01 if i % 7 else 0.9            # every 7th: the arm joints stale
        if i % 50 == 13:
            s.pos_ned_m[1] = math.nan                   # a broken sample: control invalid
        if i % 60 == 29:
            s.vel_ned_m_s[:] = (0.0, 0.0, 30.0)         # falling fast: thrust saturates
        if i % 60 == 41:
            s.vel_ned_m_s[:] = (25.0, -25.0, 0.0)       # a tilt at the controller's limit
        if i == n - 1:
            s.age_posvel_s = s.age_attitude_s = 0.5     # a stale state (the Python path;
            #                                             the safety rule ends the flight)
        if i % 5 != 3:
            s.posvel_seq += 1                           # ... and ticks without a sample
        s.t_s, s.posvel_rx_s = t, t - age
        yield t, s


def _assert_same_tick(a: Flight, b: Flight, oa, ob, ctx) -> None:
    assert oa.valid == ob.valid and oa.send == ob.send and oa.flags == ob.flags, ctx
    assert [x.kind for x in oa.actions] == [x.kind for x in ob.actions], ctx
    assert (oa.pos_error_m is None) == (ob.pos_error_m is None), ctx
    if oa.pos_error_m is not None:
        assert np.array_equal(_bits(oa.pos_error_m), _bits(ob.pos_error_m)), ctx
    assert (oa.arm_rad is None) == (ob.arm_rad is None), ctx
    if oa.arm_rad is not None:
        assert np.array_equal(_bits(oa.arm_rad), _bits(ob.arm_rad)), ctx
    assert (oa.ref is None) == (ob.ref is None), ctx
    if oa.ref is not None:
        assert np.array_equal(_bits(pack_reference(oa.ref)), _bits(pack_reference(ob.ref))), ctx
    sa, sb = oa.setpoint, ob.setpoint
    assert (sa is None) == (sb is None), ctx
    if sa is not None:
        assert (sa.valid, sa.reason) == (sb.valid, sb.reason), ctx
        fa = [sa.roll_deg, sa.pitch_deg, sa.yaw_deg, sa.thrust_norm, sa.tilt_deg,
              *sa.euler_ned_rad, *sa.q_ned]
        fb = [sb.roll_deg, sb.pitch_deg, sb.yaw_deg, sb.thrust_norm, sb.tilt_deg,
              *sb.euler_ned_rad, *sb.q_ned]
        assert np.array_equal(_bits(fa), _bits(fb)), (ctx, np.array(fa) - np.array(fb))
    for name in ("pos_m", "vel_m_s", "euler_rad", "omega_b_rad_s", "arm_rad",
                 "arm_rate_rad_s"):
        assert np.array_equal(_bits(getattr(a.state, name)), _bits(getattr(b.state, name))), \
            (ctx, name)
    la, lb = a.control.controller, b.control.controller
    for name in ("W_pos", "W_att", "state", "out"):
        assert np.array_equal(_bits(getattr(la, name)), _bits(getattr(lb, name))), (ctx, name)
    assert (a.control.output_ready, a.control._valid, a.control._reason) == (
        b.control.output_ready, b.control._valid, b.control._reason), ctx


@pytest.mark.parametrize("lead, thr_mdl_fac", [(None, 0.0), (0.0, 0.0), (0.15, 0.4)])
def test_the_compiled_tick_is_the_python_tick_bit_for_bit(lead, thr_mdl_fac):
    m = load_mission(POLYGON)
    fast = _tracking_flight(m, fast=True, lead=lead, thr_mdl_fac=thr_mdl_fac)
    slow = _tracking_flight(m, fast=False, lead=lead, thr_mdl_fac=thr_mdl_fac)
    n = 1500
    invalid = samples = saturated = 0
    reasons = set()
    for i, (t, s) in enumerate(_snapshots(m, n, seed=7)):
        ob = slow.tick(t, s)
        ob_copy = pickle.loads(pickle.dumps(ob))        # the fast flight's tick reuses nothing
        oa = fast.tick(t, s)                            # of the slow one's, but be sure
        _, qx, qy, _ = s.q_ned.tolist()                 # the safety rule's measured tilt
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))
        if i < n - 1:
            assert _bits([fast._fast_tilt]) == _bits([tilt]), (i, fast._fast_tilt - tilt)
        _assert_same_tick(fast, slow, oa, ob_copy, (i, t))
        invalid += not oa.valid
        samples += oa.pos_error_m is not None
        reasons.add(oa.setpoint.reason)
        saturated += oa.setpoint.thrust_norm in (m.safety.thrust_min_norm,
                                                 m.safety.thrust_max_norm)
        if i < n - 1:
            assert fast.machine.step_ is Step.TRACKING, fast.machine.failsafes
    assert fast.machine.failsafes[0]["kind"] == "stale_telemetry"
    assert fast.fast_ticks == n - 1 and slow.fast_ticks == 0
    assert invalid > 0 and 0.5 * n < samples < n        # refusals, ticks without a sample
    assert {"", "non-finite state, reference or dt"} <= reasons and saturated > 0
    sa = fast.summary(loop={}, extra={})
    sb = slow.summary(loop={}, extra={})
    assert pickle.dumps(sa) == pickle.dumps(sb)


def _fly_both(path, monkeypatch, **opts):
    counted = []
    real = Flight._fast_tick

    def counting(self, *a):
        ok = real(self, *a)
        counted.append(ok)
        return ok

    monkeypatch.setattr(Flight, "_fast_tick", counting)
    m = load_mission(path)
    prop = opts.pop("propulsion", None)
    docs = {}
    for fast in (False, True):
        monkeypatch.setattr(Flight, "fast_tick", fast)
        counted.clear()
        docs[fast] = fly_offline(m, propulsion=prop,
                                 options=OfflineOptions(keep_trace=True, **opts))
        if fast:
            assert sum(counted) > 1000, "the compiled path did not fly"
        else:
            assert not counted
    return docs[False], docs[True]


@pytest.mark.parametrize("mission, opts", [
    ("polygon_1m8.yaml", {}),
    ("polygon_1m8.yaml", {"attitude_lead_s": 0.0, "arm_telemetry": False,
                          "telemetry_loss_frac": 0.1, "telemetry_jitter_s": 0.003,
                          "setpoint_loss_frac": 0.05, "land": False}),
    ("spiral.yaml", {"land": False, "rate_hz": 250.0,
                     "propulsion": PropulsionParams(thr_mdl_fac=0.3)}),
    ("square.yaml", {"land": False, "telemetry_delay_s": 0.005}),
])
def test_seeded_offline_flights_are_identical_on_both_paths(mission, opts, monkeypatch):
    a, b = _fly_both(ROOT / "missions" / mission, monkeypatch, **opts)
    assert a["completed"] or not opts.get("land", True)
    assert pickle.dumps(a) == pickle.dumps(b)


def test_observe_in_place_is_ned_to_zup():
    s = TelemetrySnapshot()
    home = np.array([0.5, -0.25, -0.0])
    o = Observation()
    pa, va = o.pos_m, o.vel_m_s
    for p, v in [((1.0, 2.0, -3.0), (0.1, -0.2, 0.3)), ((0.5, -0.25, 0.0), (-0.0, 0.0, -0.0)),
                 ((math.nan, 1.0, math.inf), (math.nan, -math.inf, 1e-300))]:
        s.pos_ned_m[:], s.vel_ned_m_s[:] = p, v
        observe(s, home, 1.0, (), o)
        assert o.pos_m is pa and o.vel_m_s is va              # in place
        assert np.array_equal(_bits(o.pos_m), _bits(ned_to_zup(s.pos_ned_m - home)))
        assert np.array_equal(_bits(o.vel_m_s), _bits(ned_to_zup(s.vel_ned_m_s)))
        assert _bits([o.height_m]) == _bits([ned_to_zup(s.pos_ned_m - home)[2]])
    s.pos_ned_m, s.vel_ned_m_s = [1.0, 2.0, 3.0], [0.0, 1.0, 2.0]   # lists: the numpy way
    fresh = observe(s, home, 1.0)
    assert np.array_equal(fresh.pos_m, ned_to_zup(np.array([1.0, 2.0, 3.0]) - home))
    assert np.array_equal(fresh.vel_m_s, [0.0, -1.0, -2.0])


def test_the_controller_arrays_are_views_of_its_buffer_and_a_copy_is_not():
    import copy

    from uam_offboard.control import UamController
    c = UamController()
    assert c.buffer_ok()
    c.W_pos[1, 2] = 0.5                      # written through the view, seen in the buffer
    assert 0.5 in c.buf
    d = copy.deepcopy(c)
    assert not d.buffer_ok()                 # separate arrays: the compiled path must not run


def test_a_controller_whose_buffer_is_broken_flies_the_python_path():
    import copy
    m = load_mission(POLYGON)
    a = _tracking_flight(m, fast=True, lead=None, thr_mdl_fac=0.0)
    b = _tracking_flight(m, fast=False, lead=None, thr_mdl_fac=0.0)
    a.control.controller = copy.deepcopy(a.control.controller)
    for i, (t, s) in enumerate(_snapshots(m, 200, seed=3)):
        _assert_same_tick(a, b, a.tick(t, s), pickle.loads(pickle.dumps(b.tick(t, s))), i)
    assert a.fast_ticks == 0


def test_inputs_numba_does_not_take_fall_back_to_the_python_path_once_for_good():
    m = load_mission(POLYGON)
    a = _tracking_flight(m, fast=True, lead=None, thr_mdl_fac=0.0)
    b = _tracking_flight(m, fast=False, lead=None, thr_mdl_fac=0.0)
    for i, (t, s) in enumerate(_snapshots(m, 120, seed=5)):
        if i == 60:
            s.arm_rad = [0.01, -0.02]            # a list where an array was
        oa = a.tick(t, s)
        _assert_same_tick(a, b, oa, pickle.loads(pickle.dumps(b.tick(t, s))), i)
    assert a.fast_ticks == 60 and a._fast_refused


def _arg_types(args) -> tuple:
    from numba import typeof
    return tuple(typeof(a) for a in args)


def test_the_warm_up_compiles_what_the_first_tracking_tick_calls(monkeypatch):
    """``Flight.preflight_done`` (``Flight.warm_up``) calls the compiled tracking tick with the
    argument types the flight's own ticks then pass - on a cold numba cache the compile
    happens there, before arming, not at the first tracking tick (where it stalled the loop
    past the watchdog) - and the warm-up changes nothing of the flight (the offline flight's
    summary is the same with and without it)."""
    import uam_offboard.flight.core as core

    calls = []
    real = core.tracking_step

    def recording(*args):
        calls.append(_arg_types(args))
        return real(*args)

    monkeypatch.setattr(core, "tracking_step", recording)
    m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
    with_warm = fly_offline(m, options=OfflineOptions(land=False))
    assert len(calls) > 1000
    warm, flown = calls[0], set(calls[1:])
    assert flown == {warm}
    n_flown = len(calls) - 1
    monkeypatch.setattr(Flight, "warm_up", lambda self, snap: False)
    calls.clear()
    without = fly_offline(m, options=OfflineOptions(land=False))
    assert set(calls) == {warm} and len(calls) == n_flown
    assert pickle.dumps(with_warm) == pickle.dumps(without)
