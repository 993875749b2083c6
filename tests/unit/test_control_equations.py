"""The control equations pinned by closed-form expectations (issue 15 item 6).

Each test names the equation it pins and fails when that equation is changed: the attitude
RBF switched off or read with M21 (Eq. 38), Eq. (37), the weight law and its projection
(Eq. 36 + bound), the anti-windup rules, the extraction limits (Eq. 20-23), the surfaces and
reaching laws (Eq. 17-18, SM, SMPID), the command filter, the body-torque map (Eq. 2) and the
COM reference. They are fast enough to run under NUMBA_DISABLE_JIT=1, which is how
`tools/mutation.py` runs them against every mutant.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.control import kernels as K
from uam_offboard.control.config import RbfGains, SmGains, SmpidGains, SurfaceGains
from uam_offboard.control.layout import pack_gains as K_pack
from uam_offboard.model import UamModel, UamParams
from uam_offboard.rotations import euler_rates_matrix_Q

P = UamParams.paper()
MT = P.total_mass_kg
G0 = P.gravity_m_s2


def _state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), eul=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0),
           arm=(0.0, 0.0), arm_rate=(0.0, 0.0)):
    return VehicleState(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                        euler_rad=np.array(eul, float), omega_b_rad_s=np.array(omega, float),
                        arm_rad=np.array(arm, float), arm_rate_rad_s=np.array(arm_rate, float))


def _ref(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=0.0, arm=(0.0, 0.0),
         arm_rate=(0.0, 0.0), arm_acc=(0.0, 0.0)):
    return Reference(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                     acc_m_s2=np.array(acc, float), yaw_rad=yaw, arm_rad=np.array(arm, float),
                     arm_rate_rad_s=np.array(arm_rate, float),
                     arm_acc_rad_s2=np.array(arm_acc, float))


def _h(e, ed, cfg=None):
    rbf = (cfg or default_config()).rbf_position
    c0, c1 = np.array(rbf.centers_e), np.array(rbf.centers_edot)
    return np.exp(-((e - c0) ** 2 + (ed - c1) ** 2) / rbf.width ** 2)


# ------------------------------------------------------------------ Eq. (26), (36), bound
def test_rbf_features_are_eq_26():
    centers = np.array([[-1.0, 0.0, 2.0], [0.5, -0.5, 1.0]])
    h = np.empty(3)
    K.rbf_features(0.3, -0.2, centers, 1.0 / 4.0, h)
    want = np.exp(-((0.3 - centers[0]) ** 2 + (-0.2 - centers[1]) ** 2) / 4.0)
    np.testing.assert_allclose(h, want, rtol=1e-14)


def test_weight_law_is_eq_36_with_sigma_leakage():
    W = np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]])
    W0 = W.copy()
    h = np.array([0.2, 0.5, 0.9])
    K.rbf_update(W, 0, h, 0.7, 1e-3, 1.0 / 0.05, 0.3, 1e9)
    np.testing.assert_allclose(W[0], W0[0] + 1e-3 * (-(1.0 / 0.05) * 0.7 * h - 0.3 * W0[0]),
                               rtol=1e-14)
    np.testing.assert_array_equal(W[1], W0[1])      # only channel i moves


def test_projection_scales_back_onto_the_bound_keeping_the_direction():
    W = np.zeros((1, 3))
    h = np.array([0.6, 0.0, 0.8])
    K.rbf_update(W, 0, h, -10.0, 1.0, 1.0, 0.0, 2.5)   # unbounded step: 10 h, norm 10
    np.testing.assert_allclose(W[0], 2.5 * h, rtol=1e-14)
    assert np.linalg.norm(W[0]) == pytest.approx(2.5, rel=1e-14)
    W = np.zeros((1, 3))
    K.rbf_update(W, 0, h, -1.0, 1.0, 1.0, 0.0, 2.5)    # norm 1 < bound: untouched
    np.testing.assert_allclose(W[0], h, rtol=1e-14)


def test_sat_or_sign():
    assert [K.sat_or_sign(v, 0.0) for v in (-3.0, 0.0, 2.0)] == [-1.0, 0.0, 1.0]
    assert [K.sat_or_sign(v, 0.5) for v in (-3.0, -0.2, 0.0, 0.1, 0.5, 0.7)] == \
        [-1.0, pytest.approx(-0.4), 0.0, pytest.approx(0.2), 1.0, 1.0]


# ------------------------------------------------------------------ Eq. (17)-(18)
@pytest.mark.parametrize("e", [0.37, -0.37, 2.0, -1.5])
def test_ngftsm_surface_closed_form(e):
    ed, alpha, ib, munu = -0.8, 7.0, 0.25, 5.0 / 3.0
    s, d = K.ngftsm_surface(e, ed, alpha, ib, 1.0, munu)
    H = abs(e) ** munu * math.copysign(1.0, e)
    assert s == pytest.approx(ed + alpha * e + ib * H, rel=1e-13)
    assert d == pytest.approx(alpha * ed + ib * munu * abs(e) ** (munu - 1.0) * ed, rel=1e-13)
    s3, d3 = K.ngftsm_surface(e, ed, alpha, ib, 3.0, munu)   # k = 3: Theta = e^3
    assert s3 == pytest.approx(ed + alpha * e ** 3 + ib * H, rel=1e-13)
    assert d3 == pytest.approx(alpha * 3 * e * e * ed + ib * munu * abs(e) ** (munu - 1.0) * ed,
                               rel=1e-13)


def _full(name, **kw):
    return dataclasses.replace(default_config(name, "full"), **kw)


def _law_u(cfg, e, ed, steps=1):
    """Run the controller at rest (qd = 0: C terms vanish, M11 = m_tot I, G1 = m_tot g e3)
    and return (u, s) from tau_p = m_tot (pddot_d + u) + m_tot g e3 (Eq. 19)."""
    ctl = UamController(cfg)
    for _ in range(steps):
        out = ctl.step(0.0, _state(arm=(0.3, -0.2)), _ref(pos=e, vel=ed), 1e-3)
    u = out.tau_p_n / MT - np.array([0.0, 0.0, G0])
    return u, out.s_pos


def test_ngftsm_position_law_is_eq_18_19():
    pos = SurfaceGains(alpha=(3.0, 5.0, 7.0), beta=(2.0, 4.0, 8.0), lam=(11.0, 13.0, 17.0),
                       eta=(0.5, 0.25, 0.125))
    e, ed = np.array([0.2, -0.3, 0.7]), np.array([-0.1, 0.4, 0.05])
    u, s = _law_u(_full("ngftsm", position=pos), e, ed)
    a, ib, lam, eta = (np.array(pos.alpha), 1 / np.array(pos.beta), np.array(pos.lam),
                       np.array(pos.eta))
    munu = 5.0 / 3.0
    s_want = ed + a * e + ib * np.abs(e) ** munu * np.sign(e)
    u_want = a * ed + ib * munu * np.abs(e) ** (munu - 1) * ed + lam * s_want + eta * np.sign(s_want)
    np.testing.assert_allclose(s, s_want, rtol=1e-12)
    np.testing.assert_allclose(u, u_want, rtol=1e-9, atol=1e-9)


def test_sm_law_closed_form():
    sm = SmGains(c=(2.0, 3.0, 5.0), k=(7.0, 11.0, 13.0), eps=(0.5, 0.3, 0.2), boundary_layer=0.0)
    e, ed = np.array([0.2, -0.3, 0.7]), np.array([-0.1, 0.4, 0.05])
    u, s = _law_u(_full("sm", sm_position=sm), e, ed)
    c, k, eps = np.array(sm.c), np.array(sm.k), np.array(sm.eps)
    s_want = ed + c * e
    np.testing.assert_allclose(s, s_want, rtol=1e-12)
    np.testing.assert_allclose(u, c * ed + k * s_want + eps * np.sign(s_want), rtol=1e-9, atol=1e-9)


def test_smpid_law_and_its_integral_closed_form():
    pid = SmpidGains(kp=(2.0, 3.0, 5.0), ki=(7.0, 11.0, 13.0), k=(1.5, 2.5, 3.5),
                     eps=(0.5, 0.3, 0.2), i_max=1e-3)
    e, ed = np.array([0.2, -0.3, 0.7]), np.array([-0.1, 0.4, 0.05])
    kp, ki, k, eps = (np.array(v) for v in (pid.kp, pid.ki, pid.k, pid.eps))
    cfg = _full("smpid", smpid_position=pid)
    u1, s1 = _law_u(cfg, e, ed, steps=1)          # integral still zero on the first step
    np.testing.assert_allclose(s1, ed + kp * e, rtol=1e-12)
    np.testing.assert_allclose(u1, kp * ed + ki * e + k * s1 + eps * np.sign(s1), rtol=1e-9, atol=1e-9)
    u2, s2 = _law_u(cfg, e, ed, steps=2)          # then int e = e dt, within +-i_max
    integ = np.clip(e * 1e-3, -pid.i_max, pid.i_max)
    np.testing.assert_allclose(s2, ed + kp * e + ki * integ, rtol=1e-12)
    u5, s5 = _law_u(cfg, e, ed, steps=5)          # the clamp: |int e| <= i_max
    integ = np.clip(4 * e * 1e-3, -pid.i_max, pid.i_max)
    np.testing.assert_allclose(s5, ed + kp * e + ki * integ, rtol=1e-12)
    assert np.any(np.abs(4 * e * 1e-3) > pid.i_max)


# ------------------------------------------------------------------ Eq. (37), (38)
def _two_controllers(name="cngftsm", variant="full"):
    cfg = default_config(name, variant)
    a, b = UamController(cfg), UamController(cfg)
    return a, b


STATE38 = dict(pos=(0.1, -0.2, 0.3), vel=(0.2, 0.1, -0.1), eul=(0.2, -0.15, 0.4),
               omega=(0.3, -0.2, 0.1), arm=(0.6, -0.4), arm_rate=(0.0, 0.0))


def test_eq37_position_compensation_is_minus_M11_F_hat():
    a, b = _two_controllers()
    rng = np.random.default_rng(1)
    a.W_pos[:] = rng.normal(size=a.W_pos.shape)
    st, ref = _state(**STATE38), _ref(pos=(0.15, -0.1, 0.2), yaw=0.3)
    oa = a.step(0.0, st, ref, 1e-3, adapt=False)
    ob = b.step(0.0, st, ref, 1e-3, adapt=False)
    e = ref.pos_m - st.pos_m
    ed = ref.vel_m_s - st.vel_m_s
    fhat = np.array([a.W_pos[i] @ _h(e[i], ed[i]) for i in range(3)])
    np.testing.assert_allclose(oa.f_hat_pos, fhat, rtol=1e-12)
    np.testing.assert_allclose(ob.f_hat_pos, 0.0)
    np.testing.assert_allclose(oa.tau_p_n - ob.tau_p_n, -MT * fhat, rtol=1e-9, atol=1e-12)


def test_eq38_attitude_compensation_is_minus_M22_F_hat_not_M21():
    a, b = _two_controllers()
    rng = np.random.default_rng(2)
    a.W_att[:] = rng.normal(size=a.W_att.shape)
    st, ref = _state(**STATE38), _ref(pos=(0.15, -0.1, 0.2), yaw=0.3)
    oa = a.step(0.0, st, ref, 1e-3, adapt=False)
    ob = b.step(0.0, st, ref, 1e-3, adapt=False)
    q = np.r_[st.pos_m, st.euler_rad, st.arm_rad]
    M, _, _ = UamModel(P).mcg(q, np.zeros(8))
    fh = oa.f_hat_att
    assert np.linalg.norm(fh) > 0.1              # the attitude RBF is on
    np.testing.assert_allclose(ob.f_hat_att, 0.0)
    np.testing.assert_allclose(oa.tau_phi - ob.tau_phi, -M[3:6, 3:6] @ fh, rtol=1e-9, atol=1e-12)
    # the printed M21 would give a different torque: the test tells the readings apart
    assert np.linalg.norm(M[3:6, 0:3] @ fh - M[3:6, 3:6] @ fh) > 0.1
    # and the estimate is Eq. (28) on xi = [e, edot] of the attitude channel: on the first
    # step the command filter starts at Phi_d with zero rate, so edot = -Phidot
    Q = euler_rates_matrix_Q(st.euler_rad[0], st.euler_rad[1])
    phid = np.linalg.solve(Q, st.omega_b_rad_s)
    ea = oa.e_att_rad
    np.testing.assert_allclose(ea, np.asarray(oa.euler_d_rad) - st.euler_rad, atol=1e-12)
    want = [a.W_att[i] @ _h(ea[i], -phid[i], a.config) for i in range(3)]
    np.testing.assert_allclose(fh, want, rtol=1e-9)


def test_attitude_weights_follow_eq_36_on_the_attitude_surface():
    cfg = default_config("cngftsm", "full")
    ctl = UamController(cfg)
    st = _state(**STATE38)
    out = ctl.step(0.0, st, _ref(yaw=0.3), 1e-3, adapt=True)
    Q = euler_rates_matrix_Q(st.euler_rad[0], st.euler_rad[1])
    phid = np.linalg.solve(Q, st.omega_b_rad_s)
    for i in range(3):
        h = _h(out.e_att_rad[i], -phid[i], cfg)
        np.testing.assert_allclose(ctl.W_att[i], -1e-3 / cfg.rbf_attitude.delta * out.s_att[i] * h,
                                   rtol=1e-9)
        hp = _h(out.e_pos_m[i], -st.vel_m_s[i], cfg)
        np.testing.assert_allclose(ctl.W_pos[i], -1e-3 / cfg.rbf_position.delta * out.s_pos[i] * hp,
                                   rtol=1e-9)


def test_body_torques_solve_eq2_tau_phi_equals_Q_transpose_tau_b():
    ctl = UamController(default_config("ngftsm", "full"))
    st = _state(**STATE38)
    out = ctl.step(0.0, st, _ref(pos=(0.3, 0.2, -0.1)), 1e-3)
    Q = euler_rates_matrix_Q(st.euler_rad[0], st.euler_rad[1])
    np.testing.assert_allclose(Q.T @ out.torque_b_nm, out.tau_phi, rtol=1e-10, atol=1e-12)
    assert np.all(np.abs(out.torque_b_nm) > 1e-3)


def test_attitude_law_at_rest_is_eq_24_25_closed_form():
    """At rest, level, zero attitude error, the attitude law is tau_Phi = M21 pddot + M22
    Phiddot_d + G2 with Phiddot_d = 0 on the filter's first step."""
    ctl = UamController(default_config("ngftsm", "full"))
    st = _state(arm=(0.6, -0.4))
    out = ctl.step(0.0, st, _ref(pos=(0.0, 0.0, 0.4)), 1e-3)   # vertical: Phi_d = 0
    q = np.r_[st.pos_m, st.euler_rad, st.arm_rad]
    M, _, Gv = UamModel(P).mcg(q, np.zeros(8))
    pdd = out.tau_p_n / MT - np.array([0.0, 0.0, G0])
    np.testing.assert_allclose(out.tau_phi, M[3:6, 0:3] @ pdd + Gv[3:6], rtol=1e-9, atol=1e-12)
    assert abs(pdd[2]) > 1.0 and np.linalg.norm(M[3:6, 0:3] @ pdd) > 0.01


