"""Real pymavlink (and raw UDP) against ``uam-offboard sim``: GCS link, streams per link,
fuzzing, lockstep determinism, several instances, clean shutdown."""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from uam_offboard.rotations import euler_zyx_to_quat
from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process

pytestmark = pytest.mark.integration

OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)


@contextlib.contextmanager
def sim_clients(*args: str):
    """(sim, offboard client, GCS client), both clients already hearing heartbeats."""
    port, gcs_port = free_udp_port(), free_udp_port()
    with ScriptClient(port) as off, ScriptClient(gcs_port) as gcs, \
            run_sim_process(offboard_port=port, gcs_port=gcs_port, args=list(args)) as sim:
        off.wait_type("HEARTBEAT", 5.0)
        gcs.wait_type("HEARTBEAT", 5.0)
        yield sim, off, gcs


def take_off_and_hold_offboard(off: ScriptClient, *, alt_m: float = 2.0):
    """Arm, take off to ``alt_m`` and switch to OFFBOARD on position setpoints there."""
    m = off.mavlink
    assert off.arm() == m.MAV_RESULT_ACCEPTED
    assert off.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + alt_m) == 0
    off.wait(lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.z < -(alt_m - 0.25), 15.0)
    t_last_sp_ms = stream_for(off, 1.3, lambda: off.position_setpoint((0.0, 0.0, -alt_m)))
    assert off.set_mode(6) == m.MAV_RESULT_ACCEPTED
    return t_last_sp_ms


def stream_for(client: ScriptClient, wall_s: float, send, rate_hz: float = 50.0) -> int:
    """Call ``send()`` at ``rate_hz`` (wall clock) for ``wall_s``, reading in between.
    Returns the sim time (ms) of the first ATTITUDE received after the last ``send()``: an
    upper bound of when the sim took that last message in."""
    start = time.monotonic()
    k = 0
    first_att = None
    while time.monotonic() - start < wall_s:
        send()
        first_att = None
        k += 1
        while time.monotonic() < start + k / rate_hz:
            for m in client.recv(0.01):
                if first_att is None and m.get_type() == "ATTITUDE":
                    first_att = m.time_boot_ms
    if first_att is None:
        first_att = client.wait_type("ATTITUDE", 2.0).time_boot_ms
    return first_att


# ------------------------------------------------------------------ GCS link
def test_gcs_link_sees_mode_changes_and_status_texts():
    with sim_clients("--speed", "2") as (sim, off, gcs):
        gcs_sees_mode_changes(off, gcs)


def gcs_sees_mode_changes(off, gcs):
    take_off_and_hold_offboard(off)
    hb = gcs.wait(lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == OFFBOARD, 3.0)
    assert hb.base_mode & off.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.autopilot == off.mavlink.MAV_AUTOPILOT_PX4
    is_text = lambda x: x.get_type() == "STATUSTEXT" and x.text == "Mode: OFFBOARD"  # noqa: E731
    # the text follows the heartbeat, possibly in a later datagram: seen already, or soon
    assert gcs.find(is_text) or gcs.wait(is_text, 2.0)
    # the GCS commands Hold on its own link and gets its ACK there
    assert gcs.set_mode(4, 3) == off.mavlink.MAV_RESULT_ACCEPTED
    off.wait(lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == HOLD, 2.0)
    ext = gcs.wait_type("EXTENDED_SYS_STATE", 3.0)
    assert ext.landed_state == off.mavlink.MAV_LANDED_STATE_IN_AIR


def test_message_interval_and_request_message_are_per_link():
    with sim_clients() as (sim, off, gcs):
        streams_per_link(off, gcs)


