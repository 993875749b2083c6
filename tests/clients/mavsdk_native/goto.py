#!/usr/bin/env python3
"""MAVSDK 4 (native binding, asyncio API) style: take off, goto_location, return to launch."""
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

    while not await telemetry.health_all_ok():
        await asyncio.sleep(0.2)
    home = await telemetry.home()

    print("-- Arming, taking off")
    await action.arm()
    await action.takeoff()
    await asyncio.sleep(3)

    print("-- Going about 8 m east, 4 m up")
    await action.goto_location(home.latitude_deg, home.longitude_deg + 1.06e-4,
                               home.absolute_altitude_m + 4.0, 90.0)
    await asyncio.sleep(6)

    print("-- Returning to launch")
    await action.return_to_launch()
    while await telemetry.in_air():
        await asyncio.sleep(0.2)
    md.destroy()


if __name__ == "__main__":
    asyncio.run(main())