def _ngftsm_u(e, ed, g):
    munu = g.mu / g.nu
    a, ib, lam, eta = (np.array(v) for v in (g.alpha, [1 / b for b in g.beta], g.lam, g.eta))
    s = ed + a * e + ib * np.abs(e) ** munu * np.sign(e)
    return a * ed + ib * munu * np.abs(e) ** (munu - 1) * ed + lam * s + eta * np.sign(s)


def test_eq19_and_eq25_at_a_moving_state_use_C_chi_with_the_arm_rates_zeroed():
    """tau_p = M11 pddot + C11 pdot + C12 Phidot + G1 (Eq. 19, M12 = 0 by Eq. 15) and
    tau_Phi = M21 pddot + M22 Phiddot + C21 pdot + C22 Phidot + G2 (Eq. 25), with C^chi of
    Eq. (13) (C at arm rates 0), at a state where every velocity is nonzero."""
    cfg = default_config("ngftsm", "full")
    ctl = UamController(cfg)
    st = _state(**dict(STATE38, arm_rate=(0.7, -0.5)))
    ref = _ref(pos=(0.15, -0.1, 0.2), vel=(0.1, 0.2, -0.3), acc=(0.3, -0.2, 0.1), yaw=0.3)
    out = ctl.step(0.0, st, ref, 1e-3)
    Q = euler_rates_matrix_Q(st.euler_rad[0], st.euler_rad[1])
    phid = np.linalg.solve(Q, st.omega_b_rad_s)
    q = np.r_[st.pos_m, st.euler_rad, st.arm_rad]
    qd_chi = np.r_[st.vel_m_s, phid, 0.0, 0.0]
    M, C, Gv = UamModel(P).mcg(q, qd_chi)
    _, C_arm, _ = UamModel(P).mcg(q, np.r_[st.vel_m_s, phid, st.arm_rate_rad_s])
    assert np.abs(C - C_arm).max() > 1e-3          # the arm rates would change C
    acc = ref.acc_m_s2 + _ngftsm_u(ref.pos_m - st.pos_m, ref.vel_m_s - st.vel_m_s, cfg.position)
    np.testing.assert_allclose(out.acc_cmd_nwu_m_s2, acc, rtol=1e-10)
    want_p = M[0:3, 0:3] @ acc + C[0:3, 0:3] @ st.vel_m_s + C[0:3, 3:6] @ phid + Gv[0:3]
    np.testing.assert_allclose(out.tau_p_n, want_p, rtol=1e-9, atol=1e-9)
    ea = np.asarray(out.euler_d_rad) - st.euler_rad    # first step: filter at Phi_d, rate 0
    aacc = _ngftsm_u(ea, -phid, cfg.attitude)
    want_phi = (M[3:6, 0:3] @ acc + M[3:6, 3:6] @ aacc + C[3:6, 0:3] @ st.vel_m_s
                + C[3:6, 3:6] @ phid + Gv[3:6])
    np.testing.assert_allclose(out.tau_phi, want_phi, rtol=1e-9, atol=1e-9)