def streams_per_link(off, gcs):
    m = off.mavlink
    att = m.MAVLINK_MSG_ID_ATTITUDE
    assert gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000) == m.MAV_RESULT_ACCEPTED
    assert off.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10_000) == m.MAV_RESULT_ACCEPTED

    def spacing_ms(client, n=12):
        stamps = []
        client.wait(lambda x: x.get_type() == "ATTITUDE" and stamps.append(x.time_boot_ms)
                    is None and len(stamps) >= n, 5.0)
        return np.median(np.diff(stamps))

    assert spacing_ms(gcs) == 100          # sim-time spacing of the GCS link's ATTITUDE
    assert spacing_ms(off) == 10           # ... and of the offboard link's
    # GET_MESSAGE_INTERVAL reports the link's own value
    assert gcs.command(m.MAV_CMD_GET_MESSAGE_INTERVAL, att) == m.MAV_RESULT_ACCEPTED
    mi = gcs.wait_type("MESSAGE_INTERVAL", 2.0)
    assert (mi.message_id, mi.interval_us) == (att, 100_000)
    # REQUEST_MESSAGE answers on the asking link only
    assert gcs.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = gcs.wait_type("AUTOPILOT_VERSION", 2.0)
    assert av.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    off.recv(0.2)
    assert "AUTOPILOT_VERSION" not in off.last
    assert gcs.command(m.MAV_CMD_REQUEST_MESSAGE, 12345) == m.MAV_RESULT_DENIED
    assert gcs.command(42424) == m.MAV_RESULT_UNSUPPORTED
    # a disabled stream stops
    assert off.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == m.MAV_RESULT_ACCEPTED
    off.recv(0.1)
    off.last.pop("ATTITUDE", None)
    off.recv(0.3)
    assert "ATTITUDE" not in off.last


# ------------------------------------------------------------------ loss failsafe, pymavlink
def test_pymavlink_stream_stop_triggers_land_after_com_of_loss_t():
    with sim_clients("--speed", "2") as (sim, off, gcs):
        loss_then_land(off, gcs)


def loss_then_land(off, gcs):
    assert off.set_param("COM_OF_LOSS_T", 0.8) == pytest.approx(0.8)
    assert off.set_param("COM_OBL_RC_ACT", 4, integer=True) == 4
    last_sp = take_off_and_hold_offboard(off)
    hb0 = off.find(lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == OFFBOARD)
    land = (4 << 16) | (6 << 24)
    is_land = lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == land  # noqa: E731
    hb = gcs.wait(is_land, 5.0)
    assert hb.base_mode & 128 and hb0 is not None
    is_fs = lambda x: x.get_type() == "STATUSTEXT" and "Failsafe" in x.text  # noqa: E731
    text = gcs.find(is_fs) or gcs.wait(is_fs, 2.0)  # seen already, or in a later datagram
    assert "lost > 0.8s" in text.text and "Land" in text.text
    # the failsafe came about COM_OF_LOSS_T (sim time) after the last setpoint: on the
    # offboard link the last attitude sample received before the LAND heartbeat dates it.
    # Both ends are measured through telemetry batches (the sim reads and sends once per
    # loop iteration, tens of ms of sim time at --speed 3 on a loaded machine), so the
    # window is 0.8 s -25 % / +100 %: firing at once, or not at all, fails it.
    hb_off = off.wait(is_land, 5.0)
    recent = list(off.recent)
    before = recent[:next(i for i, x in enumerate(recent) if x is hb_off)]
    att = next(x for x in reversed(before) if x.get_type() == "ATTITUDE")
    assert 600 <= att.time_boot_ms - last_sp <= 1600
    # and landing ends disarmed on the ground
    gcs.wait(lambda x: x.get_type() == "HEARTBEAT" and not x.base_mode & 128, 15.0)
    pos = gcs.wait_type("LOCAL_POSITION_NED", 2.0)
    assert abs(pos.z) < 0.1


# ------------------------------------------------------------------ fuzz
def fuzz_datagrams(rng: np.random.Generator, valid: bytes, n: int) -> list[bytes]:
    """Random bytes, bit-flipped, truncated, wrong-id and oversized frames."""
    out = []
    for i in range(n):
        kind = i % 6
        if kind == 0:
            out.append(rng.bytes(int(rng.integers(1, 300))))
        elif kind == 1:                                  # one flipped bit: CRC must catch it
            b = bytearray(valid)
            j = int(rng.integers(1, len(b)))
            b[j] ^= 1 << int(rng.integers(0, 8))
            out.append(bytes(b))
        elif kind == 2:                                  # cut short
            out.append(valid[:int(rng.integers(1, len(valid)))])
        elif kind == 3:                                  # unknown message id
            b = bytearray(valid)
            b[7:10] = int(rng.integers(20000, 2**24)).to_bytes(3, "little")
            out.append(bytes(b))
        elif kind == 4:                                  # start marker then noise
            out.append(b"\xfd" + rng.bytes(int(rng.integers(2, 270))))
        else:                                            # garbage around a truncated frame
            out.append(rng.bytes(5) + valid[:9])
    return out


