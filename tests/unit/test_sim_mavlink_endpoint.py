"""The sim's MAVLink links: framing, counters, stream tables and the telemetry it builds.

Links are real UDP sockets on loopback and frames are real pymavlink frames.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from uam_offboard.model.params import UamParams
from uam_offboard.sim.commander import Commander
from uam_offboard.sim.endpoint import (
    OFFBOARD_STREAMS_HZ,
    PEER_SILENCE_S,
    Home,
    MavlinkLink,
    StreamTable,
    Telemetry,
    mavlink,
    split_frames,
)
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle

CLIENT = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)


def frame(msg) -> bytes:
    buf = msg.pack(CLIENT)
    CLIENT.seq = (CLIENT.seq + 1) & 0xFF
    return buf


def heartbeat_frame() -> bytes:
    return frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))


def command_frame(target=1, command=400) -> bytes:
    return frame(mavlink.MAVLink_command_long_message(target, 1, command, 0, 1, 0, 0, 0, 0, 0, 0))


# ------------------------------------------------------------------ framing
def test_split_frames_separates_garbage_frames_and_a_truncated_tail():
    hb, cmd = heartbeat_frame(), command_frame()
    frames, garbage, truncated = split_frames(b"\x01\x02\x03" + hb + cmd + cmd[:7])
    assert frames == [hb, cmd]
    assert garbage == 3 and truncated == 1


def test_split_frames_of_a_mavlink1_frame():
    v1 = bytes([0xFE, 9, 0, 245, 190, 0]) + bytes(9) + b"\x00\x00"
    frames, garbage, truncated = split_frames(v1)
    assert frames == [v1] and garbage == 0 and truncated == 0


def test_signed_frame_length_includes_the_signature():
    hb = bytearray(heartbeat_frame())
    hb[2] |= 0x01                          # incompat flag "signed": 13 more bytes
    frames, _, truncated = split_frames(bytes(hb) + bytes(13))
    assert len(frames) == 1 and len(frames[0]) == len(hb) + 13 and truncated == 0


@pytest.fixture
def link_pair():
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    link = MavlinkLink("test", sysid=1, local_port=0, remote_addr=client.getsockname(),
                       streams_hz=OFFBOARD_STREAMS_HZ(50.0))
    yield link, client
    link.close()
    client.close()


def deliver(link, client, *datagrams, wait_s=1.0):
    for d in datagrams:
        client.sendto(d, ("127.0.0.1", link.local_port))
    got = []
    deadline = time.monotonic() + wait_s
    while link.counters.rx_datagrams < len(datagrams) and time.monotonic() < deadline:
        got += link.receive()
    return got


def test_bad_crc_truncated_unknown_and_garbage_are_counted_and_dropped(link_pair):
    link, client = link_pair
    good = command_frame()
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(heartbeat_frame())
    unknown[7:10] = (60000).to_bytes(3, "little")     # a message id no dialect has
    got = deliver(link, client, bytes(bad_crc), good[:-3], bytes(unknown), b"\x00\x11garbage",
                  good)
    c = link.counters
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    assert (c.rx_bad_crc, c.rx_truncated, c.rx_unknown) == (1, 1, 1)
    assert c.rx_garbage_bytes == 9 and c.rx_messages == 1 and c.rx_errors == 3


@pytest.fixture
def stray():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    yield s
    s.close()


def pump(link, n_datagrams, now_s=None, wait_s=1.0):
    got = []
    deadline = time.monotonic() + wait_s
    while link.counters.rx_datagrams < n_datagrams and time.monotonic() < deadline:
        got += link.receive(now_s=now_s)
    return got


def heard(sock) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except (TimeoutError, BlockingIOError):
            return out


def test_a_stray_sender_never_takes_the_link_from_the_configured_client(link_pair, stray):
    link, client = link_pair
    client.settimeout(0.2)
    stray.sendto(b"garbage only", ("127.0.0.1", link.local_port))
    deliver(link, client, heartbeat_frame())                # the client speaks: it is live
    stray.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
    got = pump(link, 3)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]     # the stray's frame is acted on ...
    assert link.remote == client.getsockname() and link.targets() == [client.getsockname()]
    assert link.counters.rx_other_peer == 1 and link.second_peer is None
    link.send(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
    assert len(heard(client)) == 1                          # ... but telemetry stays here
    assert heard(stray) == []


def test_a_second_peer_is_adopted_only_while_the_client_is_silent(link_pair, stray):
    """A ``udpout`` client (ephemeral port) gets copies while the configured client is
    silent; the configured port is never left; the configured client's first frame wins."""
    link, client = link_pair
    client.settimeout(0.2)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    t0 = time.monotonic()        # wall-clock stamps; send() itself reads the clock
    try:
        stray.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 1, now_s=t0)
        assert link.second_peer == stray.getsockname()
        assert link.targets(t0) == [client.getsockname(), stray.getsockname()]
        link.send(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
        assert len(heard(client)) == 1 and len(heard(stray)) == 1   # both hear it
        # a third sender while the second peer is live: acted on, not adopted
        other.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 2, now_s=t0 + 1.0)
        assert link.second_peer == stray.getsockname() and link.counters.rx_other_peer == 1
        # the second peer goes silent: dropped; then the third sender may take its place
        assert link.targets(t0 + PEER_SILENCE_S + 0.1) == [client.getsockname()]
        other.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 3, now_s=t0 + PEER_SILENCE_S + 0.2)
        assert link.second_peer == other.getsockname() and link.counters.peer_adoptions == 2
        # the configured client speaks: the second peer is dropped at once
        client.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 4, now_s=t0 + 5.0)
        assert link.second_peer is None and link.targets(t0 + 5.0) == [client.getsockname()]
        # and while it is live (< PEER_SILENCE_S), nobody else is adopted
        stray.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 5, now_s=t0 + 5.0 + PEER_SILENCE_S - 0.1)
        assert link.second_peer is None
    finally:
        other.close()


