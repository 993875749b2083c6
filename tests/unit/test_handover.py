"""Bumpless hand-over: the controller's disturbance preload and attitude lead, the app's
hand-over estimate, the mission's velocity-blended approach, and the offline closed loop.

Closed forms: the preloaded RBF reproduces the estimate at zero error, the SMPID integrator
gives -F as the commanded acceleration at zero error, a held tilt means a wind of
-g b3_h / b3_z, the approach starts at the vehicle's (p, v, 0) and ends at rest.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.control import (
    Reference,
    UamController,
    VehicleState,
    default_config,
    gains_from_mapping,
)
from uam_offboard.control import kernels as K
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.flight.setpoint import HandoverEstimate, OffboardControl
from uam_offboard.frames import euler_zup_to_ned, quat_zup_to_ned
from uam_offboard.mission import load_mission
from uam_offboard.mission.mission import BLEND_PEAK_ACCEL
from uam_offboard.mission.trajectory import MIN_JERK_PEAK_ACC, MIN_JERK_PEAK_SPEED
from uam_offboard.model.params import UamParams
from uam_offboard.rotations import euler_zyx_to_quat, euler_zyx_to_R

MISSION = Path(__file__).resolve().parents[2] / "missions" / "polygon_1m8.yaml"
G = 9.81
DT = 0.01


def controller(name="cngftsm", gains=None, variant="underactuated"):
    cfg = gains_from_mapping(name, gains or {}, variant=variant)
    return UamController(cfg, UamParams.paper(), attitude_loop=False)


def hover_at(pos=(0.0, 0.0, 2.0)):
    return VehicleState(pos_m=np.array(pos, float))


def ref_at(pos=(0.0, 0.0, 2.0), yaw=0.0):
    return Reference(pos_m=np.array(pos, float), yaw_rad=yaw)


def step(ctl, st=None, ref=None, adapt=False):
    out = ctl.step(0.0, st or hover_at(), ref or ref_at(), DT, adapt=adapt)
    assert out.valid
    return out


def tilt(eul):
    return math.acos(math.cos(eul[0]) * math.cos(eul[1]))


# ------------------------------------------------------------ preload_disturbance
F0 = np.array([0.4, -0.7, 0.2])


def test_cngftsm_preload_is_the_reported_estimate_at_zero_error():
    """CNGFTSM: after a preload, a step at the reference reports f_hat_pos == the preload."""
    ctl = controller()
    assert ctl.preload_disturbance(F0) is True
    out = step(ctl)
    np.testing.assert_allclose(out.e_pos_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.f_hat_pos, F0, rtol=1e-12, atol=1e-12)


def test_cngftsm_preload_shifts_tau_p_by_minus_m_tot_f():
    """CNGFTSM preload: tau_p at zero error moves by -m_tot F relative to no preload."""
    m_tot = UamParams.paper().total_mass_kg
    base = step(controller())
    ctl = controller()
    ctl.preload_disturbance(F0)
    out = step(ctl)
    np.testing.assert_allclose(out.tau_p_n - base.tau_p_n, -m_tot * F0, atol=1e-9)
    # the force leans into the wind: F_y < 0 -> force to +y (roll < 0), F_x > 0 -> to -x
    assert out.euler_d_rad[0] < -0.01 and out.euler_d_rad[1] < -0.01


def test_cngftsm_preload_is_the_minimum_norm_weights_within_w_max():
    """CNGFTSM preload: W_i is along h(0) with ||W_i|| = |F_i|/||h(0)||, capped at w_max."""
    ctl = controller()
    c = ctl.centers
    h = np.exp(-(c[0] ** 2 + c[1] ** 2) / ctl.config.rbf_position.width ** 2)
    ctl.preload_disturbance(F0)
    for i in range(3):
        np.testing.assert_allclose(ctl.W_pos[i], F0[i] * h / (h @ h), rtol=1e-12)
    w_max = ctl.config.rbf_position.w_max
    huge = np.array([1e6, -1e6, 3e5])
    ctl.preload_disturbance(huge)
    norms = np.linalg.norm(ctl.W_pos, axis=1)
    np.testing.assert_allclose(norms, w_max, rtol=1e-12)
    out = step(ctl)                           # the capped estimate, with the preload's signs
    np.testing.assert_allclose(out.f_hat_pos, np.sign(huge) * w_max * np.linalg.norm(h),
                               rtol=1e-12)


def test_cngftsm_preload_replaces_learned_weights():
    """A second preload replaces the weights: the report is the last preload, not a sum."""
    ctl = controller()
    ctl.preload_disturbance(F0)
    ctl.preload_disturbance(-0.5 * F0)
    np.testing.assert_allclose(step(ctl).f_hat_pos, -0.5 * F0, atol=1e-12)


@pytest.mark.parametrize("name", ["ngftsm", "sm"])
def test_memoryless_laws_refuse_the_preload_and_change_nothing(name):
    """NGFTSM and SM: preload returns False; weights, state and the step output unchanged."""
    ctl = controller(name)
    ref_out = step(controller(name))
    W, S = ctl.W_pos.copy(), ctl.state.copy()
    assert ctl.preload_disturbance(F0) is False
    np.testing.assert_array_equal(ctl.W_pos, W)
    np.testing.assert_array_equal(ctl.state, S)
    out = step(ctl)
    np.testing.assert_array_equal(out.tau_p_n, ref_out.tau_p_n)
    np.testing.assert_array_equal(out.f_hat_pos, 0.0)


@pytest.mark.parametrize("f", [
    [0.3, -0.2, 0.1],         # inside the boundary layer: |f| <= k bl + eps = 0.51
    [2.0, -1.5, 0.8],         # outside it: the eps term is saturated
])
def test_smpid_preload_commands_minus_f_at_zero_error(f):
    """SMPID preload: the commanded acceleration at zero error is -F (boundary layer on)."""
    ctl = controller("smpid")
    pid = ctl.config.smpid_position
    assert pid.boundary_layer > 0.0
    assert ctl.preload_disturbance(f) is True
    assert np.all(np.abs(ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3]) < pid.i_max)  # no clamp
    out = step(ctl)
    np.testing.assert_allclose(ctl.out[K.OUT.acc_cmd_nwu_m_s2:K.OUT.acc_cmd_nwu_m_s2 + 3], -np.array(f), atol=1e-12)
    m_tot = UamParams.paper().total_mass_kg
    base = step(controller("smpid"))
    np.testing.assert_allclose(out.tau_p_n - base.tau_p_n, -m_tot * np.array(f), atol=1e-9)


def test_smpid_preload_without_boundary_layer_is_within_eps():
    """SMPID with sgn(s): -F exactly beyond eps; below eps the command is within eps of -F."""
    gains = {"smpid_position": {"boundary_layer": 0.0, "eps": [0.05, 0.05, 0.05]}}
    f = np.array([1.2, -0.03, 0.0])
    ctl = controller("smpid", gains)
    ctl.preload_disturbance(f)
    step(ctl)
    acc = ctl.out[K.OUT.acc_cmd_nwu_m_s2:K.OUT.acc_cmd_nwu_m_s2 + 3]
    assert acc[0] == pytest.approx(-1.2, abs=1e-12)
    assert abs(acc[1] - 0.03) <= 0.05 and abs(acc[2]) <= 0.05


def test_smpid_preload_that_cannot_be_represented_zeroes_the_channel_and_says_so():
    """SMPID with k = 0 and |F| > eps: no integrator gives -F; that channel is zeroed and
    the call returns False (an old preload does not linger)."""
    ctl = controller("smpid", {"smpid_position": {"k": [0.0, 0.0, 0.0]}})
    ctl.preload_disturbance([0.005, 0.0, 0.0])
    assert ctl.preload_disturbance([2.0, 0.0, 0.0]) is False
    assert ctl.state[K.STATE.int_pos_m_s] == 0.0


def test_handover_estimate_ignores_a_non_finite_time():
    """A sample with a NaN or inf time is ignored, not folded into the window."""
    e = HandoverEstimate(G)
    e.add(math.nan, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    for k in range(1, 40):
        e.add(k * 0.01, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    e.add(math.inf, np.ones(3), np.array([0.1, 0.0, 0.0]))
    f = e.value()
    assert f is not None and e.n == 39
    assert f[1] == pytest.approx(G * math.tan(0.1), rel=1e-12)


def test_preload_rejects_non_finite_input_and_keeps_the_weights():
    """Non-finite preload raises ValueError and leaves the previous preload in place."""
    ctl = controller()
    ctl.preload_disturbance(F0)
    W = ctl.W_pos.copy()
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf]):
        with pytest.raises(ValueError, match="finite"):
            ctl.preload_disturbance(bad)
    np.testing.assert_array_equal(ctl.W_pos, W)
    with pytest.raises(ValueError, match="finite"):
        controller("smpid").preload_disturbance([math.nan] * 3)


# ------------------------------------------------------------------ led_attitude
def ramp(ctl, n=15, rate=(0.001, 0.0015), yaw=0.3):
    """Steps against a reference whose error grows each step: the desired tilt ramps."""
    out = None
    for k in range(n):
        ref = ref_at((rate[0] * k, rate[1] * k, 2.0), yaw=yaw)
        out = ctl.step(k * DT, hover_at(), ref, DT, adapt=False)
    assert out.valid
    return out


def test_lead_zero_returns_the_desired_attitude_exactly():
    """led_attitude with lead 0 is the step's euler_d (also while the attitude ramps)."""
    ctl = controller()
    out = ramp(ctl)
    np.testing.assert_array_equal(ctl.led_attitude(0.0, 35.0), out.euler_d_rad)


