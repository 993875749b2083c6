"""Closed-form expectations written for the survivors of tools/mutation.py in control/
(issue 15 item 6; docs/mutation.md lists each survivor and the test that kills it).

Each test pins an equation of the paper (cited) or a documented contract of the kernels,
never a number the code happens to produce. They run in well under a second under
NUMBA_DISABLE_JIT=1, the way the mutation tool runs them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.control import kernels as K

_YAWS = (0.0, math.pi / 2, -2.0, math.pi)


def _state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), eul=(0.0, 0.0, 0.0)):
    return VehicleState(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                        euler_rad=np.array(eul, float), omega_b_rad_s=np.zeros(3),
                        arm_rad=np.zeros(2), arm_rate_rad_s=np.zeros(2))


def _ref(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0):
    return Reference(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                     acc_m_s2=np.zeros(3), yaw_rad=yaw, arm_rad=np.zeros(2),
                     arm_rate_rad_s=np.zeros(2), arm_acc_rad_s2=np.zeros(2))


def _extract(F, yaw, tilt_rad, tmin, tmax):
    R = np.empty((3, 3))
    Fl = np.empty(3)
    T, lim = K.desired_attitude_kernel(np.array(F, float), yaw, tilt_rad, tmin, tmax, R, Fl)
    return T, lim, Fl, R


# ------------------------------------------------------------------ Eq. (16) outputs
@pytest.mark.parametrize("variant", ["full", "underactuated"])
def test_reported_errors_are_eq_16_on_every_axis(variant):
    """e = p_d - p and edot = pdot_d - pdot (Eq. 16), each axis in its own slot."""
    ctl = UamController(default_config("cngftsm", variant))
    st = _state(pos=(0.01, -0.02, 0.03), vel=(0.1, -0.2, 0.3))
    ref = _ref(pos=(0.05, 0.07, -0.11), vel=(-0.4, 0.5, 0.6))
    out = ctl.step(0.0, st, ref, 1e-3)
    if variant == "full":
        np.testing.assert_allclose(out.e_pos_m, ref.pos_m - st.pos_m, rtol=1e-12)
        np.testing.assert_allclose(out.edot_pos_nwu_m_s, ref.vel_m_s - st.vel_m_s, rtol=1e-12)
    else:   # underactuated controls the COM: the arm at rest, zero angles -> the same offset
        np.testing.assert_allclose(out.edot_pos_nwu_m_s, ref.vel_m_s - st.vel_m_s, rtol=1e-12)
        np.testing.assert_allclose(out.e_pos_m, ref.pos_m - st.pos_m, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ Eq. (20)-(22)
@pytest.mark.parametrize("yaw", _YAWS)
def test_extraction_fallback_at_a_90_deg_roll_for_any_heading(yaw):
    """z_b along the yaw frame's y axis y_c = [-sin psi, cos psi, 0]: the printed Eq. (21)
    with x* = [cos psi, sin psi, 0] gives y_b = z* x x* / ||.|| = [0, 0, -1] and
    x_b = y_b x z_b = x*, whatever the heading."""
    yc = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    _, _, _, R = _extract(1e6 * yc, yaw, math.pi / 2, 0.0, 1e7)
    xs = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    np.testing.assert_allclose(R[:, 2], yc, atol=1e-9)
    np.testing.assert_allclose(R[:, 1], [0.0, 0.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(R[:, 0], xs, atol=1e-9)


@pytest.mark.parametrize("F, kw", [
    ([10.0, 0.0, 10.0], {}),                                  # tilt only
    ([0.3, 0.4, -5.0], {}),                                   # downward only
    ([10.0, 5.0, 90.0], {}),                                  # thrust only
])
def test_each_extraction_limit_raises_the_flag_to_exactly_one(F, kw):
    """The limited flag of Eq. (20)-(23)'s limits is 1.0 when any limit acts, 0.0 otherwise
    (it is stored in the float state vector and read there as > 0.5 / < 0.5)."""
    T, lim, Fl, _ = _extract(F, 0.0, math.radians(35.0), 2.0, 80.0)
    assert lim == 1.0
    T, lim, _, _ = _extract([1.0, -1.0, 20.0], 0.0, math.radians(35.0), 2.0, 80.0)
    assert lim == 0.0


# ------------------------------------------------------------------ command filter
def test_command_filter_substeps_a_long_control_period():
    """The command filter's 2nd-order model Phi'' = wn^2 (Phi_d - Phi) - 2 zeta wn Phi' is
    integrated in sub-steps of at most 0.2 / wn, so a long period (dt wn = 4) still follows
    the continuous critically damped step response 1 - (1 + wn t) exp(-wn t) (one explicit
    step of 0.2 s would overshoot it by an order of magnitude)."""
    cfg = dataclasses.replace(default_config("ngftsm", "full"), cmd_filter_zeta=1.0)
    ctl = UamController(cfg)
    st = _state()
    ctl.step(0.0, st, _ref(), 1e-3)                   # filter starts level
    wn = cfg.cmd_filter_wn_rad_s
    dt = 4.0 / wn
    out = ctl.step(0.0, st, _ref(pos=(0.5, 0.0, 0.0)), dt)
    theta = out.euler_d_rad[1]
    assert theta > 0.1
    want = theta * (1.0 - 5.0 * math.exp(-4.0))
    assert out.euler_d_filtered_rad[1] == pytest.approx(want, rel=0.05)


# ------------------------------------------------------------------ configuration
@pytest.mark.parametrize("shift", [-0.5, 0.5])
def test_attitude_rbf_must_share_the_position_centres(shift):
    """One set of centres c_j (Eq. 26) serves both networks (they share the centre array):
    attitude centres that differ either way are refused."""
    cfg = default_config("cngftsm", "full")
    ra = cfg.rbf_attitude
    moved = dataclasses.replace(ra, centers_e=tuple(c + shift for c in ra.centers_e))
    with pytest.raises(ValueError, match="share their centres"):
        UamController(dataclasses.replace(cfg, rbf_attitude=moved))


@pytest.mark.parametrize("yaw", [0.7, -2.9])
def test_quaternion_output_is_the_rotation_of_eq_21(yaw):
    """quat_d (w, x, y, z) is R_d of Eq. (21) as a unit quaternion: the same rotation as the
    reported ZYX angles of Eq. (22), all four components."""
    from uam_offboard.rotations import euler_zyx_to_R, quat_to_R

    ctl = UamController(default_config("cngftsm", "full"))
    out = ctl.step(0.0, _state(), _ref(pos=(0.3, -0.4, 0.2), yaw=yaw), 1e-3)
    q = np.asarray(out.quat_d)
    assert np.linalg.norm(q) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(quat_to_R(q), euler_zyx_to_R(*out.euler_d_rad), atol=1e-12)
    assert out.euler_d_rad[2] == pytest.approx(yaw, abs=1e-12)


def test_state_and_reference_defaults_are_hover_at_the_origin_with_a_two_link_arm():
    """q = [p (3), Phi (3), phi (2)] (Eq. 1-11): the defaults have exactly those sizes."""
    st, ref = VehicleState(), Reference()
    for v, n in ((st.pos_m, 3), (st.vel_m_s, 3), (st.euler_rad, 3), (st.omega_b_rad_s, 3),
                 (st.arm_rad, 2), (st.arm_rate_rad_s, 2), (ref.pos_m, 3), (ref.vel_m_s, 3),
                 (ref.acc_m_s2, 3), (ref.arm_rad, 2), (ref.arm_rate_rad_s, 2),
                 (ref.arm_acc_rad_s2, 2)):
        assert v.shape == (n,) and not v.any()
    assert st.t_s == 0.0 and ref.yaw_rad == 0.0 and ref.yaw_rate_rad_s == 0.0


def test_a_layout_refuses_duplicate_field_names():
    """The flat vectors' layouts (docs/control.md, "Kernel layouts") name each slot once:
    a duplicate would alias two quantities."""
    from uam_offboard.control.layout import make_layout

    lay = make_layout("T", [("a", 3), ("b", 1)])
    assert (lay.off.a, lay.off.b, lay.size) == (0, 3, 4)
    with pytest.raises(ValueError, match="duplicate"):
        make_layout("T", [("a", 3), ("b", 1), ("a", 2)])


def test_no_lead_returns_phi_d_itself_even_beyond_the_lead_tilt_bound():
    """led_attitude: Phi_sp = Phi_d + lead dPhi_d/dt, scaled only when the *lead* would tilt
    beyond the bound; lead <= 0 (no lead) is Phi_d itself, whatever the bound."""
    ctl = UamController(default_config("cngftsm", "underactuated"))
    ctl.step(0.0, _state(), _ref(), 4e-3)
    out = ctl.step(0.0, _state(), _ref(pos=(0.3, -0.2, 0.0)), 4e-3)
    eul = np.asarray(out.euler_d_rad)
    assert math.cos(eul[0]) * math.cos(eul[1]) < math.cos(math.radians(1.0))   # beyond 1 deg
    for lead in (0.0, -0.05):
        np.testing.assert_array_equal(ctl.led_attitude(lead, 1.0), eul)


def test_lead_within_the_tilt_bound_is_not_scaled():
    """Phi_sp = Phi_d + lead dPhi_d/dt exactly (to the last bit) when its tilt is inside
    the bound: the scaling applies only beyond it."""
    ctl = UamController(default_config("cngftsm", "underactuated"))
    ctl.step(0.0, _state(), _ref(), 4e-3)
    out = ctl.step(0.0, _state(), _ref(pos=(0.3, -0.2, 0.0)), 4e-3)
    rate = ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3]
    want = np.asarray(out.euler_d_rad) + 0.05 * rate
    np.testing.assert_array_equal(ctl.led_attitude(0.05, 80.0), want)


def test_smpid_preload_is_clamped_to_the_integrator_bound():
    """The SMPID preload solves k s + eps sgn(s) = -F_i for s = ki int e and, like the
    integrator itself, keeps |int e| <= i_max."""
    from uam_offboard.control.config import SmpidGains

    pid = SmpidGains(kp=(10.0,) * 3, ki=(4.0,) * 3, k=(0.5,) * 3, eps=(0.2,) * 3, i_max=0.3,
                     boundary_layer=0.0)
    ctl = UamController(dataclasses.replace(default_config("smpid", "full"), smpid_position=pid))
    f = np.array([1.0, -2.0, 0.3])
    assert ctl.preload_disturbance(f)
    integ = ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3]
    want = np.clip(-(f + np.copysign(0.2, -f)) / 0.5 / 4.0, -0.3, 0.3)
    np.testing.assert_allclose(integ, want, rtol=1e-12)
    assert integ[0] == -0.3 and integ[1] == 0.3 and abs(integ[2]) < 0.3


def test_roll_only_lead_is_held_to_the_tilt_bound():
    """The lead's tilt bound is on the tilt cos(roll) cos(pitch) (ZYX): a lead in roll
    alone is scaled back onto it like one in both axes."""
    ctl = UamController(default_config("cngftsm", "underactuated"))
    ctl.step(0.0, _state(), _ref(), 4e-3)
    out = ctl.step(0.0, _state(), _ref(pos=(0.0, -0.3, 0.0)), 4e-3)   # y error: roll only
    assert abs(out.euler_d_rad[0]) > 1e-3 and out.euler_d_rad[1] == pytest.approx(0.0, abs=1e-12)
    led = ctl.led_attitude(0.05, 1.0)
    assert math.cos(led[0]) * math.cos(led[1]) == pytest.approx(math.cos(math.radians(1.0)),
                                                                abs=1e-9)


@pytest.mark.parametrize("tmin, tmax", [(10.0, 10.0), (12.0, 10.0)])
def test_thrust_limits_must_leave_a_range(tmin, tmax):
    """Eq. (20)-(23)'s thrust limit needs thrust_min_n < thrust_max_n."""
    with pytest.raises(ValueError, match="thrust_min_n"):
        dataclasses.replace(default_config("cngftsm", "full"), thrust_min_n=tmin, thrust_max_n=tmax)