def test_a_client_restarting_on_the_configured_port_is_answered_at_once(link_pair, stray):
    link, client = link_pair
    port = client.getsockname()[1]
    stray.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
    pump(link, 1)
    client.close()                                          # the client goes away ...
    fresh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fresh.bind(("127.0.0.1", port))                         # ... and a new one listens there
    fresh.settimeout(0.2)
    try:
        link.send(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
        assert len(heard(fresh)) == 1                       # heard before it said a word
        fresh.sendto(heartbeat_frame(), ("127.0.0.1", link.local_port))
        pump(link, 2)
        assert link.second_peer is None and link.remote == ("127.0.0.1", port)
    finally:
        fresh.close()


def test_messages_for_another_system_are_counted_as_foreign(link_pair):
    link, client = link_pair
    got = deliver(link, client, command_frame(target=7), command_frame(target=0),
                  command_frame(target=1))
    kept = [m for m in got if link.addressed_to_us(m)]
    assert [m.target_system for m in kept] == [0, 1]
    assert link.counters.rx_foreign == 1


def test_each_link_has_its_own_sequence_numbers():
    a = MavlinkLink("a", sysid=1, local_port=0, remote_addr=("127.0.0.1", 9),
                    streams_hz={})
    b = MavlinkLink("b", sysid=1, local_port=0, remote_addr=("127.0.0.1", 9),
                    streams_hz={})
    try:
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
        for _ in range(3):
            a.send(hb)
        b.send(hb)
        assert (a.mav.seq, b.mav.seq) == (3, 1)
    finally:
        a.close()
        b.close()


# ------------------------------------------------------------------ streams
def test_stream_table_set_message_interval_semantics():
    st = StreamTable({30: 50.0, 1: 2.0})
    assert st.interval_us(30) == 20000
    assert st.set_interval(30, 4000, 0.0) and st.interval_us(30) == 4000
    assert st.set_interval(30, -1, 0.0) and st.interval_us(30) == -1     # off
    assert st.set_interval(30, 0, 0.0) and st.interval_us(30) == 20000   # default
    assert not st.set_interval(12345, 1000, 0.0)                        # not streamable
    assert not st.set_interval(30, math.nan, 0.0)


def test_stream_table_due_keeps_the_phase():
    st = StreamTable({30: 50.0})
    due_times = [t for t in np.arange(0.0, 0.1001, 0.001) if st.due(round(t, 6))]
    assert due_times == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08, 0.1])


