"""The paper's attitude loop as the simulator's optional inner loop (issue #5)."""

from __future__ import annotations

import math

import numpy as np

from uam_offboard.control.attitude import NgftsmAttitude
from uam_offboard.model import UamParams
from uam_offboard.rotations import euler_zyx_to_quat
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle


def test_ngftsm_attitude_loop_flies_the_sim_to_a_roll_setpoint():
    P = UamParams.paper()
    v = SimVehicle(P, PropulsionParams(), attitude_controller=NgftsmAttitude(P))
    v.reset(pos_ned_m=np.array([0.0, 0.0, -5.0]), yaw_rad=0.0)
    q = euler_zyx_to_quat(math.radians(10.0), 0.0, math.radians(20.0))
    roll = []
    for _ in range(2000):
        v.command_attitude(q, 0.5)
        v.step(1)
        roll.append(math.degrees(v.euler_ned_rad[0]))
    roll = np.array(roll)
    assert abs(roll[500:] - 10.0).max() < 1.0          # within 1 deg from 0.5 s
    assert abs(roll[-200:].mean() - 10.0) < 0.05        # no steady error
    assert abs(math.degrees(v.euler_ned_rad[2]) - 20.0) < 0.5


def test_invalid_setpoint_gives_zero_torque_and_keeps_state():
    ctl = NgftsmAttitude()
    x = np.zeros(16)
    ctl(0.0, x, np.array([1.0, 0.0, 0.0, 0.0]), 0.5)
    snap = ctl.state.copy()
    tau = ctl(0.004, x, np.array([np.nan, 0.0, 0.0, 0.0]), 0.5)
    np.testing.assert_array_equal(tau, 0.0)
    np.testing.assert_array_equal(ctl.state, snap)
