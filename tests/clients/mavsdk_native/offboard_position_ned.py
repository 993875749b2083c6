#!/usr/bin/env python3
"""MAVSDK 4 (native binding, asyncio API) style: offboard position control in NED."""
# ruff: noqa: ASYNC110  (polling MAVSDK 4 getters is how these scripts are written)

import asyncio
import sys

from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def main():
    url = sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540"
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await md.add_any_connection(url)
    system = await md.first_autopilot(10.0)
    if system is None:
        sys.exit("no autopilot found")
    telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

    while not await telemetry.health_all_ok():
        await asyncio.sleep(0.2)

    print("-- Arming")
    await action.arm()
    print("-- Setting initial setpoint, starting offboard")
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
    await offboard.start()

    for n, e, d, yaw in ((0.0, 0.0, -4.0, 0.0), (4.0, 0.0, -4.0, 90.0),
                         (4.0, -4.0, -4.0, 180.0)):
        print(f"-- Go to {n} N, {e} E, {d} D, yaw {yaw}")
        await offboard.set_position_ned(PositionNedYaw(n, e, d, yaw))
        await asyncio.sleep(5)

    print("-- Stopping offboard, landing")
    await offboard.stop()
    await action.land()
    while await telemetry.in_air():
        await asyncio.sleep(0.2)
    md.destroy()


if __name__ == "__main__":
    asyncio.run(main())
