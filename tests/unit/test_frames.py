"""The one NED/FRD <-> z-up conversion (frames.py) and the rotation helpers, pinned."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard import frames
from uam_offboard.rotations import (
    R_to_euler_zyx,
    R_to_quat,
    euler_zyx_to_quat,
    euler_zyx_to_R,
    quat_mul,
    quat_to_euler_zyx,
    quat_to_R,
)


def random_euler(rng):
    return rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)


def test_world_vectors_ned_to_nwu():
    # north stays north, east becomes -west, down becomes -up
    np.testing.assert_array_equal(frames.ned_to_zup([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    v = np.array([0.3, -0.7, 5.0])
    np.testing.assert_array_equal(frames.zup_to_ned(frames.ned_to_zup(v)), v)


def test_quaternion_and_matrix_conversions_agree():
    rng = np.random.default_rng(0)
    for _ in range(200):
        r, p, y = random_euler(rng)
        q_ned = euler_zyx_to_quat(r, p, y)
        R_ned = quat_to_R(q_ned)
        np.testing.assert_allclose(R_ned, euler_zyx_to_R(r, p, y), atol=1e-12)
        q_zup = frames.quat_ned_to_zup(q_ned)
        np.testing.assert_allclose(quat_to_R(q_zup), frames.R_ned_to_zup(R_ned), atol=1e-12)
        np.testing.assert_allclose(frames.quat_zup_to_ned(q_zup), q_ned, atol=0)
        # Euler angles: roll kept, pitch and yaw negated
        rz, pz, yz = frames.euler_ned_to_zup(r, p, y)
        np.testing.assert_allclose(quat_to_R(q_zup), euler_zyx_to_R(rz, pz, yz), atol=1e-12)
        # a body vector maps consistently: R_zup (S v) = S (R_ned v)
        v = rng.normal(size=3)
        np.testing.assert_allclose(frames.R_ned_to_zup(R_ned) @ frames.frd_to_flu(v),
                                   frames.ned_to_zup(R_ned @ v), atol=1e-12)


def test_thrust_direction_up_in_both_frames():
    # level vehicle: PX4 thrust along -z_FRD points up (-z_NED); the paper's along +z_FLU
    q_ned = euler_zyx_to_quat(0.0, 0.0, 0.7)
    up_ned = quat_to_R(q_ned) @ np.array([0.0, 0.0, -1.0])
    up_zup = quat_to_R(frames.quat_ned_to_zup(q_ned)) @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(up_ned, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(frames.ned_to_zup(up_ned), up_zup, atol=1e-12)


def test_heading_east_is_yaw_minus_90_deg_in_nwu():
    _, _, yaw_zup = frames.euler_ned_to_zup(0.0, 0.0, math.pi / 2)  # facing east in NED
    assert yaw_zup == pytest.approx(-math.pi / 2)


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = random_euler(rng)
        R = euler_zyx_to_R(*e)
        np.testing.assert_allclose(R_to_euler_zyx(R), e, atol=1e-9)
        q = R_to_quat(R)
        assert q[0] >= 0
        np.testing.assert_allclose(quat_to_R(q), R, atol=1e-12)
        np.testing.assert_allclose(quat_to_euler_zyx(q), e, atol=1e-9)
    a, b = euler_zyx_to_quat(0.1, 0.2, 0.3), euler_zyx_to_quat(-0.3, 0.1, 1.0)
    np.testing.assert_allclose(quat_to_R(quat_mul(a, b)), quat_to_R(a) @ quat_to_R(b), atol=1e-12)
