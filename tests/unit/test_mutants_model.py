"""Closed-form expectations written for the survivors of tools/mutation.py in model/
(issue 15 item 6; docs/mutation.md lists each survivor and the test that kills it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.model import UamModel, UamParams
from uam_offboard.model.plant import PAPER_SWING, Plant, _arm_accel, _gen_force
from uam_offboard.rotations import euler_rates_matrix_Q, euler_zyx_to_R

P = UamParams.paper()


def test_paper_swing_is_section_5():
    """Section 5: phi1 = sin(0.5 t) in [-pi/3, pi/3], phi2 = cos(0.5 t) in [-pi/6, pi/6]."""
    assert (PAPER_SWING.amp1_rad, PAPER_SWING.omega1_rad_s, PAPER_SWING.clip1_rad) == \
        (1.0, 0.5, math.pi / 3)
    assert (PAPER_SWING.amp2_rad, PAPER_SWING.omega2_rad_s, PAPER_SWING.clip2_rad) == \
        (1.0, 0.5, math.pi / 6)
    pl = Plant(P, arm="swing")
    a, ad, add = pl.arm_profile(3.0)                  # both joints inside their clips
    np.testing.assert_allclose(a, [math.sin(1.5), math.cos(1.5)], rtol=1e-14)
    np.testing.assert_allclose(ad, [0.5 * math.cos(1.5), -0.5 * math.sin(1.5)], rtol=1e-14)
    np.testing.assert_allclose(add, [-0.25 * math.sin(1.5), -0.25 * math.cos(1.5)], rtol=1e-14)
    a, ad, add = pl.arm_profile(0.0)                  # phi2 = cos(0) = 1 > pi/6: held at the clip
    assert a[1] == math.pi / 6 and ad[1] == 0.0 and add[1] == 0.0


def test_arm_servo_is_a_second_order_lag():
    """The servo arm mode: phi'' = wn^2 (phi_cmd - phi) - 2 zeta wn phi' per joint."""
    wn, z = 9.0, 0.7
    pl = Plant(P, arm="servo", servo_wn_rad_s=wn, servo_zeta=z)
    x = np.zeros(16)
    x[6:8] = (0.2, -0.3)
    x[14:16] = (0.5, -0.8)
    cmd = np.array([0.6, 0.1])
    qa = np.empty(2)
    _arm_accel(0.0, x, 2, pl.arm_prm, cmd, qa, -1.0)
    np.testing.assert_allclose(qa, wn * wn * (cmd - x[6:8]) - 2.0 * z * wn * x[14:16], rtol=1e-14)
    # and the plant integrates it: one 1 ms step moves the joints by ~ phi' dt + phi'' dt^2 / 2
    y = pl.step(0.0, x, pl.hover_input(x), arm_cmd_rad=cmd)
    np.testing.assert_allclose(y[14:16], x[14:16] + 1e-3 * qa, rtol=2e-2)


def test_underactuated_generalised_force_passes_the_arm_torques():
    """Underactuated input u = [T, tau_b (3), tau_arm (2)]: the joints get tau_arm as is,
    the body T R_b e3 and Q^T tau_b (Eq. 2), plus the external force."""
    x = np.zeros(16)
    x[3:6] = (0.3, -0.2, 0.5)
    u = np.array([20.0, 0.1, -0.2, 0.3, 0.7, -0.9, 0.0, 0.0])
    ext = np.arange(1.0, 9.0)
    tau = np.empty(8)
    _gen_force(x, u, ext, 0, tau)
    np.testing.assert_allclose(tau[6:8], u[4:6] + ext[6:8], rtol=1e-14)
    np.testing.assert_allclose(tau[0:3], 20.0 * euler_zyx_to_R(0.3, -0.2, 0.5)[:, 2] + ext[0:3],
                               rtol=1e-12)
    np.testing.assert_allclose(tau[3:6], euler_rates_matrix_Q(0.3, -0.2).T @ u[1:4] + ext[3:6],
                               rtol=1e-12)
    _gen_force(x, np.arange(10.0, 18.0), ext, 1, tau)           # full: u is tau itself
    np.testing.assert_allclose(tau, np.arange(10.0, 18.0) + ext, rtol=1e-14)


@pytest.mark.parametrize("actuation", ["underactuated", "full"])
def test_hover_input_balances_gravity_at_a_tilted_pose(actuation):
    """hover_input: the generalised force equals G(q) on the attitude and the arm (Eq. 11 at
    rest); underactuated, the body torques solve tau_Phi = Q^T tau_b (Eq. 2) at the pose's
    own roll and pitch."""
    pl = Plant(P, actuation=actuation, arm="servo", arm_fixed_rad=(0.4, -0.3))
    x = pl.initial_state(pos_m=(0.5, -1.0, 2.0), euler_rad=(0.25, -0.15, 0.6))
    _, _, G = UamModel(P).mcg(x[0:8], np.zeros(8))
    u = pl.hover_input(x)
    tau = np.empty(8)
    _gen_force(x, np.r_[u, np.zeros(8 - u.size)], np.zeros(8), 0 if actuation == "underactuated" else 1, tau)
    np.testing.assert_allclose(tau[3:8], G[3:8], rtol=1e-10, atol=1e-12)
    if actuation == "full":
        np.testing.assert_allclose(tau, G, rtol=1e-12)


