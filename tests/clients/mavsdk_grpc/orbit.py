#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: take off and orbit a point."""

import asyncio
import os
import sys

from mavsdk_grpc import System
from mavsdk_grpc.action import OrbitYawBehavior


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

    position = await drone.telemetry.position().__anext__()
    orbit_height = position.absolute_altitude_m + 5
    yaw_behavior = OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER

    print("-- Arming")
    await drone.action.arm()

    print("-- Taking off")
    await drone.action.takeoff()
    await asyncio.sleep(3)

    print("Do orbit at 5m height from the ground")
    await drone.action.do_orbit(radius_m=4, velocity_ms=2, yaw_behavior=yaw_behavior,
                                latitude_deg=position.latitude_deg,
                                longitude_deg=position.longitude_deg,
                                absolute_altitude_m=orbit_height)
    await asyncio.sleep(10)

    await drone.action.return_to_launch()
    print("-- Waiting for landing")
    async for in_air in drone.telemetry.in_air():
        if not in_air:
            break


if __name__ == "__main__":
    asyncio.run(run())
