#!/usr/bin/env python3
"""MAVSDK 4 (native binding, asyncio API) style: arm, take off, land."""
# ruff: noqa: ASYNC110  (polling MAVSDK 4 getters is how these scripts are written)

import asyncio
import sys

from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def main():
    url = sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540"
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await md.add_any_connection(url)
    system = await md.first_autopilot(10.0)
    if system is None:
        sys.exit("no autopilot found")
    telemetry, action = TelemetryAsync(system), ActionAsync(system)

    print("Waiting for the vehicle to be ready to arm...")
    while not await telemetry.health_all_ok():
        await asyncio.sleep(0.2)

    print("-- Arming")
    await action.arm()
    print("-- Taking off")
    await action.takeoff()
    await asyncio.sleep(6)
    print("-- Landing")
    await action.land()
    while await telemetry.in_air():
        await asyncio.sleep(0.2)
    print("-- Landed")
    md.destroy()


if __name__ == "__main__":
    asyncio.run(main())
