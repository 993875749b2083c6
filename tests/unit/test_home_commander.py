"""Home follows the estimate at arming, as PX4's Commander::arm -> HomePosition::setHomePosition.

With a biased estimate (gps_outdoor) the vehicle on the ground is not at the local origin in
its own estimate; PX4 puts home at the estimate, and MIS_TAKEOFF_ALT is above that home, in the
estimate's frame. The old sim kept home at the origin, so the takeoff ended at the wrong height
above the home the app had read from the same estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.sim.commander import Commander, mavlink
from uam_offboard.sim.endpoint import Home, Telemetry

ACC = mavlink.MAV_RESULT_ACCEPTED
BIASED_NED_M = np.array([0.3, -0.2, -0.7])     # the estimate on the ground: 0.7 m "up"


class EstimateVehicle:
    """The commander's view of a vehicle: its read-outs are the estimate."""

    def __init__(self, pos_ned_m):
        self.t_s = 0.0
        self.pos_ned_m = np.array(pos_ned_m, dtype=float)
        self.vel_ned_m_s = np.zeros(3)
        self.euler_ned_rad = np.zeros(3)
        self.q_ned_frd = np.array([1.0, 0.0, 0.0, 0.0])
        self.omega_frd_rad_s = np.zeros(3)
        self.landed = True
        self.last = None

    def command_idle(self):
        self.last = ("idle",)

    def command_position(self, pos, vel=None, yaw=None, max_speed=None):
        self.last = ("position", tuple(pos))

    def command_velocity(self, vel, yaw=None):
        self.last = ("velocity", tuple(vel))

    def command_attitude(self, q, thrust, rates=None):
        self.last = ("attitude",)

    def command_rates(self, rates, thrust):
        self.last = ("rates",)

    def command_arm(self, joints):
        pass


def acks(outs):
    return [o.msg.result for o in outs if isinstance(o.msg, mavlink.MAVLink_command_ack_message)]


def _arm(cmd, t_s=0.0):
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6,
                                   t_s)) == [ACC]


@pytest.fixture
def home():
    return Home(alt_m=488.0)


@pytest.fixture
def veh():
    return EstimateVehicle(BIASED_NED_M)


@pytest.fixture
def cmd(veh, home):
    return Commander(veh, home_alt_amsl_m=home.alt_m, home=home)


def test_home_is_the_estimate_at_arming(cmd, veh):
    veh.pos_ned_m = BIASED_NED_M + np.array([0.0, 0.0, 0.05])   # drifted before the arm
    _arm(cmd)
    assert cmd.home_ned_m == pytest.approx(BIASED_NED_M + [0.0, 0.0, 0.05])
    assert cmd.home_alt_amsl_m == pytest.approx(488.0 + 0.65)
    # later estimate drift in the air does not move home
    veh.pos_ned_m = np.array([1.0, 1.0, -2.0])
    veh.landed = False
    cmd.update(1.0)
    assert cmd.home_ned_m == pytest.approx(BIASED_NED_M + [0.0, 0.0, 0.05])


def test_home_position_message_reports_the_home_set_at_arming(cmd, veh, home):
    tel = Telemetry(veh, cmd, home=home, sysid=1)
    _arm(cmd)
    (msg,) = tel.build(mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5)
    assert (msg.x, msg.y, msg.z) == pytest.approx(tuple(BIASED_NED_M))
    assert msg.altitude == round((488.0 + 0.7) * 1e3)           # AMSL mm: origin alt - z
    assert (msg.latitude, msg.longitude) == home.to_global(BIASED_NED_M)[:2]
    assert home.to_local(msg.latitude * 1e-7, msg.longitude * 1e-7,
                         msg.altitude * 1e-3) == pytest.approx(BIASED_NED_M, abs=0.02)


def test_takeoff_climbs_mis_takeoff_alt_above_the_estimated_home_and_completes(cmd, veh):
    cmd.params.set("MIS_TAKEOFF_ALT", 1.8)
    _arm(cmd)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (math.nan,),
                                   0.1)) == [ACC]
    z_target = BIASED_NED_M[2] - 1.8
    assert veh.last[0] == "position" and veh.last[1] == pytest.approx(
        (BIASED_NED_M[0], BIASED_NED_M[1], z_target))
    veh.landed = False
    # 1.8 m above the origin is only 1.1 m above home: not done yet
    veh.pos_ned_m = np.array([BIASED_NED_M[0], BIASED_NED_M[1], -1.8])
    cmd.update(2.0)
    assert cmd.mode.name == "TAKEOFF"
    # within TAKEOFF_REACHED_M of home + 1.8 m: done, Hold there
    veh.pos_ned_m = np.array([BIASED_NED_M[0], BIASED_NED_M[1], z_target + 0.05])
    cmd.update(3.0)
    assert cmd.mode.name == "HOLD"
    assert cmd.home_ned_m[2] - veh.pos_ned_m[2] == pytest.approx(1.8 - 0.05)


def test_takeoff_to_an_amsl_altitude_is_unchanged_by_the_home_offset(cmd, veh):
    _arm(cmd)
    cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (488.0 + 4.0,), 0.1)
    assert veh.last[1][2] == pytest.approx(-4.0)     # AMSL is absolute: origin alt - 4 m


def test_rearming_elsewhere_moves_home(cmd, veh):
    _arm(cmd)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0,) + (0,) * 6, 0.5)
    assert not cmd.armed
    veh.pos_ned_m = np.array([5.0, 0.0, -0.2])
    _arm(cmd, 1.0)
    assert cmd.home_ned_m == pytest.approx([5.0, 0.0, -0.2])