def test_fuzz_leaves_the_sim_alive_flying_and_counting():
    with sim_clients("--speed", "2") as (sim, off, gcs):
        fuzz_while_flying(sim, off, gcs)


def fuzz_while_flying(sim, off, gcs):
    m = off.mavlink
    # a loss timeout longer than any pause of this test: only junk could end OFFBOARD
    assert off.set_param("COM_OF_LOSS_T", 5.0) == pytest.approx(5.0)
    take_off_and_hold_offboard(off)
    rng = np.random.default_rng(1234)
    disarm = m.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    valid = disarm.pack(m.MAVLink(None, 245, 190))
    junk = fuzz_datagrams(rng, valid, 3000)
    # and valid frames that must not act: a forced disarm for another system
    foreign = m.MAVLink_command_long_message(42, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    next_sp = time.monotonic()
    for i, d in enumerate(junk):
        (off if i % 2 else gcs).send_bytes(d)
        if i % 100 == 0:
            gcs.send(foreign)
        if i % 20 == 0:                          # pace: no kernel drops on loopback
            off.recv(0.002)
            gcs.recv(0.0)
        if time.monotonic() >= next_sp:          # keep the 20 Hz setpoint stream alive
            next_sp += 0.05
            off.position_setpoint((0.0, 0.0, -2.0))
    stream_for(off, 0.5, lambda: off.position_setpoint((0.0, 0.0, -2.0)))
    hb = off.wait_type("HEARTBEAT", 3.0)
    assert hb.custom_mode == OFFBOARD and hb.base_mode & 128       # still armed, offboard
    pos = off.wait_type("LOCAL_POSITION_NED", 2.0)
    assert abs(pos.z + 2.0) < 0.3                                  # and still at 2 m
    ss = gcs.wait_type("SYS_STATUS", 3.0)
    assert ss.errors_comm > 1000                                   # drops visible live
    assert off.param("COM_OF_LOSS_T") == pytest.approx(5.0)        # params untouched
    sim.stop()
    assert sim.proc.returncode == 0
    links = sim.stats["links"][0]
    assert sum(lk["rx_datagrams"] for lk in links.values()) >= 3000
    assert sum(lk["rx_errors"] for lk in links.values()) > 2000
    assert sum(lk["rx_garbage_bytes"] for lk in links.values()) > 10_000
    # the GCS link got junk and the 30 foreign disarms, and nothing else decoded as valid
    assert links["gcs"]["rx_foreign"] == 30 and links["gcs"]["rx_messages"] == 30


# ------------------------------------------------------------------ lockstep determinism
def lockstep_flight(seed: int, steps: int = 120) -> list[tuple]:
    """A scripted closed-loop flight in lockstep: arm, offboard, climb on attitude setpoints
    whose thrust depends on the received altitude; returns the LOCAL_POSITION_NED track."""
    port, gcs_port = free_udp_port(), free_udp_port()
    track = []
    with ScriptClient(port) as c, run_sim_process(
            offboard_port=port, gcs_port=gcs_port,
            args=["--lockstep", "--seed", str(seed), "--wind", "1", "--turbulence",
                  "--disturbance", "paper"]):
        c.wait_type("HEARTBEAT", 5.0)
        t_ms, z = 0, 0.0
        assert c.arm() == 0
        for i in range(steps):
            if i == 60:
                assert c.set_mode(6) == 0
            thrust = 0.5 + (0.2 * np.clip(z + 1.5, -1, 1) if i >= 60 else 0.0)
            c.attitude_setpoint(thrust_norm=float(thrust), t_ms=t_ms)
            t_ms += 20
            c.release(t_ms)
            p = c.wait(lambda x, t=t_ms: x.get_type() == "LOCAL_POSITION_NED"
                       and x.time_boot_ms >= t, 5.0)
            z = p.z
            track.append((p.time_boot_ms, p.x, p.y, p.z, p.vx, p.vy, p.vz))
    return track


def test_lockstep_same_seed_same_trajectory_other_seed_differs():
    a = lockstep_flight(7)
    b = lockstep_flight(7)
    c = lockstep_flight(8)
    assert a == b                                   # bit for bit
    assert [r[0] for r in a] == list(range(20, 20 * 121, 20))
    assert min(r[3] for r in a) < -0.5              # it flew (climbed towards 1.5 m)
    assert a != c and max(abs(x[1] - y[1]) for x, y in zip(a, c, strict=True)) > 1e-4


# ------------------------------------------------------------------ the paper's attitude loop
def test_paper_attitude_loop_tracks_an_offboard_roll_setpoint():
    with sim_clients("--speed", "2", "--attitude", "ngftsm") as (sim, off, gcs):
        take_off_and_hold_offboard(off)
        q = euler_zyx_to_quat(math.radians(5.0), 0.0, 0.0)
        stream_for(off, 1.5, lambda: off.attitude_setpoint(q, 0.5))
        rolls = []
        off.wait(lambda x: x.get_type() == "ATTITUDE" and rolls.append(math.degrees(x.roll))
                 is None and len(rolls) >= 10, 2.0)
        assert np.mean(rolls) == pytest.approx(5.0, abs=0.5)
        assert off.last["HEARTBEAT"].custom_mode == OFFBOARD


# ------------------------------------------------------------------ instances, shutdown
def test_two_instances_use_px4_port_and_sysid_offsets():
    port, gcs_port = free_udp_port(), free_udp_port()
    while port + 1 == gcs_port:
        gcs_port = free_udp_port()
    with ScriptClient(port) as c0, ScriptClient(port + 1, target_system=2) as c1, \
            ScriptClient(gcs_port, target_system=2) as g, run_sim_process(
                offboard_port=port, gcs_port=gcs_port, args=["--instances", "2"]) as sim:
        assert sim.ready["offboard"] == [port, port + 1]
        assert sim.ready["sysid"] == [1, 2]
        assert c0.wait_type("HEARTBEAT", 5.0).get_srcSystem() == 1
        assert c1.wait_type("HEARTBEAT", 5.0).get_srcSystem() == 2
        g.wait_type("HEARTBEAT", 5.0)                      # the GCS port hears sysid 2 too
        assert c1.arm() == 0                               # commands reach their vehicle
        hb1 = c1.wait(lambda x: x.get_type() == "HEARTBEAT" and x.base_mode & 128, 2.0)
        hb0 = c0.wait_type("HEARTBEAT", 2.0)
        assert hb1.get_srcSystem() == 2 and not hb0.base_mode & 128
        assert c1.param("MAV_SYS_ID") == 2


def test_sigterm_stops_cleanly_with_stats():
    port, gcs_port = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs_port) as sim:
        sim.proc.send_signal(signal.SIGTERM)
        assert sim.proc.wait(5.0) == 0
    assert sim.stats is not None and sim.stats["sim_time_s"][0] >= 0.0


