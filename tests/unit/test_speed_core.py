"""Issue 13 item 5 (CPU per campaign run): every faster path flies the same numbers as the
path it replaced, to the last bit.

The replaced paths are still in the code (the MAVLink message, two physics calls, the numpy
state conversion, the full reference, the Python quaternion) or rebuilt here from the
public read-outs, so each pin is a computed comparison of old against new, not a stored
number: a seeded polygon flight (wind schedule, indoor_mocap estimate, lossy link) flown
both ways gives equal error traces and summaries."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.control import VehicleState
from uam_offboard.control.fused import euler_zyx_to_quat_into, state_from_ned_into
from uam_offboard.flight import setpoint as setpoint_mod
from uam_offboard.flight.sequencer import TrackRef
from uam_offboard.flight.setpoint import _state_from_ned, state_from_telemetry
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.rotations import euler_zyx_to_quat
from uam_offboard.sim.commander import Commander
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import (
    R_ARM,
    R_ARM_RATE,
    R_LANDED,
    R_OM,
    R_POS,
    R_Q,
    R_VEL,
    READOUT_LEN,
    SimVehicle,
)
from uam_offboard.sim.wind import WindSchedule

ROOT = Path(__file__).resolve().parents[2]
POLYGON = ROOT / "missions" / "polygon_1m8.yaml"


def _same(a, b) -> bool:
    """Equal to the last bit, NaN where NaN, signs of zero included."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return (a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b))
            and np.array_equal(np.signbit(a), np.signbit(b))
            and np.array_equal(np.nan_to_num(a), np.nan_to_num(b)))


def _readouts(v: SimVehicle) -> np.ndarray:
    """The read-out layout built from the vehicle's public properties."""
    r = np.empty(READOUT_LEN)
    r[R_POS:R_POS + 3] = v.pos_ned_m
    r[R_VEL:R_VEL + 3] = v.vel_ned_m_s
    r[R_Q:R_Q + 4] = v.q_ned
    r[R_OM:R_OM + 3] = v.omega_frd_rad_s
    r[R_ARM:R_ARM + 2] = v.arm_rad
    r[R_ARM_RATE:R_ARM_RATE + 2] = v.arm_rate_rad_s
    r[R_LANDED] = 1.0 if v.landed else 0.0
    return r


def _vehicle(**kw) -> SimVehicle:
    v = SimVehicle(UamParams.paper(), PropulsionParams(), sensors="indoor_mocap", seed=7,
                   **kw)
    v.reset((0.0, 0.0, -1.0), yaw_rad=0.4)
    v.command_position(np.array([0.4, -0.3, -1.4]))
    return v


# ----------------------------------------------------------------------- the physics call
@pytest.mark.parametrize("n, after", [(10, 8), (10, 0), (10, 10), (2500, 1700), (7, 1)])
def test_one_call_with_a_sample_equals_two_calls_and_the_readouts(n, after):
    sched = WindSchedule.parse("0:0,0.5:1,1.2:2+turb", "start")
    a, b = _vehicle(wind_schedule=sched), _vehicle(wind_schedule=sched)
    for _ in range(3):
        a.step(after)
        want = _readouts(a)
        a.step(n - after)
        got = np.full(READOUT_LEN, np.nan)
        b.step(n, sample_after=after, sample=got)
        assert _same(got, want)
        assert _same(a._x, b._x) and _same(a._es, b._es) and a.wind_gear == b.wind_gear


@pytest.mark.parametrize("after", [1, 3, 7, 9])
def test_the_lift_off_origin_of_a_schedule_is_the_one_of_two_calls(after):
    """Lift-off is seen at the end of a chunk: a sample inside a tick ends one there too,
    so a takeoff-origin schedule starts where the loop's two calls started it."""
    sched = WindSchedule.parse("0:0,0.05:2+turb", "takeoff")
    vs = []
    for _ in range(2):
        v = SimVehicle(UamParams.paper(), PropulsionParams(), sensors="indoor_mocap", seed=2,
                       wind_schedule=sched)
        v.reset((0.0, 0.0, 0.0))
        v.command_position(np.array([0.0, 0.0, -1.0]))
        vs.append(v)
    a, b = vs
    got = np.empty(READOUT_LEN)
    for _ in range(300):
        a.step(after)
        want = _readouts(a)
        a.step(10 - after)
        b.step(10, sample_after=after, sample=got)
        assert _same(got, want) and a.wind_schedule_t0_s == b.wind_schedule_t0_s
    assert a.wind_schedule_t0_s is not None and a.wind_gear == b.wind_gear == 2
    assert _same(a._x, b._x)


def test_the_sample_is_checked():
    v = _vehicle()
    with pytest.raises(ValueError, match="sample_after"):
        v.step(5, sample_after=6, sample=np.zeros(READOUT_LEN))
    with pytest.raises(ValueError, match="float64 array"):
        v.step(5, sample_after=2, sample=np.zeros(3))


