"""Unmodified MAVSDK 4 (native binding, asyncio API) against ``uam-offboard sim``.

Each test starts its own sim child on free ports (MAVSDK listens first, so the sim's first
heartbeat is not lost), runs a short flight, and stops everything. Flights run at --speed 2
where timing does not matter; all times below are sim seconds unless they say wall.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import mavsdk
import pytest
from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import (
    Attitude,
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process

pytestmark = pytest.mark.integration

mavsdk.log_subscribe(lambda level, message, file, line: True)   # keep MAVSDK's log quiet


class Vehicle:
    """MAVSDK plugins on the sim's system, plus the sim child handle."""

    def __init__(self, system, sim, gcs_port):
        self.system = system
        self.sim = sim
        self.gcs_port = gcs_port
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)


@contextlib.asynccontextmanager
async def sim_and_mavsdk(*args: str):
    port, gcs = free_udp_port(), free_udp_port()
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    stack = contextlib.ExitStack()
    try:
        await md.add_any_connection(f"udpin://127.0.0.1:{port}")
        sim = await asyncio.to_thread(stack.enter_context, run_sim_process(
            offboard_port=port, gcs_port=gcs, args=list(args)))
        system = await md.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield Vehicle(system, sim, gcs)
    finally:
        md.destroy()
        await asyncio.to_thread(stack.close)