def test_a_new_plant_has_counted_no_swing_events():
    from uam_offboard.model.plant import Plant

    assert Plant(P, actuation="full", arm="swing").events == 0


# ------------------------------------------------------------------ anti-windup (underactuated)
def test_clamped_axis_neither_adapts_nor_integrates_but_the_others_do():
    cfg = default_config("cngftsm", "underactuated")
    ctl = UamController(cfg)
    out = ctl.step(0.0, _state(), _ref(pos=(3.0, 0.1, 0.05)), 1e-3)
    assert out.e_pos_m[0] == pytest.approx(cfg.position_error_limit_m)   # clamped error
    np.testing.assert_array_equal(ctl.W_pos[0], 0.0)
    assert np.all(np.abs(ctl.W_pos[1]) > 0) and np.all(np.abs(ctl.W_pos[2]) > 0)
    out = ctl.step(0.0, _state(), _ref(pos=(-3.0, 0.0, 0.0)), 1e-3)
    assert out.e_pos_m[0] == pytest.approx(-cfg.position_error_limit_m)
    pid = UamController(dataclasses.replace(default_config("smpid", "full"),
                                            position_error_limit_m=0.5))
    for _ in range(3):
        pid.step(0.0, _state(), _ref(pos=(3.0, 0.1, 0.05)), 1e-3)
    s = pid.step(0.0, _state(), _ref(pos=(3.0, 0.1, 0.05)), 1e-3).s_pos
    g = pid.config.smpid_position
    # x: clamped, integral 0 -> s = kp e_max; y, z: 3 steps of integration
    assert s[0] == pytest.approx(g.kp[0] * 0.5, rel=1e-12)
    assert s[1] == pytest.approx(g.kp[1] * 0.1 + g.ki[1] * 3 * 0.1 * 1e-3, rel=1e-9)