def test_a_gear_set_by_hand_is_overridden_by_the_schedule_at_the_next_step_as_before():
    v = _vehicle(wind_schedule=WindSchedule.parse("0:1,5:2", "start"))
    v.step(20)
    assert v.wind_gear == 1
    v.set_wind_gear(0)
    v.step(1)             # the cached "nothing changes before 5 s" must not hide this
    assert v.wind_gear == 1


# ----------------------------------------------------------------------- the state
def _snap(rng, *, zeros=False) -> TelemetrySnapshot:
    s = TelemetrySnapshot()
    s.pos_ned_m[:] = rng.normal(0, 2, 3)
    s.vel_ned_m_s[:] = rng.normal(0, 1, 3)
    q = rng.normal(0, 1, 4)
    s.q_ned[:] = q / np.linalg.norm(q)
    s.omega_frd_rad_s[:] = rng.normal(0, 1, 3)
    if zeros:     # signs of zero must come out as the numpy sign changes make them
        s.vel_ned_m_s[:] = (0.0, -0.0, 0.0)
        s.omega_frd_rad_s[:] = (-0.0, 0.0, -0.0)
        s.q_ned[:] = (1.0, 0.0, -0.0, 0.0)
    s.arm_rad[:] = rng.normal(0, 0.5, 2)
    s.arm_rate_rad_s[:] = rng.normal(0, 0.5, 2)
    s.t_s = 3.0
    s.age_arm_s = 0.01
    return s


@pytest.mark.parametrize("age", [0.0, 0.002, 0.01, 0.2, math.inf])
def test_state_from_telemetry_equals_the_numpy_conversion(age):
    rng = np.random.default_rng(11)
    home = np.array([0.3, -0.2, -0.05])
    for i in range(200):
        s = _snap(rng, zeros=i % 7 == 0)
        s.age_posvel_s = age
        new, old = VehicleState(), VehicleState()
        state_from_telemetry(s, home, new)
        predict_s = min(age, setpoint_mod.MAX_PREDICT_S) if 0.0 < age < math.inf else 0.0
        _state_from_ned(s, home, predict_s, old)
        for f in ("pos_m", "vel_m_s", "euler_rad", "omega_b_rad_s"):
            assert _same(getattr(new, f), getattr(old, f)), f


def test_the_compiled_state_path_itself_is_taken_and_equals_numpy():
    """state_from_ned_into called directly, not through state_from_telemetry (which falls
    back to the numpy path on False or an exception, so a broken fast path would only cost
    speed there): True and the numpy numbers for right sizes, with and without the
    prediction; False and nothing written for any wrong size."""
    rng = np.random.default_rng(12)
    home = np.array([0.3, -0.2, -0.05])
    for i in range(100):
        s = _snap(rng, zeros=i % 7 == 0)
        predict_s = (0.0, 0.004, 0.02)[i % 3]
        st, ref = VehicleState(), VehicleState()
        for f in ("pos_m", "vel_m_s", "euler_rad", "omega_b_rad_s"):
            setattr(st, f, np.full(3, np.nan))
        assert state_from_ned_into(s.pos_ned_m, s.vel_ned_m_s, s.q_ned, s.omega_frd_rad_s,
                                   home, predict_s, st.pos_m, st.vel_m_s, st.euler_rad,
                                   st.omega_b_rad_s) is True
        _state_from_ned(s, home, predict_s, ref)
        for f in ("pos_m", "vel_m_s", "euler_rad", "omega_b_rad_s"):
            assert _same(getattr(st, f), getattr(ref, f)), (f, i)
    sizes = [3, 3, 4, 3, 3, 3, 3, 3, 3]
    for bad, delta in itertools.product(range(len(sizes)), (1, -1)):
        ins = [np.ones(n + (delta if k == bad else 0)) for k, n in enumerate(sizes)]
        outs = ins[5:]
        before = [o.copy() for o in outs]
        assert state_from_ned_into(*ins[:5], 0.01, *outs) is False, bad
        assert all(_same(o, b) for o, b in zip(outs, before, strict=True)), bad


def test_state_from_telemetry_takes_lists_and_odd_states():
    s = TelemetrySnapshot()
    s.pos_ned_m, s.vel_ned_m_s = [1, 2, -3], [0.5, 0.0, 0.0]     # lists of ints
    s.q_ned, s.omega_frd_rad_s = [1.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0]
    s.age_posvel_s, s.age_arm_s = 0.01, math.inf
    st = VehicleState(pos_m=[0.0, 0.0, 0.0])      # not an array: replaced, not written into
    state_from_telemetry(s, np.zeros(3), st, [0.1, 0.2])
    assert _same(st.pos_m, [1.005, -2.0, 3.0]) and _same(st.vel_m_s, [0.5, -0.0, -0.0])
    assert _same(st.omega_b_rad_s, [0.0, -0.1, -0.0]) and _same(st.arm_rad, [0.1, 0.2])


def test_the_compiled_quaternion_equals_rotations():
    rng = np.random.default_rng(5)
    q = np.empty(4)
    for roll, pitch, yaw in rng.uniform(-3.2, 3.2, (2000, 3)):
        euler_zyx_to_quat_into(roll, pitch, yaw, q)
        assert _same(q, euler_zyx_to_quat(roll, pitch, yaw))