def test_smpid_preload_without_reaching_gain_holds_a_force_of_exactly_eps():
    """k = 0: eps sgn(s) alone holds |F_i| <= eps (s -> 0, integrator 0, True); only a force
    *beyond* eps has no integrator value (docstring of preload_disturbance)."""
    from uam_offboard.control.config import SmpidGains

    pid = SmpidGains(k=(0.0,) * 3, eps=(0.25,) * 3, boundary_layer=0.0)
    ctl = UamController(dataclasses.replace(default_config("smpid", "full"), smpid_position=pid))
    assert ctl.preload_disturbance([0.25, -0.25, 0.1])
    np.testing.assert_array_equal(ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3], 0.0)
    assert not ctl.preload_disturbance([0.2500001, 0.0, 0.0])


def test_a_force_exactly_on_a_limit_is_not_limited():
    """Eq. (20)-(23)'s limits act beyond them: a force whose vertical part is exactly
    tmin cos(tilt), whose tilt is exactly max_tilt or whose norm is exactly tmax is passed
    through unchanged and not flagged (the flag freezes adaptation: anti-windup)."""
    tilt, tmin, tmax = math.radians(35.0), 2.0, 80.0
    fz_min = tmin * math.cos(tilt)
    for F in ([0.0, 0.0, fz_min], [10.0 * math.tan(tilt), 0.0, 10.0], [0.0, 0.0, tmax]):
        T, lim, Fl, _ = _extract(F, 0.0, tilt, tmin, tmax)
        assert lim == 0.0, F
        np.testing.assert_array_equal(Fl, F)


