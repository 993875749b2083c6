#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: upload an inclusion geofence around home."""

import asyncio
import os
import sys

from mavsdk_grpc import System
from mavsdk_grpc.geofence import FenceType, GeofenceData, Point, Polygon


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

    print("Fetching home location coordinates...")
    async for terrain_info in drone.telemetry.home():
        latitude = terrain_info.latitude_deg
        longitude = terrain_info.longitude_deg
        break

    await asyncio.sleep(1)

    # a square of about 22 m x 15 m around home
    p1 = Point(latitude - 0.0001, longitude - 0.0001)
    p2 = Point(latitude + 0.0001, longitude - 0.0001)
    p3 = Point(latitude + 0.0001, longitude + 0.0001)
    p4 = Point(latitude - 0.0001, longitude + 0.0001)

    polygon = Polygon([p1, p2, p3, p4], FenceType.INCLUSION)
    geofence_data = GeofenceData(polygons=[polygon], circles=[])

    print("Uploading geofence...")
    await drone.geofence.upload_geofence(geofence_data)
    print("Geofence uploaded!")


if __name__ == "__main__":
    asyncio.run(run())