# ------------------------------------------------------------------ telemetry
def test_home_to_global_flat_earth_offsets():
    home = Home(47.0, 8.0, 500.0)
    lat, lon, alt = home.to_global((111.32, 0.0, -10.0))
    assert lat == pytest.approx(47.001e7, abs=2)                # ~111 m per 1e-3 deg
    assert lon == 80000000 and alt == 510000
    _, lon_e, _ = home.to_global((0.0, 100.0, 0.0))
    assert (lon_e - 8e7) * 1e-7 == pytest.approx(math.degrees(100.0 / (6378137.0 * math.cos(
        math.radians(47.0)))), abs=1e-7)   # 1e-7 deg quantisation


@pytest.fixture(scope="module")
def flying():
    veh = SimVehicle(UamParams(), PropulsionParams())
    veh.command_position(np.array([2.0, 1.0, -3.0]), None, 0.8)
    veh.step(4000)
    cmd = Commander(veh)
    tel = Telemetry(veh, cmd, home=Home(), sysid=1)
    return veh, cmd, tel


def test_odometry_carries_body_frame_velocity(flying):
    # PX4 <= v1.13's frames (the sim's "px4-1.13"; PX4 >= v1.14 sends NED velocity:
    # tests/unit/test_odometry_link.py)
    veh, _, tel = flying
    tel.odometry = "px4-1.13"
    (od,) = tel.build(mavlink.MAVLINK_MSG_ID_ODOMETRY, veh.t_s)
    q = np.array(od.q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert R @ np.array([od.vx, od.vy, od.vz]) == pytest.approx(veh.vel_ned_m_s, abs=1e-5)
    assert od.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    assert (od.x, od.y, od.z) == pytest.approx(tuple(veh.pos_ned_m), abs=1e-5)


def test_global_position_relative_alt_and_heading(flying):
    veh, _, tel = flying
    (gp,) = tel.build(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, veh.t_s)
    assert gp.relative_alt == pytest.approx(-veh.pos_ned_m[2] * 1e3, abs=1)
    assert gp.alt == pytest.approx((488.0 - veh.pos_ned_m[2]) * 1e3, abs=1)
    assert gp.hdg == pytest.approx(math.degrees(veh.euler_ned_rad[2]) * 100, abs=1)


def test_arm_joint_and_truth_side_channel_names(flying):
    veh, _, tel = flying
    nv = tel.build(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, veh.t_s)
    assert [m.name for m in nv] == ["ARM_Q1", "ARM_Q2", "ARM_DQ1", "ARM_DQ2"]
    assert nv[0].value == pytest.approx(veh.arm_rad[0], abs=1e-6)
    dv = tel.build(mavlink.MAVLINK_MSG_ID_DEBUG_VECT, veh.t_s)
    assert [m.name for m in dv] == ["DIST_F", "DIST_T", "ARM_RF", "ARM_RT", "WIND"]


def test_sys_status_reports_gps_and_prearm_health(flying):
    veh, cmd, tel = flying
    (ss,) = tel.build(mavlink.MAVLINK_MSG_ID_SYS_STATUS, veh.t_s)
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert ss.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    # in the air and disarmed: not armable, so PREARM_CHECK is not healthy
    assert not ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK


def test_autopilot_version_advertises_mavlink2_and_bytewise_params(flying):
    veh, _, tel = flying
    (av,) = tel.build(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, veh.t_s)
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert av.capabilities & cap
    assert av.flight_sw_version >> 24 == 1