def test_thrust_limit_freezes_adaptation_from_the_next_step_in_underactuated_only():
    for variant, frozen in (("underactuated", True), ("full", False)):
        cfg = dataclasses.replace(default_config("cngftsm", variant), thrust_max_n=20.0,
                                  position_error_limit_m=0.0)
        ctl = UamController(cfg)
        st, ref = _state(), _ref(pos=(0.05, -0.05, 0.3))
        o1 = ctl.step(0.0, st, ref, 1e-3)
        assert o1.limited and o1.thrust_n == pytest.approx(20.0)
        W1 = ctl.W_pos.copy()
        assert np.all(W1 != 0.0)                 # the first step adapted (flag not yet set)
        ctl.step(0.0, st, ref, 1e-3)
        assert np.array_equal(ctl.W_pos, W1) == frozen
    cfg = dataclasses.replace(default_config("smpid", "underactuated"), thrust_max_n=20.0,
                              position_error_limit_m=0.0)
    ctl = UamController(cfg)
    st, ref = _state(), _ref(pos=(0.05, -0.05, 0.3))
    s1 = ctl.step(0.0, st, ref, 1e-3).s_pos
    s2 = ctl.step(0.0, st, ref, 1e-3).s_pos      # integral from step 1 only
    s3 = ctl.step(0.0, st, ref, 1e-3).s_pos      # frozen: same as step 2
    ki = np.array(cfg.smpid_position.ki)
    np.testing.assert_allclose(s2 - s1, ki * ref.pos_m * 1e-3, rtol=1e-9)
    np.testing.assert_allclose(s3, s2, rtol=1e-12)


def test_adapt_false_freezes_weights_and_integrals():
    ctl = UamController(default_config("cngftsm", "full"))
    ctl.step(0.0, _state(**STATE38), _ref(pos=(0.2, 0.0, 0.0)), 1e-3, adapt=False)
    assert np.all(ctl.W_pos == 0.0) and np.all(ctl.W_att == 0.0)


# ------------------------------------------------------------------ Eq. (20)-(23) limits
def _lim(F, tilt_deg=35.0, tmin=1.0, tmax=80.0, yaw=0.0):
    R = np.empty((3, 3))
    Fl = np.empty(3)
    T, lim = K.desired_attitude_kernel(np.array(F, float), yaw, math.radians(tilt_deg), tmin,
                                       tmax, R, Fl)
    return T, bool(lim > 0.5), Fl, R


