"""The built-in simulator: the aerial manipulator behind MAVLink links like PX4 SITL.

- ``vehicle`` (+ propulsion, attitude/position control, ground, wind): the physics, no sockets
  (docs/simulator_physics.md);
- ``commander``: PX4 modes, arming, offboard rules, failsafes, parameters;
- ``endpoint``: UDP links, tolerant parser, per-link streams, telemetry;
- ``server``: the run loop (real time, speed factor, lockstep, instances);
- ``launch``: a child-process helper and a pymavlink script client;
- ``cli``: ``uam-offboard sim`` (docs/simulator.md).

The names below are imported lazily so that ``import uam_offboard.sim`` stays cheap.
"""

from __future__ import annotations

import importlib

__all__ = ["SimServer", "SimConfig", "SimVehicle", "run_sim_process", "free_udp_port",
           "ScriptClient"]

_WHERE = {"SimServer": "server", "SimConfig": "server", "SimVehicle": "vehicle",
          "run_sim_process": "launch", "free_udp_port": "launch", "ScriptClient": "launch"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
