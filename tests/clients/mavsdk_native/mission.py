#!/usr/bin/env python3
"""MAVSDK 4 (native binding, asyncio API) style: upload a mission and fly it."""
# ruff: noqa: ASYNC110  (polling MAVSDK 4 getters is how these scripts are written)

import asyncio
import sys

from mavsdk import ComponentType, Configuration
from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def main():
    url = sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540"
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await md.add_any_connection(url)
    system = await md.first_autopilot(10.0)
    if system is None:
        sys.exit("no autopilot found")
    telemetry, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)

    while not await telemetry.health_all_ok():
        await asyncio.sleep(0.2)
    home = await telemetry.home()

    nan = float("nan")
    items = [MissionItem(latitude_deg=home.latitude_deg + dlat,
                         longitude_deg=home.longitude_deg + dlon, relative_altitude_m=3.0,
                         speed_m_s=3.0, is_fly_through=False, gimbal_pitch_deg=nan,
                         gimbal_yaw_deg=nan, camera_action=MissionItem.CameraAction.NONE,
                         loiter_time_s=nan, camera_photo_interval_s=nan,
                         acceptance_radius_m=1.0, yaw_deg=nan, camera_photo_distance_m=nan,
                         vehicle_action=MissionItem.VehicleAction.NONE)
             for dlat, dlon in ((4e-5, 0.0), (4e-5, -6e-5))]
    plan = MissionPlan(mission_items=items)

    await mission.set_return_to_launch_after_mission(True)
    print("-- Uploading mission")
    await mission.upload_mission(plan)

    print("-- Arming, starting the mission")
    await action.arm()
    await mission.start_mission()
    while not await mission.is_mission_finished():
        await asyncio.sleep(0.3)
    print("-- Mission finished")
    while await telemetry.in_air():
        await asyncio.sleep(0.2)
    md.destroy()


if __name__ == "__main__":
    asyncio.run(main())