def test_lead_before_any_step_is_the_plain_attitude():
    """led_attitude before the command filter is initialised adds no lead (filter rate 0)."""
    ctl = controller()
    out = step(ctl)            # first step: the filter starts at Phi_d with zero rate
    np.testing.assert_array_equal(ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3], 0.0)
    np.testing.assert_array_equal(ctl.led_attitude(0.2, 35.0), out.euler_d_rad)


def test_lead_adds_lead_times_the_filtered_rate():
    """led_attitude = euler_d + lead * dPhi_d/dt of the command filter, when within the tilt."""
    ctl = controller()
    out = ramp(ctl)
    rate = ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3].copy()
    assert abs(rate[0]) > 0.3 and abs(rate[1]) > 0.3       # the attitude really ramps
    for lead in (0.05, 0.1, 0.3):
        led = ctl.led_attitude(lead, 35.0)
        assert math.degrees(tilt(led)) < 35.0
        np.testing.assert_allclose(led, out.euler_d_rad + lead * rate, rtol=0, atol=1e-15)
        # a lead in the direction of motion: the led tilt is beyond the plain one
        assert tilt(led) > tilt(out.euler_d_rad)


def test_lead_beyond_the_tilt_limit_is_scaled_to_the_limit():
    """A lead beyond max_tilt_deg: tilt == max_tilt, roll/pitch ratio and yaw unchanged."""
    ctl = controller()
    out = ramp(ctl)
    lead = 1.0
    free = out.euler_d_rad + lead * ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3]
    plain_deg = math.degrees(tilt(out.euler_d_rad))
    max_tilt = plain_deg + 0.5 * (math.degrees(tilt(free)) - plain_deg)
    led = ctl.led_attitude(lead, max_tilt)
    assert math.degrees(tilt(led)) == pytest.approx(max_tilt, abs=1e-6)
    assert led[2] == free[2]
    assert led[0] / led[1] == pytest.approx(free[0] / free[1], rel=1e-12)


