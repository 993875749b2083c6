#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: arm, take off, land."""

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

    print("-- Arming")
    await drone.action.arm()

    print("-- Taking off")
    await drone.action.takeoff()

    await asyncio.sleep(6)

    print("-- Landing")
    await drone.action.land()

    async for in_air in drone.telemetry.in_air():
        if not in_air:
            print("-- Landed")
            break


if __name__ == "__main__":
    asyncio.run(run())