async def until(predicate, timeout_s: float, what: str, poll_s: float = 0.05):
    """Poll an async predicate until it is true (wall-clock timeout)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = await predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(poll_s)


async def mode_is(v: Vehicle, mode: FlightMode) -> bool:
    return await v.telemetry.flight_mode() == mode


def offboard_result(err: OffboardError):
    res = err.args[0]
    return getattr(res, "result", res)


async def down_m(v: Vehicle) -> float:
    return (await v.telemetry.position_velocity_ned()).position.down_m


# ------------------------------------------------------------------ connect, health, params
def test_connect_health_all_ok_and_parameters():
    async def scenario():
        async with sim_and_mavsdk() as v:
            await until(v.telemetry.health_all_ok, 5.0, "health_all_ok")
            health = await v.telemetry.health()
            assert health.is_global_position_ok and health.is_home_position_ok
            assert health.is_armable and health.is_local_position_ok
            assert await v.telemetry.flight_mode() == FlightMode.HOLD
            assert not await v.telemetry.armed()
            # the sim's params, int ones in PX4's byte-wise encoding
            assert await v.param.get_param_float("MPC_THR_HOVER") == pytest.approx(0.5)
            assert await v.param.get_param_float("THR_MDL_FAC") == pytest.approx(0.0)
            assert await v.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            assert await v.param.get_param_int("COM_OBL_RC_ACT") == 0
            assert await v.param.get_param_float("COM_DISARM_PRFLT") == pytest.approx(10.0)
            assert await v.param.get_param_float("UAM_OF_STALE_T") == 0.0
            await v.param.set_param_int("COM_OBL_RC_ACT", 4)
            assert await v.param.get_param_int("COM_OBL_RC_ACT") == 4
            home = await v.telemetry.home()
            assert home.latitude_deg == pytest.approx(47.397742, abs=1e-6)

    asyncio.run(scenario())


# ------------------------------------------------------------------ offboard rules, hover, climb
def test_offboard_refused_without_stream_then_hover_holds_and_more_thrust_climbs():
    async def scenario():
        async with sim_and_mavsdk("--speed", "2") as v:
            await until(v.telemetry.health_all_ok, 5.0, "health_all_ok")
            await v.action.set_takeoff_altitude(2.0)      # writes MIS_TAKEOFF_ALT
            await v.action.arm()
            await until(v.telemetry.armed, 2.0, "armed")
            # MAVSDK itself refuses start() before any set_*()
            with pytest.raises(OffboardError) as e:
                await v.offboard.start()
            assert offboard_result(e.value) == OffboardResult.NO_SETPOINT_SET
            # with the opt-in entry rule the sim refuses OFFBOARD while the stream is younger
            # than a second (PX4 itself accepts at once: test below)
            await v.param.set_param_float("UAM_OF_ENTRY_T", 1.0)
            await v.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            with pytest.raises(OffboardError) as e:
                await v.offboard.start()
            assert offboard_result(e.value) == OffboardResult.COMMAND_DENIED
            assert await v.telemetry.flight_mode() == FlightMode.HOLD
            await v.offboard.stop()                          # ends MAVSDK's stream
            # take off to 2 m (AUTO.TAKEOFF -> HOLD), then offboard at hover thrust
            await v.action.takeoff()

            async def in_hold_at_2m():
                return (await v.telemetry.flight_mode() == FlightMode.HOLD
                        and abs(await down_m(v) + 2.0) < 0.25)
            await until(in_hold_at_2m, 15.0, "takeoff to 2 m")
            await asyncio.sleep(1.0)                         # settle in Hold (0.5 s wall = 1 s)
            await v.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            await asyncio.sleep(0.7)                         # 1.4 s of MAVSDK's 20 Hz stream
            await v.offboard.start()

            async def offboard_mode():
                return await v.telemetry.flight_mode() == FlightMode.OFFBOARD
            await until(offboard_mode, 3.0, "heartbeat showing OFFBOARD")
            z0 = await down_m(v)
            await asyncio.sleep(1.0)                         # 2 s at hover thrust
            z1 = await down_m(v)
            assert abs(z1 - z0) < 0.15, f"hover thrust moved the vehicle {z1 - z0:+.3f} m"
            # more thrust climbs
            await v.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            await asyncio.sleep(0.75)                        # 1.5 s at 0.6
            z2 = await down_m(v)
            assert z2 < z1 - 0.8, f"0.6 thrust climbed only {z1 - z2:.2f} m"
            euler = await v.telemetry.attitude_euler()
            assert abs(euler.roll_deg) < 2.0 and abs(euler.pitch_deg) < 2.0

    asyncio.run(scenario())


def test_mavsdk_position_setpoints_fly_to_the_target():
    async def scenario():
        async with sim_and_mavsdk("--speed", "2") as v:
            await until(v.telemetry.health_all_ok, 5.0, "health_all_ok")
            assert await v.param.get_param_float("UAM_OF_ENTRY_T") == 0.0   # PX4: default
            await v.action.arm()
            await v.offboard.set_position_ned(PositionNedYaw(1.0, -1.0, -2.0, 30.0))
            await v.offboard.start()                # at once, as MAVSDK's examples do

            async def there():
                p = (await v.telemetry.position_velocity_ned()).position
                return math.dist((p.north_m, p.east_m, p.down_m), (1.0, -1.0, -2.0)) < 0.3
            await until(there, 10.0, "position (1, -1, -2) within 0.3 m")
            heading = (await v.telemetry.heading()).heading_deg
            assert heading == pytest.approx(30.0, abs=3.0)
            await v.offboard.stop()
            await until(lambda: mode_is(v, FlightMode.HOLD), 2.0, "Hold after offboard.stop()")
            await v.action.land()

            async def landed_disarmed():
                return not await v.telemetry.armed()
            await until(landed_disarmed, 15.0, "land and auto-disarm")
            assert abs(await down_m(v)) < 0.1

    asyncio.run(scenario())


# ------------------------------------------------------------------ failsafes
def test_loss_failsafe_fires_after_com_of_loss_t_and_the_gcs_sees_it():
    async def scenario():
        async with sim_and_mavsdk() as v:
            gcs = ScriptClient(v.gcs_port)
            try:
                await until(v.telemetry.health_all_ok, 5.0, "health_all_ok")
                await v.param.set_param_float("COM_OF_LOSS_T", 0.5)
                await v.param.set_param_int("COM_OBL_RC_ACT", 5)           # Hold
                await v.action.arm()
                await v.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.55))
                await asyncio.sleep(1.2)
                await v.offboard.start()
                gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 6 << 16, 3.0)
                # the app's stream ends (MAVSDK's re-sending stops with the plugin)
                v.offboard.destroy()
                t_stop = time.monotonic()
                hb = await asyncio.to_thread(gcs.wait, lambda m: m.get_type() == "HEARTBEAT" and (
                    m.custom_mode != 6 << 16), 3.0)
                waited = time.monotonic() - t_stop
                assert hb.custom_mode == (4 << 16) | (3 << 24)              # AUTO.LOITER
                assert waited > 0.4, f"failsafe after {waited:.2f} s, before COM_OF_LOSS_T"
                is_fs = lambda m: m.get_type() == "STATUSTEXT" and "Failsafe" in m.text  # noqa: E731
                # the text follows the heartbeat, maybe in a later datagram
                text = gcs.find(is_fs) or await asyncio.to_thread(gcs.wait, is_fs, 2.0)
                assert text is not None, "no failsafe STATUSTEXT on the GCS link"
                assert "lost" in text.text and "Hold" in text.text
                assert hb.base_mode & 128                                   # still armed
            finally:
                gcs.close()

    asyncio.run(scenario())


def test_staleness_rule_catches_mavsdk_resending_an_unchanged_setpoint():
    async def scenario():
        async with sim_and_mavsdk() as v:
            await until(v.telemetry.health_all_ok, 5.0, "health_all_ok")
            seen: list[str] = []

            async def collect():
                async for st in v.telemetry.subscribe_status_text():
                    seen.append(st.text)
            texts = asyncio.ensure_future(collect())
            await v.param.set_param_float("UAM_OF_STALE_T", 1.5)
            await v.param.set_param_int("COM_OBL_RC_ACT", 4)               # Land
            await v.action.arm()
            await v.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.55))
            await asyncio.sleep(1.1)
            await v.offboard.start()
            # the app now "hangs": MAVSDK keeps re-sending the same setpoint at 20 Hz ...
            t0 = time.monotonic()

            async def not_offboard():
                return await v.telemetry.flight_mode() != FlightMode.OFFBOARD
            await until(not_offboard, 3.0, "staleness failsafe")
            # ... and 1.5 s after the content last changed the vehicle lands
            assert await v.telemetry.flight_mode() == FlightMode.LAND
            assert time.monotonic() - t0 > 0.2
            texts.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await texts
            assert any("Failsafe: offboard setpoints stale" in t for t in seen), seen

    asyncio.run(scenario())


# ------------------------------------------------------------------ the arm
def test_set_actuator_moves_the_arm_joints_reported_as_named_values():
    async def scenario():
        async with sim_and_mavsdk("--speed", "2") as v:
            gcs = ScriptClient(v.gcs_port)
            try:
                await v.action.set_actuator(1, 0.5)      # joint 1 -> 0.5 * pi/2
                await v.action.set_actuator(2, -0.25)    # joint 2 -> -pi/8

                joints = {}

                def settled(m):
                    if m.get_type() == "NAMED_VALUE_FLOAT":
                        joints[m.name] = m.value
                    return (abs(joints.get("ARM_Q1", 0.0) - math.pi / 4) < 0.01
                            and abs(joints.get("ARM_Q2", 0.0) + math.pi / 8) < 0.01)
                await asyncio.to_thread(gcs.wait, settled, 5.0)
            finally:
                gcs.close()

    asyncio.run(scenario())
