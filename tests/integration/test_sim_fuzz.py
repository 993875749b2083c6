"""Hostile packets against ``uam-offboard sim``: a stray sender cannot take a link from a real
MAVSDK client, fuzzed datagrams into every port leave it up, heartbeating, counting and
flyable by a fresh MAVSDK client, and NaN/inf setpoints cannot poison the physics.

The full campaign (100,000 datagrams) is ``python tools/fuzz_sim.py``; here a smaller count
of the same generator (tools/fuzz_sim.py is imported, not copied).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import math
import time
from pathlib import Path

import mavsdk
import numpy as np
import pytest
from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink import mavutil

from uam_offboard.sim.endpoint import PEER_SILENCE_S
from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process

pytestmark = pytest.mark.integration

mavsdk.log_subscribe(lambda level, message, file, line: True)   # keep MAVSDK's log quiet

_TOOL = Path(__file__).resolve().parents[2] / "tools" / "fuzz_sim.py"


def _fuzz_tool():
    spec = importlib.util.spec_from_file_location("fuzz_sim", _TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------ a stray sender
class Stray:
    """Another local process: pymavlink ``udpout`` to the sim's offboard port, so it sends
    from an ephemeral port of its own; counts what it gets back."""

    def __init__(self, sim_port: int):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim_port}",
                                               source_system=77, source_component=190)
        self.received = 0

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                     mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self) -> int:
        n = 0
        while self.conn.recv_match(blocking=False) is not None:
            n += 1
        self.received += n
        return n

    def close(self) -> None:
        self.conn.close()


async def _attitude_stamps(tel: TelemetryAsync, wall_s: float, during=None) -> list[float]:
    """Wall times of MAVSDK's attitude updates for ``wall_s``; ``during()`` runs each 0.1 s."""
    stamps: list[float] = []

    async def collect():
        async for _ in tel.subscribe_attitude_euler():
            stamps.append(time.monotonic())
    task = asyncio.ensure_future(collect())
    end = time.monotonic() + wall_s
    try:
        while time.monotonic() < end:
            if during is not None:
                during()
            await asyncio.sleep(0.1)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return stamps


def _max_gap(stamps: list[float]) -> float:
    return max(np.diff(stamps)) if len(stamps) > 1 else math.inf


async def _connect(port: int):
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await md.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await md.first_autopilot(10.0)
    assert system is not None, "MAVSDK found no autopilot"
    return md, TelemetryAsync(system)


def test_a_stray_sender_cannot_take_the_link_and_a_fresh_mavsdk_client_reconnects():
    port, gcs = free_udp_port(), free_udp_port()

    async def scenario(sim):
        stray = Stray(sim.ready["offboard_local"][0])
        try:
            md, tel = await _connect(port)
            try:
                await _attitude_stamps(tel, 0.5)                 # telemetry flows
                stray.heartbeat()
                stray.drain()
                stamps = await _attitude_stamps(tel, 2.0, during=stray.heartbeat)
                # 20 stray heartbeats later: MAVSDK's telemetry never paused ...
                assert len(stamps) > 40 and _max_gap(stamps) < 0.5, _max_gap(stamps)
                # ... and the stray got nothing: the link stayed with the client
                assert stray.drain() == 0
            finally:
                md.destroy()
            # the client is gone; the stray keeps sending and, the client silent for
            # PEER_SILENCE_S, is adopted as a second peer (it gets copies) ...
            end = time.monotonic() + PEER_SILENCE_S + 1.0
            while time.monotonic() < end:
                stray.heartbeat()
                await asyncio.sleep(0.1)
            assert stray.drain() > 0
            # ... yet a fresh MAVSDK client on the configured port hears the sim at once
            md, tel = await _connect(port)
            try:
                stamps = await _attitude_stamps(tel, 1.5, during=stray.heartbeat)
                assert len(stamps) > 30 and _max_gap(stamps) < 0.5
                # and once it has spoken, the stray is dropped
                stray.drain()
                await _attitude_stamps(tel, 0.5, during=stray.heartbeat)
                assert stray.drain() == 0
            finally:
                md.destroy()
        finally:
            stray.close()

    with run_sim_process(offboard_port=port, gcs_port=gcs) as sim:
        asyncio.run(scenario(sim))
        sim.stop()
    offboard = sim.stats["links"][0]["offboard"]
    assert offboard["rx_other_peer"] >= 20 and offboard["peer_adoptions"] == 1


