#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: take off, fly to a global position, land."""

import asyncio
import os
import sys

from mavsdk_grpc import System


async def run():
    drone = System(port=int(os.environ.get("MAVSDK_SERVER_PORT", "50051")))
    await drone.connect(system_address=sys.argv[1] if len(sys.argv) > 1
                        else "udpin://0.0.0.0:14540")

    print("Waiting for drone to connect...")
    async for state in drone.core.connection_state():
        if state.is_connected:
            print("-- Connected to drone!")
            break

    print("Waiting for drone to have a global position estimate...")
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            print("-- Global position estimate OK")
            break

    print("Fetching amsl altitude at home location....")
    async for terrain_info in drone.telemetry.home():
        absolute_altitude = terrain_info.absolute_altitude_m
        home_lat, home_lon = terrain_info.latitude_deg, terrain_info.longitude_deg
        break

    print("-- Arming")
    await drone.action.arm()

    print("-- Taking off")
    await drone.action.takeoff()
    await asyncio.sleep(3)

    # To fly drone 5m above the ground plane
    flying_alt = absolute_altitude + 5.0
    # goto_location() takes Absolute MSL altitude; 1e-4 deg of latitude is about 11 m north
    await drone.action.goto_location(home_lat + 1e-4, home_lon, flying_alt, 0)
    await asyncio.sleep(8)

    print("-- Landing")
    await drone.action.land()
    async for in_air in drone.telemetry.in_air():
        if not in_air:
            break


if __name__ == "__main__":
    asyncio.run(run())