@pytest.mark.parametrize("yaw", _YAWS + (0.3, 2.2))
def test_extraction_fallback_is_the_printed_eq_21_to_rounding(yaw):
    """Inside the fallback (z_b within 1e-9 of y_c, so z_b tilts at most 1e-9 from the
    horizontal) R is the printed Eq. (21) with x* = [cos psi, sin psi, 0]:
    y_b = z* x x* / ||z* x x*||, x_b = y_b x z_b, to rounding (1e-15), so every term of it
    counts, also the ones of the size of z_b's vertical component (here 5e-10)."""
    yc = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    T, _, Fl, R = _extract(2e3 * yc, yaw, math.pi / 2, 0.0, 1e7)
    z = Fl / T
    assert 1e-10 < z[2] < 1e-9 and np.linalg.norm(np.cross(yc, z)) < 1e-9   # the fallback
    xs = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y = np.cross(z, xs)
    y /= np.linalg.norm(y)
    np.testing.assert_allclose(R[:, 2], z, rtol=0, atol=1e-15)
    np.testing.assert_allclose(R[:, 1], y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(R[:, 0], np.cross(y, z), rtol=0, atol=1e-15)


def test_thrust_limit_scales_a_small_horizontal_part_instead_of_dropping_it():
    """Thrust limit with the vertical part inside it (Eq. 20-23, vertical prioritised): the
    horizontal part is scaled to sqrt(tmax^2 - fz^2), however small it is (here < 1 N)."""
    tmax, fz = 80.0, 79.999
    T, lim, Fl, _ = _extract([0.3, -0.4, fz], 0.0, math.radians(35.0), 2.0, tmax)
    fh_ok = math.sqrt(tmax * tmax - fz * fz)
    assert lim == 1.0 and T == pytest.approx(tmax, rel=1e-12)
    np.testing.assert_allclose(Fl, [0.6 * fh_ok, -0.8 * fh_ok, fz], rtol=1e-9)
    assert 0.0 < fh_ok < 0.5