# ------------------------------------------------------------------ fuzz, then fly
def test_fuzz_every_port_then_a_fresh_mavsdk_client_flies():
    fuzz = _fuzz_tool()
    res = fuzz.run(count=6000, seed=11, speed=2.0)
    assert res["alive_after_fuzz"] and res["alive_at_end"] and res["exit_code"] == 0
    assert res["fuzz"]["flow_timeouts"] == 0
    assert max(res["heartbeat_max_gap_s"].values()) < 3.0     # MAVSDK's heartbeat timeout
    assert res["message_ids_sent"] == res["message_ids_in_dialect"]   # every id, v1 and v2
    assert res["nonfinite_state_msgs"] == 0 and res["state_msgs_checked"] > 50
    assert res["handler_errors"] == {} and res["rejected"] == {}
    t = res["totals"]
    assert t["rx_datagrams"] >= 6000
    for kind in ("rx_garbage_bytes", "rx_truncated", "rx_bad_crc", "rx_unknown",
                 "rx_foreign", "rx_unhandled", "rx_other_peer"):
        assert t[kind] > 0, kind                                 # each kind seen, counted
    assert res["flight_ok"], res["flight"]
    assert res["ok"]


# ------------------------------------------------------------------ NaN/inf setpoints
def test_nan_and_inf_setpoints_do_not_poison_the_physics():
    port, gcs = free_udp_port(), free_udp_port()
    with ScriptClient(port) as off, run_sim_process(offboard_port=port, gcs_port=gcs,
                                                    args=["--speed", "2"]):
        m = off.mavlink
        off.wait_type("HEARTBEAT", 5.0)
        assert off.arm() == m.MAV_RESULT_ACCEPTED
        assert off.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + 2.0) == 0
        off.wait(lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.z < -1.75, 15.0)
        end = time.monotonic() + 1.3
        while time.monotonic() < end:
            off.position_setpoint((0.0, 0.0, -2.0))
            off.recv(0.02)
        assert off.set_mode(6) == m.MAV_RESULT_ACCEPTED
        rng = np.random.default_rng(5)
        bad = [math.nan, math.inf, -math.inf]             # with any type mask
        track = []
        # bursts of poisoned setpoints alone (0.5 s of sim time each: they would act, and
        # are no proof of life, but shorter than COM_OF_LOSS_T), then the good stream again
        i = 0
        for _ in range(4):
            end = time.monotonic() + 0.25
            while time.monotonic() < end:
                # a hover setpoint with one to three fields NaN or +-inf
                if i % 2:
                    vals = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # q, rates, thrust
                    vals[rng.choice(8, int(rng.integers(1, 4)), replace=False)] = \
                        np.array(bad)[rng.integers(0, 3, 1)]
                    off.send(m.MAVLink_set_attitude_target_message(
                        0, 1, 1, [0, 7, 128][i % 3], list(vals[:4]), *vals[4:8]))
                else:
                    vals = np.array([0.0, 0.0, -2.0] + [0.0] * 8)         # pos, vel, acc, yaw..
                    vals[rng.choice(6, int(rng.integers(1, 4)), replace=False)] = \
                        np.array(bad)[rng.integers(0, 3, 1)]
                    off.send(m.MAVLink_set_position_target_local_ned_message(
                        0, 1, 1, m.MAV_FRAME_LOCAL_NED, [0x9F8, 0xDF8, 0xDC7, 0][i % 4],
                        *vals[:10], float(vals[10])))
                i += 1
                track += off.recv(0.01)
            end = time.monotonic() + 0.25
            while time.monotonic() < end:
                off.position_setpoint((0.0, 0.0, -2.0))
                track += off.recv(0.02)
        # not a wobble, during the burst or after it: none of it reached the vehicle
        pts = [(x.x, x.y, x.z) for x in track if x.get_type() == "LOCAL_POSITION_NED"]
        assert len(pts) > 20
        assert max(math.dist(p, (0.0, 0.0, -2.0)) for p in pts) < 0.15
        pos = off.wait_type("LOCAL_POSITION_NED", 2.0)
        att = off.wait_type("ATTITUDE", 2.0)
        assert all(math.isfinite(v) for v in (pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz,
                                              att.roll, att.pitch, att.yaw))
        assert math.dist((pos.x, pos.y, pos.z), (0.0, 0.0, -2.0)) < 0.3
        assert off.last["HEARTBEAT"].custom_mode == 6 << 16       # still OFFBOARD