def test_extraction_tilt_limit_closed_form():
    T, lim, Fl, R = _lim([10.0, 0.0, 10.0])
    np.testing.assert_allclose(Fl, [10.0 * math.tan(math.radians(35)), 0.0, 10.0], rtol=1e-12)
    assert lim and T == pytest.approx(np.linalg.norm(Fl), rel=1e-12)
    np.testing.assert_allclose(R[:, 2], Fl / T, rtol=1e-12)
    assert math.degrees(math.acos(R[2, 2])) == pytest.approx(35.0, rel=1e-9)
    T, lim, Fl, _ = _lim([3.0, -4.0, 10.0], tilt_deg=20.0)   # direction of F_h kept
    fh = 10.0 * math.tan(math.radians(20))
    np.testing.assert_allclose(Fl, [0.6 * fh, -0.8 * fh, 10.0], rtol=1e-12)
    T, lim, Fl, _ = _lim([3.0, -4.0, 10.0])                 # inside every limit: untouched
    assert not lim and T == pytest.approx(math.sqrt(125.0))
    np.testing.assert_allclose(Fl, [3.0, -4.0, 10.0])


def test_extraction_downward_force_is_raised_to_tmin_cos_tilt():
    T, lim, Fl, _ = _lim([0.3, 0.4, -5.0], tmin=2.0)
    fz = 2.0 * math.cos(math.radians(35))
    assert lim and Fl[2] == pytest.approx(fz, rel=1e-12)
    np.testing.assert_allclose(Fl[:2], [0.3, 0.4], rtol=1e-12)    # 0.5 < fz tan(35) = 1.15
    T, lim, Fl, _ = _lim([0.0, 0.0, 0.0], tmin=0.0)              # zero force: 1e-6 floor
    assert lim and Fl[2] == pytest.approx(1e-6) and T == pytest.approx(1e-6)


def test_extraction_thrust_limit_keeps_vertical_then_horizontal():
    T, lim, Fl, _ = _lim([30.0, 0.0, 60.0], tilt_deg=80.0, tmax=65.0)
    assert lim and T == pytest.approx(65.0)
    np.testing.assert_allclose(Fl, [25.0, 0.0, 60.0], rtol=1e-12)
    T, lim, Fl, _ = _lim([10.0, 5.0, 90.0], tmax=80.0)            # vertical alone exceeds
    np.testing.assert_allclose(Fl, [0.0, 0.0, 80.0])
    assert lim and T == pytest.approx(80.0)
    T, lim, Fl, _ = _lim([0.0, 0.0, 79.0], tmax=80.0)
    assert not lim and T == pytest.approx(79.0)


def test_extraction_heading_is_the_commanded_yaw_when_tilted():
    for yaw in (0.4, -2.5):
        _, _, Fl, R = _lim([4.0, -3.0, 20.0], yaw=yaw)
        # x_b lies in the vertical plane of x* = (cos yaw, sin yaw, 0): heading exact
        assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


# ------------------------------------------------------------------ command filter
def test_command_filter_is_a_critically_damped_second_order_step_response():
    ctl = UamController(default_config("ngftsm", "full"))
    st = _state()
    ctl.step(0.0, st, _ref(), 1e-3)                    # filter starts level
    ref = _ref(pos=(0.5, 0.0, 0.0))                    # constant Phi_d: a pitch step
    wn, dt = ctl.config.cmd_filter_wn_rad_s, 1e-3
    outs = [ctl.step(0.0, st, ref, dt) for _ in range(60)]
    theta = outs[0].euler_d_rad[1]
    assert theta > 0.1
    x = v = 0.0                                        # the discrete filter: one sub-step
    for n in range(60):                                # per 1 ms (h <= 0.2 / wn), v first
        a = wn * wn * (theta - x) - 2.0 * ctl.config.cmd_filter_zeta * wn * v
        v += dt * a
        x += dt * v
        assert outs[n].euler_d_filtered_rad[1] == pytest.approx(x, rel=1e-9)
    for n in (20, 60):                                 # and it is the continuous response
        t = n * dt
        want = theta * (1.0 - (1.0 + wn * t) * math.exp(-wn * t))
        assert outs[n - 1].euler_d_filtered_rad[1] == pytest.approx(want, rel=0.08)


# ------------------------------------------------------------------ COM reference
def test_com_reference_matches_the_model_com_and_its_rates():
    """Underactuated: e = p_d + R r_b(phi_ref) - c; with the reference on the vehicle's own
    pose and arm motion, e = 0 and s = edot = 0 (r_b and its rate agree with com_kernel),
    and tau_p = m_tot (R rddot_b + g e3) (the arm's acceleration fed forward)."""
    cfg = default_config("ngftsm", "underactuated")
    ctl = UamController(cfg)
    arm, rate, acc = (0.5, -0.3), (0.4, -0.2), (0.3, 0.5)
    st = _state(pos=(1.0, 2.0, 3.0), arm=arm, arm_rate=rate)
    out = ctl.step(0.0, st, _ref(pos=(1.0, 2.0, 3.0), arm=arm, arm_rate=rate, arm_acc=acc), 1e-3)
    np.testing.assert_allclose(out.e_pos_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.s_pos, 0.0, atol=1e-12)
    # r_b'' by central differences of com_kernel's r_b along phi(t) = phi + rate t + acc t^2/2
    model = UamModel(P)
    hdt = 1e-4

    def rb(t):
        a = np.array(arm) + np.array(rate) * t + 0.5 * np.array(acc) * t * t
        return model.com(np.r_[0, 0, 0, 0, 0, 0, a], np.zeros(8))[2]

    rdd = (rb(hdt) - 2 * rb(0.0) + rb(-hdt)) / hdt ** 2
    np.testing.assert_allclose(out.tau_p_n, MT * (rdd + [0, 0, G0]), rtol=1e-5, atol=1e-6)
    assert np.linalg.norm(rdd) > 0.01