def test_track_ref_position_equals_the_reference_position():
    m = load_mission(POLYGON)
    src = TrackRef(m, 12.5)
    ts = np.concatenate([np.linspace(12.0, 12.5 + m.duration_s + 1.0, 3001),
                         12.5 + np.asarray(m.path.starts), [12.5 + m.duration_s]])
    for t in ts:
        assert _same(src.pos_at(float(t)), src.at(float(t)).pos_m), t
    assert _same(src.pos_at(math.nan), src.at(math.nan).pos_m)


def test_the_norm_shortcut_is_numpys_norm():
    """command_attitude and attitude_target take sqrt(q.dot(q)) for np.linalg.norm(q): the
    same BLAS dot (whatever kernel it picks on this machine) and an IEEE square root."""
    rng = np.random.default_rng(9)
    qs = list(rng.standard_normal((20000, 4)) * rng.uniform(0.01, 5.0, (20000, 1)))
    qs += [np.array(v) for v in ([0.0] * 4, [np.nan, 0.0, 0.0, 1.0], [np.inf, 0.0, 0.0, 0.0],
                                 [1e-200, 0.0, 0.0, 0.0], [1e150, 1.0, 0.0, 0.0])]
    for q in qs:
        assert _same(math.sqrt(float(q.dot(q))), np.linalg.norm(q))


# ----------------------------------------------------------------------- the commander
@pytest.mark.parametrize("mask, q, thrust", [
    (7, [0.0, 0.0, 0.0, 0.0], 0.5),            # invalid quaternion
    (7, [1.0, 0.0, 0.0, 0.0], math.nan),       # thrust not finite
    (7 | 64, [1.0, 0.0, 0.0, 0.0], 0.5),       # throttle ignored: no offboard signal
    (7 | 128, [1.0, 0.0, 0.0, 0.0], 0.5),      # attitude ignored, no rates: dropped
    (7, [0.9, 0.1, -0.2, 0.3], 1.7),           # accepted, thrust clipped
])
def test_the_commander_takes_setpoint_fields_by_the_message_rules(mask, q, thrust):
    from uam_offboard.app.offline import mavlink
    outs = []
    for as_fields in (False, True):
        v = _vehicle()
        c = Commander(v)
        if as_fields:
            got = c.handle_attitude_target(mask, q, 0.0, 0.0, 0.0, thrust, 1.0)
        else:
            got = c.handle_message(mavlink.MAVLink_set_attitude_target_message(
                1000, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust), 1.0)
        outs.append(([o.msg.text for o in got], c.setpoints_refused, c._sp))
    assert outs[0] == outs[1]


# ----------------------------------------------------------------------- a whole flight
def _old_paths(monkeypatch):
    """Put back the paths the speed work replaced (the numbers are what must not move)."""
    step = SimVehicle.step

    def two_calls(self, n=1, *, sample_after=-1, sample=None):
        if sample is None:
            return step(self, n)
        step(self, sample_after)
        sample[:] = _readouts(self)
        step(self, n - sample_after)

    apply = SimVehicle._apply_schedule

    def uncached(self):
        self._sched_applied = None
        apply(self)

    def quat_py(roll, pitch, yaw, q):
        q[:] = euler_zyx_to_quat(roll, pitch, yaw)

    monkeypatch.setattr(SimVehicle, "step", two_calls)
    monkeypatch.setattr(SimVehicle, "_apply_schedule", uncached)
    monkeypatch.setattr(setpoint_mod, "state_from_ned_into", lambda *a: False)
    monkeypatch.setattr(setpoint_mod, "euler_zyx_to_quat_into", quat_py)
    monkeypatch.setattr(TrackRef, "pos_at", lambda self, t, state=None: self.at(t).pos_m)


@pytest.mark.parametrize("lossy", [False, True])
def test_a_seeded_polygon_flight_is_the_same_to_the_last_bit_on_the_replaced_paths(
        monkeypatch, lossy):
    m = load_mission(POLYGON)
    link = dict(setpoint_jitter_s=0.003, setpoint_loss_frac=0.01, telemetry_jitter_s=0.002,
                telemetry_loss_frac=0.02) if lossy else {}
    opts = OfflineOptions(keep_trace=True, land=False, seed=3, **link)
    new = fly_offline(m, options=opts)
    with monkeypatch.context() as mp:
        _old_paths(mp)
        old = fly_offline(m, options=dataclasses.replace(opts, setpoint_messages=True))
    assert new["completed"] and old["completed"]
    for k in ("mean_abs_error_m", "max_abs_error_m", "rms_error_m", "convergence_time_s",
              "tracking_samples", "phases", "offline"):
        assert new[k] == old[k], k
    for k in ("t_s", "e_m", "f_hat_m_s2", "tilt_deg", "tilt_sp_deg"):
        assert _same(new["trace"][k], old["trace"][k]), k
    assert new["trace"]["phase"] == old["trace"]["phase"]