def test_cli_rejects_bad_flags_with_one_line():
    out = subprocess.run([sys.executable, "-m", "uam_offboard", "sim", "--wind", "5"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1] == (
        "uam-offboard sim: error: <command line>: wind_gear: expected a value <= 2, got 5")


def test_duration_ends_at_that_sim_time():
    port, gcs_port = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs_port,
                         args=["--speed", "10", "--duration", "1.5"]) as sim:
        sim.proc.wait(10.0)
    assert sim.proc.returncode == 0
    assert sim.stats["sim_time_s"] == [pytest.approx(1.5, abs=1e-9)]
    assert math.isfinite(sim.stats["busy_s"])


def test_live_status_on_a_terminal_leaves_stdout_to_ready_and_stats():
    import os
    import pty
    import select

    master, slave = pty.openpty()
    port, gcs_port = free_udp_port(), free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "uam_offboard", "sim", "--offboard-port", str(port),
         "--gcs-port", str(gcs_port), "--offboard-local-port", "0", "--gcs-local-port", "0",
         "--speed", "4"], stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    try:
        assert select.select([proc.stdout], [], [], 10.0)[0], "no READY on stdout"
        assert proc.stdout.readline().startswith("READY offboard=")
        seen = b""
        deadline = time.monotonic() + 10.0
        while b"disarmed HOLD" not in seen and time.monotonic() < deadline:
            if select.select([master], [], [], 0.2)[0]:
                seen += os.read(master, 4096)
        assert b"disarmed HOLD" in seen                 # the live line went to the terminal
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0 and rest.startswith("STATS {")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)