def test_com_reference_with_a_mount_offset_and_a_tilted_yawed_body():
    """c = p + R(Phi) r_b with every component of r_b nonzero (mount offset in y): the
    controller's COM reference (its own R and r_b) must agree with the model's com_kernel."""
    params = P.replace(arm_mount_offset_m=(0.03, 0.04, -0.02))
    cfg = default_config("ngftsm", "underactuated")
    ctl = UamController(cfg, params)
    st = _state(pos=(0.5, -0.2, 1.0), eul=(0.3, -0.25, 1.1), arm=(0.4, -0.3))
    out = ctl.step(0.0, st, _ref(pos=(0.5, -0.2, 1.0), yaw=1.1, arm=(0.4, -0.3)), 1e-3)
    np.testing.assert_allclose(out.e_pos_m, 0.0, atol=1e-12)
    c, _, rb = UamModel(params).com(np.r_[st.pos_m, st.euler_rad, st.arm_rad], np.zeros(8))
    assert np.all(np.abs(rb) > 1e-3) and np.linalg.norm(c - st.pos_m) > 0.05


# ------------------------------------------------------------------ Table 2 defaults
def test_full_defaults_are_table_2():
    c = default_config("cngftsm", "full")
    for loop in (c.position, c.attitude):
        assert loop.alpha == (50.0,) * 3 and loop.beta == (400.0,) * 3
        assert loop.lam == (20.0,) * 3 and loop.eta == (0.01,) * 3
        assert (loop.k, loop.mu, loop.nu, loop.boundary_layer) == (1, 5, 3, 0.0)
    assert c.rbf_position == RbfGains(delta=0.01)
    assert c.rbf_attitude.delta == 15.0 and c.rbf_position.width == 5.0
    assert c.rbf_position.centers_e == (-1.0, -0.5, 0.0, 0.5, 1.0) == c.rbf_position.centers_edot
    assert (c.max_tilt_deg, c.thrust_min_n, c.thrust_max_n) == (35.0, 1.0, 80.0)
    assert (c.cmd_filter_wn_rad_s, c.cmd_filter_zeta, c.position_error_limit_m) == (60.0, 1.0, 0.0)


# ------------------------------------------------------------------ preload, thrust model
def test_preload_weights_reproduce_the_estimate_at_zero_error_within_the_bound():
    ctl = UamController(default_config("cngftsm", "underactuated"))
    assert ctl.preload_disturbance([0.5, -1.0, 2.0])
    h0 = _h(0.0, 0.0, ctl.config)
    np.testing.assert_allclose(ctl.W_pos @ h0, [0.5, -1.0, 2.0], rtol=1e-12)
    w_max = ctl.config.rbf_position.w_max
    big = 10.0 * w_max                                   # beyond the weight bound
    assert ctl.preload_disturbance([big, 0.0, -big])
    for i in (0, 2):
        assert np.linalg.norm(ctl.W_pos[i]) == pytest.approx(w_max, rel=1e-12)
        np.testing.assert_allclose(ctl.W_pos[i] / np.linalg.norm(ctl.W_pos[i]),
                                   np.sign(ctl.W_pos[i] @ h0) * h0 / np.linalg.norm(h0), rtol=1e-12)
    assert np.sign(ctl.W_pos[0] @ h0) == 1.0 and np.sign(ctl.W_pos[2] @ h0) == -1.0
    np.testing.assert_array_equal(ctl.W_pos[1], 0.0)


def test_thrust_model_factor_range_is_inclusive_0_to_1():
    from uam_offboard.control.thrust import ThrustModel

    for ok in (0.0, 1.0):
        assert ThrustModel(thr_mdl_fac=ok).thr_mdl_fac == ok
    for bad in (-0.01, 1.01):
        with pytest.raises(ValueError, match="thr_mdl_fac"):
            ThrustModel(thr_mdl_fac=bad)
    with pytest.raises(ValueError, match="mass_kg"):
        ThrustModel(mass_kg=0.0)


def test_thrust_model_accepts_a_light_vehicle():
    from uam_offboard.control.thrust import ThrustModel

    tm = ThrustModel(mass_kg=0.5, hover_thrust_norm=0.5)
    assert tm.max_thrust_n == pytest.approx(0.5 * 9.81 / 0.5)


def test_step_takes_its_arguments_by_keyword_as_the_app_may_call_it():
    ctl = UamController(default_config("cngftsm", "underactuated"))
    out = ctl.step(t_s=0.0, state=_state(), ref=_ref(pos=(0.0, 0.0, 0.1)), dt_s=1e-3,
                   adapt=False, state_age_s=0.0, max_state_age_s=0.1)
    assert out.valid and np.all(ctl.W_pos == 0.0)
    assert not ctl.step(0.0, _state(), _ref(), 1e-3, state_age_s=0.2, max_state_age_s=0.1).valid


def test_default_reference_is_hover_at_the_origin():
    r = _ref()
    default = Reference()
    for f in ("pos_m", "vel_m_s", "acc_m_s2", "arm_rad", "arm_rate_rad_s", "arm_acc_rad_s2"):
        np.testing.assert_array_equal(getattr(default, f), getattr(r, f))
    assert default.yaw_rad == 0.0 and default.yaw_rate_rad_s == 0.0


