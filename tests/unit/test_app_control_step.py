"""The app's control step: telemetry (NED/FRD) -> z-up state -> law -> PX4 setpoint (NED).

Signs are checked against closed forms: a vehicle south of its reference must pitch nose-down
(NED pitch < 0) to accelerate north; east of it, roll left (NED roll < 0) to go west; at rest
on the reference it hovers level at PX4's hover thrust.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.flight.setpoint import (
    ARM_STALE_S,
    MAX_PREDICT_S,
    OffboardControl,
    state_from_telemetry,
)
from uam_offboard.model.params import UamParams
from uam_offboard.rotations import euler_zyx_to_quat


def snap(pos_ned=(0.0, 0.0, -2.0), vel_ned=(0.0, 0.0, 0.0), euler_ned=(0.0, 0.0, 0.0),
         omega_frd=(0.0, 0.0, 0.0), arm=(0.0, 0.0), age_pv=0.0, age_arm=0.0):
    return SimpleNamespace(
        t_s=10.0, pos_ned_m=np.array(pos_ned, float), vel_ned_m_s=np.array(vel_ned, float),
        q_ned=euler_zyx_to_quat(*euler_ned), omega_frd_rad_s=np.array(omega_frd, float),
        arm_rad=np.array(arm, float), arm_rate_rad_s=np.zeros(2), age_posvel_s=age_pv,
        age_arm_s=age_arm)


def test_state_is_home_relative_z_up_with_frd_rates_to_flu():
    st = VehicleState()
    home = np.array([1.0, 1.0, 0.5])
    used = state_from_telemetry(snap(pos_ned=(3.0, -2.0, -1.5), vel_ned=(0.1, 0.2, -0.3),
                                     euler_ned=(0.1, 0.2, 0.3), omega_frd=(0.4, 0.5, 0.6)),
                                home, st)
    assert used
    assert st.pos_m == pytest.approx([2.0, 3.0, 2.0])        # x north, y west, z up
    assert st.vel_m_s == pytest.approx([0.1, -0.2, 0.3])
    assert st.euler_rad == pytest.approx([0.1, -0.2, -0.3])  # roll, -pitch, -yaw
    assert st.omega_b_rad_s == pytest.approx([0.4, -0.5, -0.6])


def test_position_is_predicted_by_the_sample_age_with_a_cap():
    st = VehicleState()
    state_from_telemetry(snap(pos_ned=(0, 0, -2), vel_ned=(1.0, 0, 0), age_pv=0.02),
                         np.zeros(3), st)
    assert st.pos_m[0] == pytest.approx(0.02)
    state_from_telemetry(snap(pos_ned=(0, 0, -2), vel_ned=(1.0, 0, 0), age_pv=1.0),
                         np.zeros(3), st)
    assert st.pos_m[0] == pytest.approx(MAX_PREDICT_S)
    state_from_telemetry(snap(vel_ned=(1.0, 0, 0), age_pv=0.02), np.zeros(3), st,
                         predict=False)
    assert st.pos_m[0] == 0.0


def test_stale_arm_telemetry_falls_back_to_the_commanded_joints():
    st = VehicleState()
    used = state_from_telemetry(snap(arm=(0.3, 0.4), age_arm=ARM_STALE_S + 0.1), np.zeros(3),
                                st, (1.0, -1.0), (0.5, 0.0))
    assert not used
    assert st.arm_rad == pytest.approx([1.0, -1.0]) and st.arm_rate_rad_s == pytest.approx(
        [0.5, 0.0])
    assert state_from_telemetry(snap(arm=(0.3, 0.4)), np.zeros(3), st, (1.0, -1.0))
    assert st.arm_rad == pytest.approx([0.3, 0.4])


def control(hover=0.45, fac=0.3, tmin=0.1, tmax=0.9, tilt=25.0, name="ngftsm"):
    params = UamParams.paper()
    tm = ThrustModel(hover, fac, params.total_mass_kg)
    cfg = default_config(name, "underactuated")
    from dataclasses import replace

    cfg = replace(cfg, max_tilt_deg=tilt, thrust_min_n=tm.thrust_n(tmin),
                  thrust_max_n=tm.thrust_n(tmax))
    return OffboardControl(UamController(cfg, params, attitude_loop=False), tm,
                           thrust_min_norm=tmin, thrust_max_norm=tmax, max_tilt_deg=tilt)


def step(ctl, st, ref):
    return ctl.step(0.0, st, ref, 0.01, adapt=False, state_age_s=0.0, max_state_age_s=0.3)


def at(pos_zup):
    return VehicleState(pos_m=np.array(pos_zup, float))


def test_at_rest_on_the_reference_it_hovers_level_at_the_hover_thrust():
    ctl = control(hover=0.45, fac=0.3)
    sp = step(ctl, at([0, 0, 2]), Reference(pos_m=np.array([0.0, 0.0, 2.0])))
    assert sp.valid
    assert sp.thrust_norm == pytest.approx(0.45, abs=1e-6)
    assert (sp.roll_deg, sp.pitch_deg) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert sp.tilt_deg == pytest.approx(0.0, abs=1e-9)
    assert sp.q_ned == pytest.approx([1, 0, 0, 0], abs=1e-9)


def test_reference_north_means_nose_down_and_west_means_roll_left():
    ctl = control()
    north = step(ctl, at([0, 0, 2]), Reference(pos_m=np.array([0.3, 0.0, 2.0])))
    assert north.pitch_deg < -1.0 and abs(north.roll_deg) < 1e-6
    ctl = control()
    west = step(ctl, at([0, 0, 2]), Reference(pos_m=np.array([0.0, 0.3, 2.0])))
    assert west.roll_deg < -1.0 and abs(west.pitch_deg) < 1e-6
    # the quaternion sent is the one of those Euler angles (NED), thrust above hover
    q = euler_zyx_to_quat(*np.radians([west.roll_deg, west.pitch_deg, west.yaw_deg]))
    assert west.q_ned == pytest.approx(q, abs=1e-9)


def test_yaw_reference_is_sent_in_ned_degrees():
    ctl = control()
    sp = step(ctl, at([0, 0, 2]), Reference(pos_m=np.array([0.0, 0.0, 2.0]), yaw_rad=0.5))
    assert sp.yaw_deg == pytest.approx(-math.degrees(0.5))   # z-up yaw to the west = NED -


def test_thrust_and_tilt_stay_within_the_mission_limits():
    ctl = control(tmin=0.2, tmax=0.6, tilt=10.0)
    up = step(ctl, at([0, 0, 0]), Reference(pos_m=np.array([0.0, 0.0, 50.0])))
    assert up.valid and up.thrust_norm == pytest.approx(0.6)
    ctl = control(tmin=0.2, tmax=0.6, tilt=10.0)
    down = step(ctl, at([0, 0, 50]), Reference(pos_m=np.array([0.0, 0.0, 0.0])))
    assert down.valid and down.thrust_norm == pytest.approx(0.2)
    ctl = control(tmin=0.2, tmax=0.9, tilt=10.0)
    side = step(ctl, at([0, 0, 2]), Reference(pos_m=np.array([40.0, 0.0, 2.0])))
    assert side.valid and side.tilt_deg == pytest.approx(10.0, abs=0.01)


def test_nan_or_stale_state_gives_an_invalid_setpoint_with_a_reason():
    ctl = control()
    sp = step(ctl, at([math.nan, 0, 2]), Reference(pos_m=np.array([0.0, 0.0, 2.0])))
    assert not sp.valid and "non-finite" in sp.reason
    sp = ctl.step(0.0, at([0, 0, 2]), Reference(pos_m=np.array([0.0, 0.0, 2.0])), 0.01,
                  adapt=False, state_age_s=0.5, max_state_age_s=0.3)
    assert not sp.valid and "stale" in sp.reason


def test_thrust_limits_are_checked():
    ctl = control()
    with pytest.raises(ValueError, match="thrust limits 0.9..0.2"):
        OffboardControl(ctl.controller, ctl.thrust_model, thrust_min_norm=0.9,
                        thrust_max_norm=0.2, max_tilt_deg=25.0)
