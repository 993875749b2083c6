"""The telemetry cache: ages on the given clock, snapshot copies, arm joints and the sim's
truth from MAVSDK's mavlink_direct JSON, status texts, garbage counted."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as NS

import pytest

from uam_offboard.link.telemetry import SideChannels, TelemetryCache


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def direct(**fields):
    return NS(fields_json=json.dumps(fields))


def test_ages_and_values_on_the_given_clock():
    clk = Clock()
    c = TelemetryCache(clk)
    s = c.snapshot()
    assert s.age_posvel_s == math.inf and s.state_age_s == math.inf
    c.on_position_velocity_ned(NS(position=NS(north_m=1.0, east_m=2.0, down_m=-3.0),
                                  velocity=NS(north_m_s=0.1, east_m_s=0.2, down_m_s=0.3)))
    clk.t = 100.05
    c.on_attitude_quaternion(NS(w=1.0, x=0.0, y=0.0, z=0.0))
    c.on_angular_velocity_body(NS(roll_rad_s=0.1, pitch_rad_s=0.2, yaw_rad_s=0.3))
    clk.t = 100.25
    s = c.snapshot(s)
    assert s.pos_ned_m.tolist() == [1.0, 2.0, -3.0] and s.vel_ned_m_s.tolist() == [0.1, 0.2, 0.3]
    assert s.age_posvel_s == pytest.approx(0.25) and s.age_attitude_s == pytest.approx(0.2)
    assert s.state_age_s == pytest.approx(0.25) and s.age_any_s == pytest.approx(0.2)
    assert s.posvel_seq == 1 and s.posvel_rx_s == 100.0
    s.pos_ned_m[0] = 99.0                      # a snapshot is a copy
    assert c.snapshot().pos_ned_m[0] == 1.0


def sim_channels():
    from uam_offboard.sim.endpoint import ARM_VALUE_NAMES, TRUTH_NAMES

    return SideChannels(arm=ARM_VALUE_NAMES, truth=TRUTH_NAMES)


def test_arm_joints_from_named_value_float():
    clk = Clock()
    c = TelemetryCache(clk, side_channels=sim_channels())
    for name, v in (("ARM_Q1", 0.5), ("ARM_Q2", -0.25), ("ARM_DQ1", 0.1), ("ARM_DQ2", 0.0),
                    ("OTHER", 7.0)):
        c.on_named_value_float(direct(name=name, value=v, time_boot_ms=1))
    clk.t += 0.1
    s = c.snapshot()
    assert s.arm_rad.tolist() == [0.5, -0.25] and s.arm_rate_rad_s.tolist() == [0.1, 0.0]
    assert s.age_arm_s == pytest.approx(0.1)
    c.on_named_value_float(NS(fields_json="{not json"))
    assert c.bad_messages == 1


def test_without_side_channels_the_cache_reads_no_arm_and_no_truth():
    c = TelemetryCache(Clock())
    c.on_named_value_float(direct(name="ARM_Q1", value=0.5, time_boot_ms=1))
    c.on_named_value_float(direct(name="ARM_Q2", value=0.5, time_boot_ms=1))
    for n in ("DIST_F", "DIST_T", "ARM_RF", "ARM_RT", "WIND"):
        c.on_debug_vect(direct(name=n, time_usec=10, x=1.0, y=2.0, z=3.0))
    assert c.truth() is None and c.snapshot().age_arm_s == float("inf")


def test_side_channel_names_are_the_senders_in_role_order():
    c = TelemetryCache(Clock(), side_channels=SideChannels(
        arm=("J1", "J2", "W1", "W2"), truth=("F", "T", "AF", "AT", "V")))
    for name, v in (("J1", 0.1), ("J2", 0.2), ("W1", 0.3), ("W2", 0.4)):
        c.on_named_value_float(direct(name=name, value=v, time_boot_ms=1))
    assert c.snapshot().arm_rate_rad_s.tolist() == [0.3, 0.4]
    for i, n in enumerate(("F", "T", "AF", "AT", "V")):
        c.on_debug_vect(direct(name=n, time_usec=5, x=float(i), y=0.0, z=0.0))
    tr = c.truth()
    assert tr.dist_torque_frd_nm[0] == 1.0 and tr.wind_ned_m_s[0] == 4.0
    with pytest.raises(ValueError, match="4 names"):
        SideChannels(arm=("A",))


def test_truth_is_complete_only_when_all_five_vectors_of_one_time_are_in():
    c = TelemetryCache(Clock(), side_channels=sim_channels())
    names = ("DIST_F", "DIST_T", "ARM_RF", "ARM_RT", "WIND")
    for n in names[:4]:
        c.on_debug_vect(direct(name=n, time_usec=10, x=1.0, y=2.0, z=3.0))
    assert c.truth() is None and c.truth_seq == 0
    c.on_debug_vect(direct(name="WIND", time_usec=10, x=4.0, y=0.0, z=0.0))
    tr = c.truth()
    assert c.truth_seq == 1 and tr.time_usec == 10
    assert tr.dist_force_ned_n == (1.0, 2.0, 3.0) and tr.wind_ned_m_s == (4.0, 0.0, 0.0)


def test_status_texts_since_a_sequence_number():
    c = TelemetryCache(Clock())
    for i in range(3):
        c.on_status_text(NS(type=NS(name="WARNING"), text=f"t{i}"))
    assert [x[2] for x in c.status_texts(1)] == ["t1", "t2"]
    assert c.status_texts(3) == []
