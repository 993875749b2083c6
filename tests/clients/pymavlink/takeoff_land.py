#!/usr/bin/env python3
"""pymavlink, the way scripts for PX4 are usually written: arm, take off to 3 m, land."""

import sys
import time

from pymavlink import mavutil

master = mavutil.mavlink_connection(sys.argv[1] if len(sys.argv) > 1 else "udpin:0.0.0.0:14540")
master.wait_heartbeat(timeout=10)
print(f"Heartbeat from system {master.target_system} component {master.target_component}")


def command(cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    master.mav.command_long_send(master.target_system, master.target_component, cmd, 0, *p)
    ack = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    print(mavutil.mavlink.enums["MAV_CMD"][cmd].name, "->",
          mavutil.mavlink.enums["MAV_RESULT"][ack.result].name if ack else "no ACK")
    return ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED


home = master.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
if not command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1):
    sys.exit("arming refused")
if not command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"),
               float("nan"), home.alt / 1000.0 + 3.0):
    sys.exit("takeoff refused")

while True:
    m = master.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
    if m.relative_alt > 2800:
        print(f"at {m.relative_alt / 1000:.2f} m")
        break
time.sleep(2)

command(mavutil.mavlink.MAV_CMD_NAV_LAND)
while True:
    hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    if hb and hb.get_srcSystem() == master.target_system and \
            not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        print("landed and disarmed")
        break