def test_smpid_preload_without_integral_touches_only_the_integrators():
    cfg = dataclasses.replace(default_config("smpid", "underactuated"),
                              smpid_position=SmpidGains(ki=(0.0, 0.0, 0.0)))
    ctl = UamController(cfg)
    ctl.step(0.0, _state(), _ref(pos=(0.0, 0.0, 0.1)), 1e-3)
    before = ctl.state.copy()
    assert not ctl.preload_disturbance([0.5, -0.5, 1.0])
    np.testing.assert_array_equal(ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3], 0.0)
    rest = np.ones(ctl.state.shape, bool)
    rest[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3] = False
    np.testing.assert_array_equal(ctl.state[rest], before[rest])
    assert ctl.state[K.STATE.filt_init] == 1.0


def test_attitude_plugin_adapts_only_above_5_percent_thrust():
    from uam_offboard.control.attitude import NgftsmAttitude

    x = np.zeros(16)
    x[3] = 0.2                                            # rolled: an attitude error
    q_sp = np.array([1.0, 0.0, 0.0, 0.0])
    for thrust, adapts in ((0.05, False), (0.0501, True)):
        att = NgftsmAttitude(P, default_config("cngftsm", "underactuated"))
        att(0.0, x, q_sp, thrust)
        assert bool(np.any(att.W != 0.0)) == adapts, thrust


def test_desired_attitude_from_force_rejects_bad_shapes():
    from uam_offboard.control import desired_attitude_from_force

    for bad in ([1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [[1.0, 2.0, 3.0]]):
        with pytest.raises(ValueError, match="force_n"):
            desired_attitude_from_force(bad, 0.0)
    with pytest.raises(ValueError):
        desired_attitude_from_force([0.0, 0.0, 1.0], math.nan)


def test_smpid_preload_solves_k_s_plus_eps_sgn_s_for_the_integrator():
    pid = SmpidGains(kp=(10.0,) * 3, ki=(4.0,) * 3, k=(0.5,) * 3, eps=(0.2,) * 3, i_max=100.0,
                     boundary_layer=0.0)
    ctl = UamController(dataclasses.replace(default_config("smpid", "full"), smpid_position=pid))
    f = np.array([1.0, -2.0, 0.1])                 # |f| > eps, and one inside eps
    assert ctl.preload_disturbance(f)
    integ = ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3]
    s = -(f[:2] + np.copysign(0.2, -f[:2])) / 0.5
    np.testing.assert_allclose(integ[:2], s / 4.0, rtol=1e-12)
    assert integ[2] == 0.0                          # sgn(s) alone holds it: s -> 0


def test_position_only_mode_keeps_thrust_and_zeroes_the_attitude_outputs():
    ctl = UamController(default_config("cngftsm", "underactuated"), attitude_loop=False)
    ctl.out[:] = -7.0                                  # whatever the buffer held before
    out = ctl.step(0.0, _state(**STATE38), _ref(pos=(0.2, 0.1, 0.3), yaw=0.3), 1e-3)
    assert out.valid and out.thrust_n == pytest.approx(np.linalg.norm(out.force_limited_nwu_n))
    for name in ("torque_b_flu_nm", "tau_phi_euler_nm", "s_att_rad_s", "e_att_zyx_rad", "f_hat_att_rad_s2"):
        np.testing.assert_array_equal(getattr(out, name), 0.0)
    np.testing.assert_allclose(out.euler_d_filtered_zyx_rad, out.euler_d_zyx_rad, atol=1e-12)
    full = UamController(default_config("cngftsm", "underactuated"))
    o2 = full.step(0.0, _state(**STATE38), _ref(pos=(0.2, 0.1, 0.3), yaw=0.3), 1e-3)
    np.testing.assert_allclose(out.tau_p_nwu_n, o2.tau_p_nwu_n, rtol=1e-12)


def test_led_attitude_is_phi_d_plus_lead_times_the_filter_rate():
    ctl = UamController(default_config("cngftsm", "underactuated"))
    st = _state()
    ctl.step(0.0, st, _ref(), 4e-3)
    out = ctl.step(0.0, st, _ref(pos=(0.3, -0.2, 0.0)), 4e-3)    # a step: the filter moves
    rate = ctl.state[K.STATE.filt_rate_zyx_rad_s:K.STATE.filt_rate_zyx_rad_s + 3].copy()
    assert np.linalg.norm(rate) > 0.1
    np.testing.assert_allclose(ctl.led_attitude(0.05, 80.0), np.asarray(out.euler_d_rad) + 0.05 * rate,
                               rtol=1e-12)
    np.testing.assert_allclose(ctl.led_attitude(0.0, 80.0), out.euler_d_rad)
    led = ctl.led_attitude(0.05, 1.0)                 # tilt bound: roll and pitch scaled
    assert math.cos(led[0]) * math.cos(led[1]) == pytest.approx(math.cos(math.radians(1.0)), abs=1e-9)


def test_smpid_preload_without_reaching_gain_cannot_hold_a_force_beyond_eps():
    pid = SmpidGains(k=(0.0,) * 3, eps=(0.2,) * 3, boundary_layer=0.0)
    ctl = UamController(dataclasses.replace(default_config("smpid", "full"), smpid_position=pid))
    ctl.step(0.0, _state(), _ref(pos=(0.0, 0.0, 0.1)), 1e-3)     # filter started: state != 0
    before = ctl.state.copy()
    assert not ctl.preload_disturbance([1.0, 0.1, -1.0])          # x, z: no integrator value
    sl = slice(K.STATE.int_pos_m_s, K.STATE.int_pos_m_s + 3)
    np.testing.assert_array_equal(ctl.state[sl], 0.0)
    rest = np.ones(ctl.state.shape, bool)
    rest[sl] = False
    np.testing.assert_array_equal(ctl.state[rest], before[rest])
    assert ctl.state[K.STATE.filt_init] == 1.0


