#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: upload a mission, fly it, return to launch."""

import asyncio
import os
import sys

from mavsdk_grpc import System
from mavsdk_grpc.mission import MissionItem, MissionPlan


async def run():
    drone = System(port=int(os.environ.get("MAVSDK_SERVER_PORT", "50051")))
    await drone.connect(system_address=sys.argv[1] if len(sys.argv) > 1
                        else "udpin://0.0.0.0:14540")

    print("Waiting for drone to connect...")
    async for state in drone.core.connection_state():
        if state.is_connected:
            print("-- Connected to drone!")
            break

    print_mission_progress_task = asyncio.ensure_future(print_mission_progress(drone))

    print("Waiting for drone to have a global position estimate...")
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            print("-- Global position estimate OK")
            break

    async for home in drone.telemetry.home():
        lat0, lon0 = home.latitude_deg, home.longitude_deg
        break

    mission_items = []
    for dlat, dlon in ((5e-5, 0.0), (5e-5, 7e-5), (0.0, 7e-5)):
        mission_items.append(MissionItem(lat0 + dlat, lon0 + dlon, 4, 5, True, float("nan"),
                                         float("nan"), MissionItem.CameraAction.NONE,
                                         float("nan"), float("nan"), float("nan"),
                                         float("nan"), float("nan"),
                                         MissionItem.VehicleAction.NONE))

    mission_plan = MissionPlan(mission_items)

    await drone.mission.set_return_to_launch_after_mission(True)

    print("-- Uploading mission")
    await drone.mission.upload_mission(mission_plan)

    print("-- Arming")
    await drone.action.arm()

    print("-- Starting mission")
    await drone.mission.start_mission()

    async for finished in drone.mission.mission_progress():
        if finished.current == finished.total:
            break

    print("-- Waiting for landing")
    async for in_air in drone.telemetry.in_air():
        if not in_air:
            break
    print_mission_progress_task.cancel()


async def print_mission_progress(drone):
    async for mission_progress in drone.mission.mission_progress():
        print(f"Mission progress: {mission_progress.current}/{mission_progress.total}")


if __name__ == "__main__":
    asyncio.run(run())