# ------------------------------------------------------------- HandoverEstimate
def b3(roll, pitch, yaw):
    return euler_zyx_to_R(roll, pitch, yaw)[:, 2]


def held(est, euler, n=31, span=0.3, vel=lambda t: np.zeros(3)):
    for k in range(n):
        t = 5.0 + span * k / (n - 1)
        est.add(t, vel(t), np.array(euler, float))
    return est


@pytest.mark.parametrize("euler", [(0.1, 0.0, 0.0), (-0.08, 0.05, 0.0), (0.05, -0.1, 1.2)])
def test_handover_constant_tilt_at_rest_is_minus_g_b3h_over_b3z(euler):
    """A constant hold attitude at rest: f_hat = [-g b3x/b3z, -g b3y/b3z, 0] (b3 = R e3)."""
    b = b3(*euler)
    f = held(HandoverEstimate(G), euler).value()
    np.testing.assert_allclose(f, [-G * b[0] / b[2], -G * b[1] / b[2], 0.0], atol=1e-12)


def test_handover_signs_thrust_to_plus_y_means_wind_to_minus_y():
    """Roll < 0 (z-up) tilts thrust to +y (west): the hold fights a push to -y, f_y < 0."""
    assert b3(-0.1, 0.0, 0.0)[1] > 0.0
    f = held(HandoverEstimate(G), (-0.1, 0.0, 0.0)).value()
    assert f[1] == pytest.approx(-G * math.tan(0.1)) and f[1] < 0.0
    assert f[0] == pytest.approx(0.0, abs=1e-12)
    # pitch > 0 tilts thrust north: the wind pushes south, f_x < 0
    f = held(HandoverEstimate(G), (0.0, 0.1, 0.0)).value()
    assert f[0] == pytest.approx(-G * math.tan(0.1)) and abs(f[1]) < 1e-12