# ------------------------------------------------------------------ a pilot on the GCS link
class GcsPilot:
    """A pymavlink ``mavutil`` GCS on the sim's GCS port, as a pilot's ground station is:
    sends MANUAL_CONTROL at 20 Hz (wall) whenever it waits, switches modes with
    ``set_mode_px4`` (COMMAND_LONG DO_SET_MODE, as MAVProxy and QGC do)."""

    def __init__(self, port: int):
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.sticks: tuple[int, int, int, int] | None = None
        self.hb = None
        self.pos = None
        self.texts: list[str] = []
        self._next_stick = 0.0

    def close(self) -> None:
        self.conn.close()

    def pump(self, wall_s: float, until=None):
        """Read (and send sticks) for up to ``wall_s``; returns the first message for which
        ``until(msg)`` holds (None: just pump)."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            now = time.monotonic()
            if self.sticks is not None and now >= self._next_stick and self.conn.target_system:
                self._next_stick = now + 0.05
                self.conn.mav.manual_control_send(self.conn.target_system, *self.sticks, 0)
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.hb = m
            elif t == "LOCAL_POSITION_NED":
                self.pos = m
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            if until is not None and until(m):
                return m
        if until is not None:
            raise AssertionError(f"nothing matching within {wall_s:g} s")
        return None

    def set_mode(self, name: str) -> int:
        """mavutil's PX4 mode switch; returns the ACK result, and checks that the heartbeat
        with the new mode came no later than the ACK when it was accepted."""
        before = self.hb
        self.hb = None
        self.conn.set_mode_px4(name, None, None)
        ack = self.pump(3.0, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176)
        if ack.result == 0:
            assert self.hb is not None and self.mode() == name, (self.hb, name)
        elif self.hb is None:
            self.hb = before
        return ack.result

    def command(self, cmd: int, *p: float) -> int:
        p = list(p) + [0.0] * (7 - len(p))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.pump(3.0, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd).result

    def mode(self) -> str:
        return self.mavutil.interpret_px4_mode(self.hb.base_mode, self.hb.custom_mode)

    def wait_mode(self, name: str, wall_s: float = 5.0):
        return self.pump(wall_s, lambda m: m.get_type() == "HEARTBEAT"
                         and m.get_srcSystem() == 1
                         and self.mavutil.interpret_px4_mode(m.base_mode, m.custom_mode) == name)


@contextlib.contextmanager
def sim_and_pilot(*args: str):
    port, gcs_port = free_udp_port(), free_udp_port()
    with ScriptClient(port) as off, run_sim_process(offboard_port=port, gcs_port=gcs_port,
                                                    args=list(args)) as sim:
        pilot = GcsPilot(gcs_port)
        try:
            pilot.hb = pilot.conn.wait_heartbeat(timeout=5)
            off.wait_type("HEARTBEAT", 5.0)
            yield sim, off, pilot
        finally:
            pilot.close()


def test_gcs_pilot_needs_sticks_flies_posctl_altctl_and_lands():
    with sim_and_pilot("--speed", "2") as (sim, off, pilot):
        m = off.mavlink
        # no sticks: PX4 refuses the manual modes (mode_req_manual_control)
        assert pilot.set_mode("POSCTL") == m.MAV_RESULT_DENIED
        assert pilot.mode() == "LOITER"
        pilot.sticks = (0, 0, 500, 0)                       # centred, throttle at hover
        pilot.pump(0.3)
        assert pilot.set_mode("POSCTL") == m.MAV_RESULT_ACCEPTED
        assert pilot.hb.base_mode & m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        pilot.pump(0.5)                                     # throttle centre: stays down
        assert pilot.pos.z > -0.05
        pilot.sticks = (0, 0, 1000, 0)                      # full throttle: climb
        pilot.pump(5.0, lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.z < -2.0)
        pilot.sticks = (0, 0, 500, 0)                       # centre: hold that altitude
        pilot.pump(1.5)
        z0, x0 = pilot.pos.z, pilot.pos.x
        pilot.pump(1.0)
        assert abs(pilot.pos.z - z0) < 0.15 and abs(pilot.pos.x - x0) < 0.15
        pilot.sticks = (1000, 0, 500, 0)                    # full forward: north (yaw 0)
        pilot.pump(1.5)
        assert pilot.pos.x > x0 + 3.0 and pilot.pos.vx > 2.0
        assert abs(pilot.pos.y) < 0.5 and abs(pilot.pos.z - z0) < 0.5
        pilot.sticks = (0, 0, 500, 0)                       # let go: stops and holds
        pilot.pump(3.0)
        x1 = pilot.pos.x
        pilot.pump(1.0)
        assert abs(pilot.pos.x - x1) < 0.2 and abs(pilot.pos.vx) < 0.3
        # ALTCTL through the legacy SET_MODE message (acked with command 176, like PX4)
        pilot.hb = None
        pilot.conn.mav.set_mode_send(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2 << 16)
        ack = pilot.pump(3.0, lambda x: x.get_type() == "COMMAND_ACK" and x.command == 176)
        assert ack.result == m.MAV_RESULT_ACCEPTED and pilot.mode() == "ALTCTL"
        pilot.pump(1.0)
        assert abs(pilot.pos.z - z0) < 0.3                  # centre throttle: altitude held
        # throttle down in POSCTL: descends, lands, auto-disarms (COM_DISARM_LAND)
        assert pilot.set_mode("POSCTL") == m.MAV_RESULT_ACCEPTED
        pilot.sticks = (0, 0, 0, 0)
        pilot.pump(15.0, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 1
                   and not x.base_mode & 128)
        assert pilot.pos.z > -0.1


def test_gcs_pilot_takes_over_from_offboard_then_stick_loss_returns_home():
    with sim_and_pilot("--speed", "2") as (sim, off, pilot):
        m = off.mavlink
        take_off_and_hold_offboard(off)
        pilot.wait_mode("OFFBOARD", 3.0)
        pilot.sticks = (0, 0, 500, 0)
        pilot.pump(0.3)
        # the pilot's switch to POSCTL wins although setpoints keep coming (PX4: a mode
        # switch is always allowed; the offboard stream alone never switches back)
        assert pilot.set_mode("POSCTL") == m.MAV_RESULT_ACCEPTED
        off.position_setpoint((0.0, 0.0, -2.0))
        pilot.pump(1.0)
        assert pilot.mode() == "POSCTL"
        # sticks stop: COM_RC_LOSS_T (0.5 s) later NAV_RCL_ACT 2 = Return
        pilot.sticks = None
        pilot.wait_mode("RTL", 3.0)
        assert any("manual control lost" in t for t in pilot.texts)


def test_gcs_kill_in_the_air_cuts_the_motors():
    with sim_and_pilot("--speed", "2") as (sim, off, pilot):
        m = off.mavlink
        take_off_and_hold_offboard(off)
        pilot.wait_mode("OFFBOARD", 3.0)
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m.MAV_RESULT_DENIED
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == m.MAV_RESULT_ACCEPTED
        t_kill_ms = pilot.pos.time_boot_ms
        hb = pilot.pump(1.0, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 1)
        assert not hb.base_mode & 128
        # motors off: down from 2 m in free fall (~0.65 s), not at MPC_LAND_SPEED (~3 s)
        ground = pilot.pump(3.0, lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.z > -0.15)
        assert ground.time_boot_ms - t_kill_ms < 2000       # (5 Hz GCS position stream)
