#!/usr/bin/env python3
"""pymavlink offboard: stream velocity setpoints, switch to OFFBOARD, fly up then east,
then land. The setpoint loop runs at 10 Hz as users write it."""

import sys
import time

from pymavlink import mavutil

master = mavutil.mavlink_connection(sys.argv[1] if len(sys.argv) > 1 else "udpin:0.0.0.0:14540")
master.wait_heartbeat(timeout=10)

VELOCITY_ONLY = 0b0000_1111_1100_0111     # ignore position, acceleration, yaw rate


def velocity(vn, ve, vd, yaw=0.0):
    master.mav.set_position_target_local_ned_send(
        0, master.target_system, master.target_component, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
        VELOCITY_ONLY, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0)


def fly(vn, ve, vd, seconds):
    end = time.time() + seconds
    while time.time() < end:
        velocity(vn, ve, vd)
        time.sleep(0.1)


master.mav.command_long_send(master.target_system, master.target_component,
                             mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                             0, 0)
print("arm:", master.recv_match(type="COMMAND_ACK", blocking=True, timeout=3))
velocity(0, 0, 0)
master.mav.command_long_send(master.target_system, master.target_component,
                             mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                             mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0,
                             0)
ack = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
print("offboard:", ack)
if ack is None or ack.result != 0:
    sys.exit("offboard refused")

fly(0, 0, -1.0, 3.0)     # up
fly(0, 1.0, 0, 3.0)      # east
fly(0, 0, 0, 1.0)        # stop
master.mav.command_long_send(master.target_system, master.target_component,
                             mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
while True:
    hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    if hb and not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        print("landed and disarmed")
        break
