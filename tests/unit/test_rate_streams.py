"""Issue 14 item 6, the telemetry the app needs: what it asks the vehicle for, the sim's
side-channel streams (the arm as one DEBUG_FLOAT_ARRAY, the truth and the arm's named values
at PX4's `onboard` 10 Hz), and the cache reading the arm's array."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as NS

import pytest

from uam_offboard.app.options import SIM_SIDE_CHANNELS
from uam_offboard.link.streams import (
    ATTITUDE_EULER_HZ,
    MSG_ATTITUDE,
    MSG_ATTITUDE_QUATERNION,
    MSG_LOCAL_POSITION_NED,
    stream_requests,
)
from uam_offboard.link.telemetry import SideChannels, TelemetryCache
from uam_offboard.sim import endpoint as ep
from uam_offboard.sim.endpoint import mavlink


def test_the_app_asks_position_and_quaternion_at_the_loop_rate_and_attitude_slow():
    got = {r.msg_id: r.rate_hz for r in stream_requests(250.0)}
    assert got == {MSG_LOCAL_POSITION_NED: 250.0, MSG_ATTITUDE_QUATERNION: 250.0,
                   MSG_ATTITUDE: ATTITUDE_EULER_HZ}
    assert ATTITUDE_EULER_HZ <= 10.0          # not PX4's onboard 100 Hz of duplicate rates
    assert (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE_QUATERNION, MSG_ATTITUDE) == (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert {r.msg_id: r.rate_hz for r in stream_requests(100.0)}[MSG_LOCAL_POSITION_NED] == 100


def test_sim_offboard_side_channels_at_px4_onboard_rates_and_the_arm_array_fast():
    rates = ep.OFFBOARD_STREAMS_HZ(250.0)
    assert rates[mavlink.MAVLINK_MSG_ID_DEBUG_VECT] == 10.0          # truth: logged only
    assert rates[mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT] == 10.0   # the names, for clients
    assert rates[mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY] == 250.0  # the arm the app reads
    slow = ep.OFFBOARD_STREAMS_HZ(5.0)
    assert slow[mavlink.MAVLINK_MSG_ID_DEBUG_VECT] == 5.0
    assert mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY in ep.STREAMABLE
    # a client can still change it (SET_MESSAGE_INTERVAL)
    st = ep.StreamTable(rates)
    assert st.set_interval(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 40000, 0.0)
    assert st.interval_us(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY) == 40000


def test_sim_arm_array_carries_the_four_joint_values_of_one_sample():
    veh = NS(arm_rad=(0.5, -0.25), arm_rate_rad_s=(0.125, -2.0))
    tel = ep.Telemetry(veh, NS(), home=ep.Home(), sysid=1)
    (msg,) = tel.build(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 1.5)
    assert msg.get_type() == "DEBUG_FLOAT_ARRAY"
    assert msg.name == ep.ARM_ARRAY_NAME and msg.array_id == ep.ARM_ARRAY_ID
    assert msg.time_usec == 1_500_000
    assert list(msg.data[:4]) == [0.5, -0.25, 0.125, -2.0]
    # packs and decodes as MAVLink 2 (trailing zeros truncated on the wire)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = msg.pack(mav)
    back = mavlink.MAVLink(None).decode(bytearray(buf))
    assert list(back.data[:4]) == [0.5, -0.25, 0.125, -2.0] and len(buf) < 60


def test_the_sim_side_channels_name_the_array():
    assert SIM_SIDE_CHANNELS.arm_array == ep.ARM_ARRAY_NAME
    assert SIM_SIDE_CHANNELS.arm_message == "DEBUG_FLOAT_ARRAY"
    assert SideChannels(arm=ep.ARM_VALUE_NAMES).arm_message == "NAMED_VALUE_FLOAT"
    assert SideChannels().arm_message == ""


class Clock:
    def __init__(self):
        self.t = 10.0

    def __call__(self):
        return self.t


def direct(**fields):
    return NS(fields_json=json.dumps(fields))


def test_cache_reads_the_arm_array_as_one_sample():
    clk = Clock()
    c = TelemetryCache(clk, side_channels=SIM_SIDE_CHANNELS)
    s = c.snapshot()
    assert s.age_arm_s == math.inf and math.isnan(s.arm_rad[0])
    data = [0.5, -0.25, 0.125, -2.0] + [0.0] * 54
    c.on_debug_float_array(direct(message_name="DEBUG_FLOAT_ARRAY", name="ARM", array_id=1,
                                  time_usec=1, data=data))
    clk.t += 0.02
    s = c.snapshot(s)
    assert s.arm_rad.tolist() == [0.5, -0.25] and s.arm_rate_rad_s.tolist() == [0.125, -2.0]
    assert s.age_arm_s == pytest.approx(0.02) and c.arm_seq == 1
    # another array's name: ignored; garbage: counted and dropped, the sample kept
    c.on_debug_float_array(direct(name="OTHER", array_id=2, time_usec=2, data=[9.0] * 58))
    c.on_debug_float_array(direct(name="ARM", data=[1.0]))
    c.on_debug_float_array(NS(fields_json="{not json"))
    s = c.snapshot(s)
    assert s.arm_rad.tolist() == [0.5, -0.25] and c.arm_seq == 1 and c.bad_messages == 2


def test_cache_without_an_array_name_ignores_arrays():
    c = TelemetryCache(Clock(), side_channels=SideChannels(arm=ep.ARM_VALUE_NAMES))
    c.on_debug_float_array(direct(name="", array_id=1, time_usec=1, data=[1.0] * 58))
    assert c.arm_seq == 0 and math.isinf(c.snapshot().age_arm_s)