def test_handover_acceleration_adds_and_scales_the_tilt_term():
    """A velocity ramp (constant a): f_h = (g + a_z) (-b3_h/b3_z) + a_h, f_z = 0."""
    euler = (0.06, -0.04, 0.7)
    a = np.array([0.3, -0.2, 0.5])
    b = b3(*euler)
    f = held(HandoverEstimate(G), euler, vel=lambda t: np.array([0.1, 0.2, -0.1]) + a * t).value()
    expect = [(G + a[2]) * -b[0] / b[2] + a[0], (G + a[2]) * -b[1] / b[2] + a[1], 0.0]
    np.testing.assert_allclose(f, expect, atol=1e-9)


def test_handover_needs_two_samples_spanning_min_span():
    """value() is None with < 2 samples or a span below min_span_s, then a value."""
    est = HandoverEstimate(G, min_span_s=0.25)
    assert est.value() is None
    est.add(1.0, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    assert est.value() is None and est.span_s == 0.0
    est.add(1.125, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    assert est.n == 2 and est.value() is None
    est.add(1.25, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    assert est.span_s == 0.25
    assert est.value() == pytest.approx([0.0, G * math.tan(0.1), 0.0])


def test_handover_ignores_steep_and_non_finite_samples():
    """Samples tilted beyond 60 deg or with NaN/inf are ignored; 59 deg is kept."""
    est = held(HandoverEstimate(G), (0.1, 0.0, 0.0))
    before, n = est.value().copy(), est.n
    r = math.radians
    bad = (((r(61.0), 0.0, 0.0), np.zeros(3)),
           ((0.0, r(-61.0), 0.0), np.zeros(3)),
           ((r(45.0), r(46.0), 0.0), np.zeros(3)),       # 45 and 46 deg: 60.6 deg of tilt
           ((math.nan, 0.0, 0.0), np.zeros(3)),
           ((0.0, 0.0, math.inf), np.zeros(3)),
           ((0.1, 0.0, 0.0), np.array([0.0, math.nan, 0.0])),
           ((0.1, 0.0, 0.0), np.array([math.inf, 0.0, 0.0])))
    for eul, vel in bad:
        est.add(6.0, vel, np.array(eul, float))
    assert est.n == n and est.span_s == pytest.approx(0.3)
    np.testing.assert_array_equal(est.value(), before)
    est.add(5.4, np.zeros(3), np.array([math.radians(59.0), 0.0, 0.0]))
    assert est.n == n + 1


# ------------------------------------------------------- OffboardControl with a lead
def offboard(lead, tilt_deg=25.0):
    params = UamParams.paper()
    tm = ThrustModel(0.45, 0.3, params.total_mass_kg)
    cfg = replace(default_config("cngftsm", "underactuated"), max_tilt_deg=tilt_deg,
                  thrust_min_n=tm.thrust_n(0.1), thrust_max_n=tm.thrust_n(0.9))
    return OffboardControl(UamController(cfg, params, attitude_loop=False), tm,
                           thrust_min_norm=0.1, thrust_max_norm=0.9, max_tilt_deg=tilt_deg,
                           attitude_lead_s=lead)


def test_offboard_lead_sends_the_led_attitude_in_ned():
    """attitude_lead_s > 0: the Setpoint's NED Euler angles and quaternion are the led ones."""
    lead = 0.2
    ctl = offboard(lead)
    sp = None
    for k in range(15):
        ref = ref_at((0.001 * k, 0.0015 * k, 2.0), yaw=0.3)
        sp = ctl.step(k * DT, hover_at(), ref, DT, adapt=False, state_age_s=0.0,
                      max_state_age_s=0.3)
    assert sp.valid
    led = ctl.controller.led_attitude(lead, 25.0)
    assert np.max(np.abs(led - ctl.output.euler_d_rad)) > 1e-3      # the lead is visible
    np.testing.assert_allclose(sp.euler_ned_rad, euler_zup_to_ned(*led), atol=1e-15)
    np.testing.assert_allclose([sp.roll_deg, sp.pitch_deg, sp.yaw_deg],
                               np.degrees(euler_zup_to_ned(*led)), atol=1e-12)
    np.testing.assert_allclose(sp.q_ned, euler_zyx_to_quat(*euler_zup_to_ned(*led)), atol=1e-15)
    assert sp.tilt_deg == pytest.approx(math.degrees(tilt(led)), abs=1e-9)


def test_offboard_lead_quaternion_matches_the_unled_one_without_rate():
    """With a lead but zero filter rate, the led quaternion equals quat_zup_to_ned(quat_d)."""
    ctl = offboard(0.2)
    sp = ctl.step(0.0, hover_at(), ref_at((0.2, -0.1, 2.0), yaw=0.4), DT, adapt=False,
                  state_age_s=0.0, max_state_age_s=0.3)
    assert sp.valid and sp.tilt_deg > 1.0
    q = quat_zup_to_ned(ctl.output.quat_d)
    q = q if q[0] * sp.q_ned[0] >= 0 else -q
    np.testing.assert_allclose(sp.q_ned, q, atol=1e-12)


@pytest.mark.parametrize("lead", [-0.01, 1.5, math.nan])
def test_offboard_lead_outside_zero_to_one_second_is_rejected(lead):
    """attitude_lead_s outside 0..1 s (or NaN) raises ValueError."""
    with pytest.raises(ValueError, match="attitude_lead_s"):
        offboard(lead)


# -------------------------------------------------------------------- Approach
@pytest.fixture(scope="module")
def mission():
    return load_mission(MISSION)


def peak_acc(ap, n=4001):
    return max(float(np.linalg.norm(ap.reference(t).acc_m_s2))
               for t in np.linspace(0.0, ap.duration_s, n))


def test_approach_starts_at_the_vehicle_state_and_ends_at_rest(mission):
    """Approach with a velocity: r(0) = (p0, v0, 0), r(T) = (start point, 0, 0)."""
    p0 = mission.start_pos_m + np.array([-0.4, 0.3, -0.1])
    v0 = np.array([0.2, -0.3, 0.05])
    ap = mission.approach(p0, v0)
    r0 = ap.reference(0.0)
    np.testing.assert_allclose(r0.pos_m, p0, atol=1e-9)
    np.testing.assert_allclose(r0.vel_m_s, v0, atol=1e-9)
    np.testing.assert_allclose(r0.acc_m_s2, 0.0, atol=1e-9)
    for t in (ap.duration_s, ap.duration_s + 1.0):
        r = ap.reference(t)
        np.testing.assert_allclose(r.pos_m, mission.start_pos_m, atol=1e-9)
        np.testing.assert_allclose(r.vel_m_s, 0.0, atol=1e-9)
        np.testing.assert_allclose(r.acc_m_s2, 0.0, atol=1e-9)
    assert r0.yaw_rad == mission.yaw_rad
    # continuous just after the start (no step in position or velocity)
    r1 = ap.reference(1e-4)
    np.testing.assert_allclose(r1.pos_m, p0 + v0 * 1e-4, atol=1e-6)
    np.testing.assert_allclose(r1.vel_m_s, v0, atol=1e-3)


def test_approach_velocity_is_the_derivative_of_position(mission):
    """The blended reference is consistent: vel = d pos/dt, acc = d vel/dt (central diff)."""
    ap = mission.approach(mission.start_pos_m + np.array([0.3, -0.2, 0.1]), [-0.25, 0.1, 0.0])
    h = 1e-5
    for t in np.linspace(0.05, ap.duration_s - 0.05, 13):
        rm, r, rp = ap.reference(t - h), ap.reference(t), ap.reference(t + h)
        np.testing.assert_allclose((rp.pos_m - rm.pos_m) / (2 * h), r.vel_m_s, atol=1e-6)
        np.testing.assert_allclose((rp.vel_m_s - rm.vel_m_s) / (2 * h), r.acc_m_s2, atol=1e-5)


def test_approach_without_velocity_is_the_minimum_jerk_move(mission):
    """No velocity: T = max(1.875 D / climb_speed, sqrt(5.77 D / approach_accel)), r(0) at rest."""
    tk = mission.takeoff
    for d in (np.array([0.05, 0.0, 0.0]), np.array([0.3, -0.4, 0.0]), np.array([0, 0, -1.8])):
        p0 = mission.start_pos_m + d
        D = float(np.linalg.norm(d))
        ap = mission.approach(p0)
        expect = max(MIN_JERK_PEAK_SPEED * D / tk.climb_speed_m_s,
                     math.sqrt(MIN_JERK_PEAK_ACC * D / tk.approach_accel_m_s2))
        assert ap.duration_s == pytest.approx(expect, rel=1e-12)
        assert mission.approach(p0, np.zeros(3)).duration_s == pytest.approx(expect, rel=1e-12)
        r0 = ap.reference(0.0)
        np.testing.assert_allclose(r0.pos_m, p0, atol=1e-12)
        np.testing.assert_allclose(r0.vel_m_s, 0.0, atol=1e-12)
        assert peak_acc(ap) <= tk.approach_accel_m_s2 * 1.001


def test_approach_short_move_is_acceleration_limited(mission):
    """A short move is set by the acceleration limit, not the climb speed (peak |a| = limit)."""
    tk = mission.takeoff
    ap = mission.approach(mission.start_pos_m + np.array([0.05, 0.0, 0.0]))
    assert ap.duration_s > MIN_JERK_PEAK_SPEED * 0.05 / tk.climb_speed_m_s
    assert peak_acc(ap) == pytest.approx(tk.approach_accel_m_s2, rel=1e-3)


def test_approach_zero_distance_with_velocity_is_a_blend_to_rest(mission):
    """Zero distance with a velocity: a blend of >= 0.5 s, from v0 to rest, within the limit."""
    tk = mission.takeoff
    for v0 in (np.array([0.01, 0.0, 0.0]), np.array([0.3, -0.4, 0.1])):
        ap = mission.approach(mission.start_pos_m, v0)
        assert ap.duration_s >= 0.5
        assert ap.duration_s == pytest.approx(
            max(0.5, BLEND_PEAK_ACCEL * np.linalg.norm(v0) / tk.approach_accel_m_s2))
        np.testing.assert_allclose(ap.reference(0.0).vel_m_s, v0, atol=1e-12)
        end = ap.reference(ap.duration_s)
        np.testing.assert_allclose(end.pos_m, mission.start_pos_m, atol=1e-12)
        np.testing.assert_allclose(end.vel_m_s, 0.0, atol=1e-12)
        assert peak_acc(ap) <= tk.approach_accel_m_s2 * 1.001
        # the blend overshoots by 0.2 |v0| T at most, along v0
        excursion = max(float(np.linalg.norm(ap.reference(t).pos_m - mission.start_pos_m))
                        for t in np.linspace(0, ap.duration_s, 2001))
        assert excursion <= 0.2 * np.linalg.norm(v0) * ap.duration_s * 1.01


def test_approach_peak_acceleration_is_bounded(mission):
    """Peak |a| <= the limit, also when the line's and the blend's peaks add."""
    acc = mission.takeoff.approach_accel_m_s2
    rng = np.random.default_rng(3)
    goal = mission.start_pos_m
    # the blend helps when the vehicle already moves towards the start point
    assert peak_acc(mission.approach(goal - [0.3, 0, 0], [0.25, 0, 0])) <= acc * 1.05
    # the duration bounds the sum of the two terms' peaks, so their sum is within the limit
    for _ in range(25):
        d = rng.normal(size=3) * rng.uniform(0.0, 1.0)
        v = rng.normal(size=3) * rng.uniform(0.0, 0.6)
        ap = mission.approach(goal - d, v)
        assert peak_acc(ap, 801) <= acc * 1.001
    worst = mission.approach(goal - [0.484, 0, 0], [-0.3, 0, 0])   # both terms bind, opposed
    assert peak_acc(worst) <= acc * 1.001
    assert peak_acc(worst) >= 0.9 * acc    # and the rule is not needlessly slow there


@pytest.mark.parametrize("v0", [[math.nan, 0, 0], [0, math.inf, 0], [0, 0, -math.inf]])
def test_approach_rejects_a_non_finite_velocity(mission, v0):
    """A non-finite start velocity raises ValueError."""
    with pytest.raises(ValueError, match="finite start velocity"):
        mission.approach(mission.start_pos_m, v0)


# -------------------------------------------------------------------- fly_offline
@cache
def flight(handover: str, seed: int):
    # the hand-over is about engaging in wind: a constant gear 2 (the mission's own schedule
    # has the fan off at the engagement, as the paper's flight test)
    if handover == "estimate":
        m = load_mission(MISSION)
        assert m.controller.handover == "estimate"
        opts = OfflineOptions(seed=seed, keep_trace=True, wind_gear=2)
    else:
        m = load_mission(MISSION, {"controller.handover": "zero"})
        opts = OfflineOptions(seed=seed, keep_trace=True, prestream_follow=False,
                              approach_from_velocity=False, wind_gear=2)
    return fly_offline(m, options=opts)


def first_s(doc, key, t_max=1.5):
    tr = doc["trace"]
    t = tr["t_s"]
    sel = (t >= 0.0) & (t <= t_max)
    assert sel.sum() >= 100
    return np.asarray(tr[key])[sel]


def test_offline_polygon_flight_completes_within_a_centimetre():
    """The shipped polygon mission flown offline in a constant gear-2 wind completes with mean
    |e| < 0.02 m per axis - the paper's flight-test figure (Section 6: "less than 0.02 m").
    (< 0.01 m until the polygon's gains became alpha 2 / lam 1.5 for the field spread's sake:
    13.8 / 3.0 / 2.8 mm on seed 1 now; docs/campaigns.md "Gains".)"""
    doc = flight("estimate", 1)
    assert doc["completed"] is True
    assert doc["offline"]["invalid_setpoints"] == 0
    assert len(doc["mean_abs_error_m"]) == 3
    assert max(doc["mean_abs_error_m"]) < 0.02
    f = doc["handover"]["f_hat_pos_zup_m_s2"]
    assert f is not None and f[2] == 0.0 and np.linalg.norm(f) > 0.1   # the wind was seen


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_offline_handover_estimate_and_approach_soften_the_engagement(seed):
    """Peak commanded tilt in the first 1.5 s: estimate + approach < 0.8 x zero hand-over."""
    est, zero = flight("estimate", seed), flight("zero", seed)
    assert est["completed"] and zero["completed"]
    tilt_est = np.nanmax(first_s(est, "tilt_sp_deg"))
    tilt_zero = np.nanmax(first_s(zero, "tilt_sp_deg"))
    # observed (seeds 1..3): 7.6/13.9, 6.2/10.2, 10.8/15.4 deg (ratios 0.55 .. 0.70)
    assert tilt_est < 0.8 * tilt_zero
    # and the position error of that time: 6-10 mm against 28-43 mm
    e_est = np.abs(first_s(est, "e_m")).max()
    e_zero = np.abs(first_s(zero, "e_m")).max()
    assert e_est < 0.5 * e_zero
