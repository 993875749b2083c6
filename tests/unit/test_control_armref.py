"""The COM reference is built from the state's joints (issue 13, the arm-lag fragility).

The underactuated law controls c = p + R r_b(phi) (docs/control.md). Its reference must use
the same joints as c: c_d = p_d + R_ref r_b(phi_state), so that e = c_d - c = p_d - p (Eq. 16)
whatever the arm does. With c_d = p_d + R_ref r_b(phi_ref) (the design before) a servo that
lags its reference leaves e = R (r_b(phi_ref) - r_b(phi)) with the body on p_d, i.e. the law
holds the body off p_d by that COM offset. Closed-form expectations, first step (the command
filter is not yet initialised, so R_ref = R(Phi) of the state).
"""

from __future__ import annotations

import numpy as np

from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.model import UamModel, UamParams
from uam_offboard.rotations import euler_zyx_to_R

P = UamParams.paper()
MT = P.total_mass_kg
G0 = P.gravity_m_s2
ARM_MEAS = (0.5, -0.3)          # where the lagging servo is
ARM_REF = (0.8, -0.05)          # where the mission wants it


def _state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), eul=(0.0, 0.0, 0.0), arm=ARM_MEAS,
           arm_rate=(0.0, 0.0)):
    return VehicleState(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                        euler_rad=np.array(eul, float), omega_b_rad_s=np.zeros(3),
                        arm_rad=np.array(arm, float), arm_rate_rad_s=np.array(arm_rate, float))


def _ref(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0, arm=ARM_REF, arm_rate=(0.0, 0.0),
         arm_acc=(0.0, 0.0)):
    return Reference(pos_m=np.array(pos, float), vel_m_s=np.array(vel, float),
                     acc_m_s2=np.zeros(3), yaw_rad=yaw, arm_rad=np.array(arm, float),
                     arm_rate_rad_s=np.array(arm_rate, float),
                     arm_acc_rad_s2=np.array(arm_acc, float))


def _rb(arm, params=P):
    """Body-frame COM offset r_b(phi) from the model (com_kernel)."""
    return UamModel(params).com(np.r_[np.zeros(6), np.asarray(arm, float)], np.zeros(8))[2]


def _step(state, ref, params=P, kind="ngftsm"):
    return UamController(default_config(kind, "underactuated"), params).step(0.0, state, ref, 1e-3)


def test_a_lagging_arm_leaves_no_position_error_with_the_body_on_p_d():
    """Body on p_d, arm lagging its reference: e = s = 0 (before: e = r_b(phi_ref) - r_b(phi))."""
    p_d = (1.0, -2.0, 3.0)
    out = _step(_state(pos=p_d), _ref(pos=p_d))
    before = _rb(ARM_REF) - _rb(ARM_MEAS)
    assert np.abs(before).max() > 5e-3              # the offset the old reference held (mm-scale)
    np.testing.assert_allclose(out.e_pos_nwu_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.s_pos_nwu_m_s, 0.0, atol=1e-12)
    # hover: the force is the weight alone, no correction towards the reference arm's COM
    np.testing.assert_allclose(out.tau_p_nwu_n, [0.0, 0.0, MT * G0], atol=1e-9)


def test_the_com_error_is_eq16_for_a_tilted_yawed_body_with_a_mount_offset():
    """e = p_d - p exactly (Eq. 16), whatever the joints, for every component of r_b nonzero."""
    params = P.replace(arm_mount_offset_m=(0.03, 0.04, -0.02))
    pos, p_d = np.array([0.5, -0.2, 1.0]), np.array([0.52, -0.23, 1.04])
    eul = (0.3, -0.25, 1.1)
    out = _step(_state(pos=pos, eul=eul), _ref(pos=p_d, yaw=1.1), params)
    np.testing.assert_allclose(out.e_pos_nwu_m, p_d - pos, rtol=0, atol=1e-12)
    # the old reference's error for the same inputs differs by R (r_b(phi_ref) - r_b(phi))
    R = euler_zyx_to_R(*eul)
    old = p_d - pos + R @ (_rb(ARM_REF, params) - _rb(ARM_MEAS, params))
    assert np.abs(old - out.e_pos_nwu_m).max() > 5e-3


def test_the_com_rate_error_uses_the_measured_joint_rates():
    """No body rotation: edot = v_d - v exactly, with the arm moving at rates other than the
    reference's (the old reference added R (rdot_b(phi_ref, phidot_ref) - rdot_b(phi, phidot)))."""
    v, v_d = np.array([0.1, -0.2, 0.05]), np.array([0.15, -0.1, 0.0])
    out = _step(_state(vel=v, arm_rate=(0.4, -0.2)), _ref(vel=v_d, arm_rate=(1.0, 0.6)))
    np.testing.assert_allclose(out.edot_pos_nwu_m_s, v_d - v, rtol=0, atol=1e-12)


def test_the_feed_forward_is_the_measured_arm_with_the_reference_joint_acceleration():
    """e = edot = 0: tau_p = m_tot (R rddot_b + g e3), rddot_b along phi(t) = phi + phidot t +
    phiddot_ref t^2 / 2 with the state's phi, phidot (central differences of com_kernel)."""
    arm, rate, acc = np.array(ARM_MEAS), np.array([0.4, -0.2]), np.array([0.3, 0.5])
    out = _step(_state(arm=tuple(arm), arm_rate=tuple(rate)),
                _ref(arm_rate=(1.0, 0.6), arm_acc=tuple(acc)))
    np.testing.assert_allclose(out.e_pos_nwu_m, 0.0, atol=1e-12)
    hdt = 1e-4

    def rb(t):
        return _rb(arm + rate * t + 0.5 * acc * t * t)

    rdd = (rb(hdt) - 2 * rb(0.0) + rb(-hdt)) / hdt ** 2
    np.testing.assert_allclose(out.tau_p_nwu_n, MT * (rdd + [0, 0, G0]), rtol=1e-5, atol=1e-6)


def test_the_commanded_joint_fallback_is_the_design_before():
    """A vehicle without joint encoders flies the commanded joints as the state
    (flight/setpoint.py): state joints = reference joints, so c_d is the old p_d + R r_b(phi_ref)
    and the COM error is p_d + R r_b(phi_ref) - c."""
    pos, p_d = np.array([0.0, 0.0, 1.0]), np.array([0.02, -0.01, 1.03])
    out = _step(_state(pos=pos, arm=ARM_REF), _ref(pos=p_d))
    model = UamModel(P)
    c = model.com(np.r_[pos, np.zeros(3), ARM_REF], np.zeros(8))[0]
    np.testing.assert_allclose(out.e_pos_nwu_m, p_d + _rb(ARM_REF) - c, atol=1e-12)
