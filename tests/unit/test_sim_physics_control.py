"""The sim's PX4-like control laws and ground model in isolation: closed forms and signs
(z-up kernels, as the vehicle uses them), plus the saturations seen from the vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.model import UamParams
from uam_offboard.rotations import euler_zyx_to_quat, quat_to_R
from uam_offboard.sim.attitude_control import (
    AttitudeControlParams,
    attitude_rate_setpoint,
    rate_control,
)
from uam_offboard.sim.position_control import PositionControlParams, position_control
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle, WindParams

P = UamParams.paper()
G = 9.81
ATT = AttitudeControlParams()
POS = PositionControlParams()
NO_DRAG = WindParams(cd_area_xy_m2=0.0, cd_area_z_m2=0.0, rotor_drag_s_m=0.0)


def rate_sp(q, qd, ff=math.nan, gains=ATT):
    out = np.empty(3)
    attitude_rate_setpoint(np.asarray(q, float), np.asarray(qd, float), ff, gains.vector(), out)
    return out


def test_attitude_law_roll_error_closed_form():
    # qe = rotation of 0.1 rad about x: rate = 2 sin(0.05) * MC_ROLL_P
    r = rate_sp([1, 0, 0, 0], euler_zyx_to_quat(0.1, 0.0, 0.0))
    np.testing.assert_allclose(r, [2 * math.sin(0.05) * 6.5, 0.0, 0.0], atol=1e-12)


def test_attitude_law_yaw_error_is_weighted_then_gain_compensated():
    # pure yaw error 0.2 rad: the yaw part of the setpoint is scaled by MC_YAW_WEIGHT (0.4)
    # and the yaw gain divided by it: rate_z = 2 sin(0.4 * 0.1) * 2.8 / 0.4
    r = rate_sp([1, 0, 0, 0], euler_zyx_to_quat(0.0, 0.0, 0.2))
    np.testing.assert_allclose(r, [0.0, 0.0, 2 * math.sin(0.04) * 2.8 / 0.4], atol=1e-12)


def test_attitude_law_limits_rates_and_adds_yaw_feed_forward():
    r = rate_sp([1, 0, 0, 0], euler_zyx_to_quat(1.5, 0.0, 0.0))
    assert r[0] == pytest.approx(ATT.rate_max_rad_s[0])
    r = rate_sp([1, 0, 0, 0], [1, 0, 0, 0], ff=0.5)
    np.testing.assert_allclose(r, [0.0, 0.0, 0.5], atol=1e-12)


def test_rate_control_first_output_is_inertia_times_p_and_saturates():
    st = np.zeros(12)
    tau = np.empty(3)
    inertia = np.array(P.body_inertia_kg_m2)
    rate_control(np.array([1.0, 0.0, 0.0]), np.zeros(3), st, ATT.vector(), inertia,
                 np.full(3, 100.0), 1e-3, False, tau)
    np.testing.assert_allclose(tau, [inertia[0] * ATT.rate_p[0], 0.0, 0.0], atol=1e-12)
    assert st[0] == pytest.approx(ATT.rate_i[0] * 1e-3 * (1 - (1.0 / math.radians(400)) ** 2))
    # gyroscopic term: spinning about z with a roll rate -> omega x I omega on y
    st = np.zeros(12)
    om = np.array([0.5, 0.0, 2.0])
    st[3:6] = om  # no derivative kick
    rate_control(om, om, st, ATT.vector(), inertia, np.full(3, 100.0), 1e-3, False, tau)
    Iw = inertia * om
    np.testing.assert_allclose(tau, np.cross(om, Iw), atol=1e-12)
    # saturation and landed reset
    st = np.zeros(12)
    rate_control(np.array([0.0, 0.0, 3.0]), np.zeros(3), st, ATT.vector(), inertia,
                 np.array([1.0, 1.0, 2.0]), 1e-3, True, tau)
    assert tau[2] == 2.0 and st[11] == 1.0 and st[2] == 0.0


def pos_ctrl(pos_sp, vel=(0.0, 0.0, 0.0), vel_ff=(math.nan,) * 3, yaw=0.0, tilt_deg=45.0,
             lim=(5.0, 3.0, 1.5), rel_max=1.0):
    st = np.zeros(9)
    st[6:9] = vel
    q = np.empty(4)
    vsp = np.empty(3)
    rel = position_control(np.zeros(3), np.asarray(vel, float), np.asarray(pos_sp, float),
                           np.asarray(vel_ff, float), yaw, np.asarray(lim, float), st,
                           POS.vector(), 0.5, 0.12, rel_max, math.radians(tilt_deg), G, 0.01,
                           q, vsp)
    return rel, q, vsp, st


def test_position_control_hover_is_level_at_hover_thrust():
    rel, q, vsp, _ = pos_ctrl([0.0, 0.0, 0.0], yaw=0.3)
    assert rel == pytest.approx(0.5)
    np.testing.assert_allclose(q, euler_zyx_to_quat(0.0, 0.0, 0.3), atol=1e-12)
    np.testing.assert_allclose(vsp, 0.0)


def test_position_error_north_tilts_the_thrust_north_closed_form():
    rel, q, vsp, st = pos_ctrl([1.0, 0.0, 0.0])  # z-up world: 1 m north
    a = 0.95 * 1.8  # MPC_XY_P * MPC_XY_VEL_P_ACC
    bz = quat_to_R(q)[:, 2]
    np.testing.assert_allclose(bz, np.array([a, 0.0, G]) / math.hypot(a, G), atol=1e-12)
    assert rel == pytest.approx(0.5 / (G / math.hypot(a, G)))
    assert st[0] > 0.0  # integrating towards north


def test_position_control_speed_and_tilt_limits():
    _, _, vsp, _ = pos_ctrl([100.0, 100.0, -100.0], lim=(5.0, 3.0, 1.5))
    assert math.hypot(vsp[0], vsp[1]) == pytest.approx(5.0) and vsp[2] == pytest.approx(-1.5)
    _, q, _, _ = pos_ctrl([0.0, 0.0, 0.0], vel=(-30.0, 0.0, 0.0), tilt_deg=20.0)
    tilt = math.degrees(math.acos(quat_to_R(q)[2, 2]))
    assert tilt == pytest.approx(20.0)
    rel, _, _, _ = pos_ctrl([0.0, 0.0, 50.0], vel=(0.0, 0.0, -10.0), rel_max=0.8)
    assert rel == pytest.approx(0.8)  # vertical priority: collective at the thrust limit


def test_vehicle_tilt_and_thrust_stay_within_limits_on_a_long_dash():
    prop = PropulsionParams(max_tilt_deg=20.0, max_thrust_norm=0.8)
    v = SimVehicle(P, prop)
    v.reset(pos_ned_m=(0.0, 0.0, -5.0))
    v.command_position([60.0, 0.0, -15.0], max_speed_m_s=12.0)
    tilt_max = tilt_sp_max = u_max = 0.0
    while v.t_s < 8.0:
        v.step(10)
        r, p_, _ = v.euler_ned_rad
        tilt_max = max(tilt_max, math.degrees(math.acos(math.cos(r) * math.cos(p_))))
        tilt_sp_max = max(tilt_sp_max, math.degrees(math.acos(
            min(1.0, quat_to_R(v.q_setpoint_ned)[2, 2]))))
        u_max = max(u_max, v.thrust_setpoint_norm)
    # the setpoint is tilt-limited; as in PX4, only vertical saturation with the horizontal
    # margin (MPC_THR_XY_MARG 0.3 of 0.8) may tilt it further: atan(0.3 / sqrt(0.8^2 - 0.3^2))
    margin_tilt = math.degrees(math.atan2(0.3, math.sqrt(0.8 ** 2 - 0.3 ** 2)))
    assert 20.0 - 1e-6 <= tilt_sp_max <= margin_tilt + 1e-6
    assert tilt_max < margin_tilt + 1.5                     # attitude overshoot stays small
    assert u_max <= 0.8 + 1e-12
    assert v.pos_ned_m[0] > 20.0


def test_on_the_ground_light_vehicle_slides_with_kinetic_friction():
    """N = m g - T - 5 N (Eq. 39 pushes up); the 5 N + 5 N horizontal push beats mu_s N: the
    vehicle slides with a = (|F_h| - mu_k N) / m, exactly, without leaving the ground."""
    prop = PropulsionParams()
    v = SimVehicle(P, prop, disturbance="paper", wind=NO_DRAG)
    u = 0.4
    v.command_attitude([1.0, 0.0, 0.0, 0.0], u)
    v.step(200)  # motor lag settles (0.2 s = 6.7 time constants)
    p0, v0, t0 = v.pos_ned_m, v.vel_ned_m_s, v.t_s
    v.step(1000)
    T = v.truth.thrust_n
    N = P.total_mass_kg * G - T - 5.0
    assert N > 0.0 and v.on_ground and v.pos_ned_m[2] == 0.0
    a = (math.hypot(5.0, 5.0) - 0.6 * N) / P.total_mass_kg
    dv = v.vel_ned_m_s - v0
    np.testing.assert_allclose(dv[0:2], a * (v.t_s - t0) * np.array([1, -1]) / math.sqrt(2),
                               rtol=2e-3)
    assert v.pos_ned_m[0] > p0[0] and v.pos_ned_m[1] < p0[1]  # z-up (+x,+y) = NED (+N, -E)
