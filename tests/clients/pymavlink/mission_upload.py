#!/usr/bin/env python3
"""pymavlink mission: upload two waypoints with the mission protocol, fly them in
AUTO.MISSION, then return to launch."""

import math
import sys

from pymavlink import mavutil

mav = mavutil.mavlink
master = mavutil.mavlink_connection(sys.argv[1] if len(sys.argv) > 1 else "udpin:0.0.0.0:14540")
master.wait_heartbeat(timeout=10)
home = master.recv_match(type="HOME_POSITION", blocking=True, timeout=5)
lat0, lon0 = home.latitude, home.longitude

waypoints = [(lat0 + 360, lon0, 3.0), (lat0 + 360, lon0 + 530, 3.0)]   # ~4 m N, then ~4 m E

master.mav.mission_count_send(master.target_system, master.target_component, len(waypoints),
                              mav.MAV_MISSION_TYPE_MISSION)
while True:
    m = master.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                          blocking=True, timeout=5)
    if m is None:
        sys.exit("mission upload timed out")
    if m.get_type() == "MISSION_ACK":
        print("upload:", mav.enums["MAV_MISSION_RESULT"][m.type].name)
        if m.type != 0:
            sys.exit(1)
        break
    lat, lon, alt = waypoints[m.seq]
    master.mav.mission_item_int_send(master.target_system, master.target_component, m.seq,
                                     mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                     mav.MAV_CMD_NAV_WAYPOINT, int(m.seq == 0), 1, 0, 1.0, 0,
                                     math.nan, lat, lon, alt, mav.MAV_MISSION_TYPE_MISSION)

master.mav.command_long_send(master.target_system, master.target_component,
                             mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
master.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
master.set_mode_px4("MISSION", None, None)
print("mission mode:", master.recv_match(type="COMMAND_ACK", blocking=True, timeout=3))

while True:
    m = master.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=30)
    if m is None:
        sys.exit("no progress")
    print("reached", m.seq)
    if m.seq == len(waypoints) - 1:
        break

master.mav.command_long_send(master.target_system, master.target_component,
                             mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)
while True:
    hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    if hb and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        print("home, landed and disarmed")
        break