def test_attitude_step_rejects_a_non_finite_target_on_any_axis():
    cfg = default_config("cngftsm", "underactuated")
    g = K_pack(cfg)
    centers = np.array([cfg.rbf_attitude.centers_e, cfg.rbf_attitude.centers_edot])
    for axis in range(3):
        W = np.zeros((3, centers.shape[1]))
        st = np.zeros(K.N_STATE)
        out = np.zeros(K.N_OUT)
        eul = np.array([0.1, -0.1, 0.2])
        eul[axis] = math.nan
        x = np.zeros(16)
        x[3] = 0.3
        assert not K.attitude_step(0.0, 1e-3, x[0:8], x[8:16], eul, P.as_vector(), g, centers,
                                   W, st, True, out)
        assert out[K.OUT.valid] == 0.0 and np.all(W == 0.0) and np.all(st == 0.0)


def test_use_com_false_controls_the_body_point():
    cfg = dataclasses.replace(default_config("ngftsm", "underactuated"), use_com=False)
    st = _state(arm=(0.5, -0.3), arm_rate=(0.8, -0.4))
    out = UamController(cfg).step(0.0, st, _ref(pos=(0.1, -0.05, 0.2)), 1e-3)
    np.testing.assert_allclose(out.e_pos_m, [0.1, -0.05, 0.2], rtol=1e-12)
    com = UamController(default_config("ngftsm", "underactuated")).step(
        0.0, st, _ref(pos=(0.1, -0.05, 0.2)), 1e-3)
    # the COM reference is built from the state's joints, so its error is Eq. (16)'s too
    # (tests/unit/test_control_armref.py); the COM law differs in the arm's fed-forward
    # reaction m_tot R rddot_b (the centripetal terms of the moving arm)
    np.testing.assert_allclose(com.e_pos_m, out.e_pos_m, atol=1e-12)
    assert np.abs(com.tau_p_n - out.tau_p_n).max() > 1e-3


def test_disturbance_is_zero_outside_0_30_s_and_fills_every_entry():
    from uam_offboard.model.disturbances import paper_disturbance, paper_disturbance_into

    out = np.full(8, 7.0)
    paper_disturbance_into(31.0, out)
    np.testing.assert_array_equal(out, 0.0)
    out[:] = 7.0
    paper_disturbance_into(3.0, out)
    np.testing.assert_array_equal(out[6:8], 0.0)
    np.testing.assert_array_equal(paper_disturbance(-0.01), 0.0)
    assert np.all(paper_disturbance(0.0)[0:3] == 5.0)
    assert np.any(paper_disturbance(30.0) != 0.0)


def test_plant_inputs_and_the_underactuated_generalised_force():
    from uam_offboard.model.plant import Plant, _gen_force

    assert Plant(P, actuation="underactuated").n_inputs == 6
    assert Plant(P, actuation="full").n_inputs == 8
    x = np.zeros(16)
    x[3], x[4], x[5] = 0.3, -0.2, 0.5
    u = np.array([20.0, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 0.0])
    tau = np.empty(8)
    _gen_force(x, u, np.zeros(8), 0, tau)
    from uam_offboard.rotations import euler_zyx_to_R
    R = euler_zyx_to_R(0.3, -0.2, 0.5)
    np.testing.assert_allclose(tau[0:3], 20.0 * R[:, 2], rtol=1e-12)
    Q = euler_rates_matrix_Q(0.3, -0.2)
    np.testing.assert_allclose(tau[3:6], Q.T @ u[1:4], rtol=1e-12)


def test_smpid_preload_inside_the_boundary_layer_is_linear():
    pid = SmpidGains(kp=(10.0,) * 3, ki=(4.0,) * 3, k=(2.0,) * 3, eps=(0.5,) * 3, i_max=100.0,
                     boundary_layer=0.1)
    ctl = UamController(dataclasses.replace(default_config("smpid", "full"), smpid_position=pid))
    f = np.array([0.35, -3.0, 7.5])               # (k + eps/bl) bl = 0.7: x inside, y, z beyond
    assert ctl.preload_disturbance(f)
    integ = ctl.state[K.STATE.int_pos_m_s:K.STATE.int_pos_m_s + 3]
    assert integ[0] == pytest.approx(-0.35 / (2.0 + 0.5 / 0.1) / 4.0, rel=1e-12)
    assert integ[1] == pytest.approx(-(-3.0 + 0.5) / 2.0 / 4.0, rel=1e-12)
    assert integ[2] == pytest.approx(-(7.5 - 0.5) / 2.0 / 4.0, rel=1e-12)


def test_only_smpid_integrates_the_attitude_error():
    for name in ("cngftsm", "ngftsm", "sm", "smpid"):
        ctl = UamController(default_config(name, "full"))
        for _ in range(2):
            ctl.step(0.0, _state(**STATE38), _ref(pos=(0.1, 0.0, 0.0)), 1e-3)
        integ = ctl.state[K.STATE.int_att_rad_s:K.STATE.int_att_rad_s + 3]
        assert np.any(integ != 0.0) == (name == "smpid"), name


def test_extraction_fallback_at_a_90_deg_roll_is_the_printed_eq_21():
    T, lim, Fl, R = _lim([0.0, 1e6, 0.0], tilt_deg=90.0, tmin=0.0, tmax=1e7)
    # z_b ~ +y: y_b = z* x x* / ||.|| = -z, x_b = y_b x z_b = +x (Eq. 21 with x* = [1, 0, 0])
    np.testing.assert_allclose(R, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