@pytest.mark.parametrize("shape_q, shape_qd", [((4, 7), (4, 7)), ((4, 9), (4, 9)), ((8,), (8,)),
                                               ((4, 8), (3, 8)), ((3, 8), (4, 8))])
def test_batched_model_refuses_anything_but_two_n_by_8_arrays(shape_q, shape_qd):
    """q, qdot of the 8-DoF model (Eq. 11) in batches: (N, 8) and (N, 8), nothing else."""
    with pytest.raises(ValueError, match=r"\(N, 8\)"):
        UamModel(P).mcg_batch(np.zeros(shape_q), np.zeros(shape_qd))
    M, C, G = UamModel(P).mcg_batch(np.zeros((2, 8)), np.zeros((2, 8)))
    assert M.shape == (2, 8, 8) and C.shape == (2, 8, 8) and G.shape == (2, 8)


def test_mcg_kernel_returns_the_8_dof_model_of_eq_11():
    from uam_offboard.model.dynamics import mcg_kernel

    q = np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.4, 0.5, -0.3])
    qd = np.array([0.3, 0.1, -0.2, 0.1, 0.2, -0.3, 0.4, 0.2])
    M, C, G = mcg_kernel(q, qd, P.as_vector())
    assert M.shape == (8, 8) and C.shape == (8, 8) and G.shape == (8,)
    Mw, Cw, Gw = UamModel(P).mcg(q, qd)
    np.testing.assert_allclose(M, Mw, rtol=1e-14)
    np.testing.assert_allclose(C, Cw, rtol=1e-14)
    np.testing.assert_allclose(G, Gw, rtol=1e-14)


@pytest.mark.parametrize("f", [0.0, 0.3, 1.0])
def test_thrust_curve_is_px4_thr_mdl_fac_and_its_inverse(f):
    """PX4 THR_MDL_FAC: rel_thrust = f u^2 + (1 - f) u, u clipped to [0, 1]; the inverse
    is the positive root of f u^2 + (1 - f) u - rel = 0."""
    from uam_offboard.model.propulsion import rel_thrust, thrust_norm_from_rel

    for u in (0.0, 0.2, 0.55, 1.0):
        assert rel_thrust(u, f) == pytest.approx(f * u * u + (1 - f) * u, rel=1e-14, abs=1e-15)
        assert thrust_norm_from_rel(f * u * u + (1 - f) * u, f) == pytest.approx(u, rel=1e-12,
                                                                                 abs=1e-15)
    assert rel_thrust(1.7, f) == 1.0 and rel_thrust(-0.3, f) == 0.0
    assert thrust_norm_from_rel(1.5, f) == pytest.approx(1.0) and thrust_norm_from_rel(-1.0, f) == 0.0


def test_fixed_arm_stays_at_its_command():
    """arm="fixed": the joints are held where they are commanded (no swing, no events)."""
    pl = Plant(P, actuation="full", arm="fixed", arm_fixed_rad=(0.4, -0.2))
    x = pl.initial_state()
    for k in range(5):
        x = pl.step(k * 1e-3, x, pl.hover_input(x))
    np.testing.assert_array_equal(x[6:8], [0.4, -0.2])
    np.testing.assert_array_equal(x[14:16], 0.0)
    assert pl.events == 0


@pytest.mark.parametrize("nq, nqd", [(7, 8), (9, 8), (8, 7), (8, 9)])
def test_model_refuses_a_state_that_is_not_8_dof(nq, nqd):
    """q = [p, Phi, phi] and qdot have exactly 8 entries (Eq. 11)."""
    with pytest.raises(ValueError):
        UamModel(P).mcg(np.zeros(nq), np.zeros(nqd))


def test_coriolis_matrix_has_no_translational_velocity_columns():
    """M(q) does not depend on the position p, and the model's C (Christoffel form of
    Eq. 11) has C[:, p] = 0 at every state: a term C_{i,p} pdot is zero in Eq. (19) and
    (25). (docs/mutation.md leans on this to call a mutant of such a term equivalent.)"""
    rng = np.random.default_rng(7)
    m = UamModel(P)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, 8)
        qd = rng.uniform(-2.0, 2.0, 8)
        _, C, _ = m.mcg(q, qd)
        np.testing.assert_array_equal(C[:, 0:3], 0.0)
        assert np.abs(C[:, 3:8]).max() > 1e-3


@pytest.mark.parametrize("key, value", [("motor_time_constant_s", -0.01), ("thr_mdl_fac", -0.1),
                                        ("thr_mdl_fac", 1.1), ("hover_thrust_norm", 0.0),
                                        ("hover_thrust_norm", 1.0), ("max_tilt_deg", 90.0),
                                        ("min_thrust_norm", -0.1), ("max_thrust_norm", 1.1)])
def test_propulsion_refuses_physically_impossible_values(key, value):
    """A negative motor lag, THR_MDL_FAC outside PX4's [0, 1] (the curve f u^2 + (1 - f) u
    leaves [0, 1]), a hover thrust of 0 or of full thrust, a 90 deg tilt, thrust outside
    [0, 1]: refused with the key named."""
    from uam_offboard.errors import ConfigError
    from uam_offboard.model.propulsion import PropulsionParams

    with pytest.raises(ConfigError, match=key):
        PropulsionParams.from_mapping({key: value})
    PropulsionParams.from_mapping({"thr_mdl_fac": 1.0, "motor_time_constant_s": 0.0})
