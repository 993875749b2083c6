"""``uam-offboard sim``: the built-in simulator on loopback, speaking MAVLink like PX4 SITL.

Prints ``READY offboard=14540 gcs=14550 offboard_local=14580 gcs_local=18570 sysid=1
instances=1 mode=speed1`` on stdout once its sockets are bound, a one-line live status on
stderr (unless ``--quiet``), and ``STATS {json}`` on stdout when it stops (Ctrl-C, SIGTERM or
``--duration``).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

__all__ = ["register", "run", "build_config"]

_FLAG_TO_FIELD = {
    "vehicle": "vehicle_file", "wind": "wind_gear", "disturbance": "disturbance",
    "turbulence": "turbulence", "arm_mode": "arm_mode", "attitude": "attitude",
    "speed": "speed",
    "lockstep": "lockstep", "lockstep_quantum_ms": "lockstep_quantum_ms",
    "instances": "instances", "seed": "seed", "offboard_port": "offboard_port",
    "gcs_port": "gcs_port", "offboard_local_port": "offboard_local_port",
    "gcs_local_port": "gcs_local_port", "bind": "bind", "physics_hz": "physics_hz",
    "telemetry_hz": "telemetry_hz", "duration": "duration_s", "sensors": "sensors",
    "wind_schedule": "wind_schedule", "wind_from": "wind_schedule_from",
    "wind_direction": "wind_to_azimuth_deg", "config": "settings_file",
    "max_lag": "max_lag_wall_s",
}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim", help="run the built-in MAVLink simulator (PX4 SITL ports)",
        description="The aerial-manipulator simulator behind MAVLink 2 links like PX4 SITL: "
        "offboard/API -> 127.0.0.1:14540(+i), GCS -> 127.0.0.1:14550. See docs/simulator.md.")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle YAML (default: the paper's)")
    p.add_argument("--wind", type=int, metavar="GEAR", help="fan gear 0, 1, 2 (default 0)")
    p.add_argument("--wind-schedule", metavar="T:GEAR,...",
                   help="the fan by time, e.g. 0:0,20:1,30:2+turb (s from --wind-from; "
                   "'+turb' = Dryden turbulence on); replaces --wind and --turbulence")
    p.add_argument("--wind-from", choices=("takeoff", "start"),
                   help="origin of the schedule's times: the first lift-off (default) or "
                   "sim time 0")
    p.add_argument("--wind-direction", type=float, metavar="DEG",
                   help="azimuth the wind blows towards, NED (0 north, 90 east; default 90)")
    p.add_argument("--sensors", choices=("ideal", "indoor_mocap", "gps_outdoor"),
                   help="sensor profile of the reported state: the truth (ideal), a motion-"
                   "capture lab feeding EKF2 (indoor_mocap, default) or GNSS outdoors "
                   "(see docs/simulator_physics.md)")
    p.add_argument("--disturbance", choices=("paper", "none"),
                   help="Eq. (39)-(40) disturbance (default none)")
    p.add_argument("--turbulence", action="store_true", default=None,
                   help="Dryden turbulence on top of the wind")
    p.add_argument("--arm-mode", choices=("servo", "swing"),
                   help="joints follow DO_SET_ACTUATOR (servo, default) or the paper's swing")
    p.add_argument("--attitude", choices=("px4", "ngftsm", "cngftsm"),
                   help="inner attitude loop: PX4-like (default) or the paper's Eq. (24)-(25)")
    p.add_argument("--speed", type=float, metavar="X",
                   help="sim time runs X times wall time (default 1)")
    p.add_argument("--max-lag", type=float, metavar="S",
                   help="behind its schedule by more than S wall seconds the sim re-anchors "
                   "and runs late; less, it catches up (default 0.1; fly --sim --speed: 1)")
    p.add_argument("--lockstep", action="store_true", default=None,
                   help="deterministic: advance only as far as the client releases with "
                   "SYSTEM_TIME (see docs/simulator.md)")
    p.add_argument("--lockstep-quantum-ms", type=int, metavar="MS",
                   help="lockstep time quantum (default 4 ms)")
    p.add_argument("--instances", type=int, metavar="N",
                   help="vehicles (sysid 1+i, offboard port +i, local ports +i)")
    p.add_argument("--seed", type=int, metavar="S", help="seed (instance i: S+i)")
    p.add_argument("--offboard-port", type=int, metavar="P",
                   help="offboard/API client port (default 14540)")
    p.add_argument("--gcs-port", type=int, metavar="P", help="GCS client port (default 14550)")
    p.add_argument("--offboard-local-port", type=int, metavar="P",
                   help="local offboard port (default 14580, like PX4; 0 = any)")
    p.add_argument("--gcs-local-port", type=int, metavar="P",
                   help="local GCS port (default 18570, like PX4; 0 = any)")
    p.add_argument("--bind", metavar="ADDR", help="bind address (default 127.0.0.1)")
    p.add_argument("--physics-hz", type=float, metavar="HZ", help="physics rate (default 1000)")
    p.add_argument("--telemetry-hz", type=float, metavar="HZ",
                   help="rate of the fast offboard streams (default 50)")
    p.add_argument("--home", metavar="LAT,LON,ALT",
                   help="home latitude, longitude (deg) and AMSL altitude (m)")
    p.add_argument("--config", metavar="FILE",
                   help="settings file: what the flags cannot say (the simulated vehicle's "
                   "model and propulsion where they differ from --vehicle, wind speeds, "
                   "gusts and Dryden intensity, PX4's attitude gains, the arm servo, the "
                   "reported MPC_THR_HOVER, no joint telemetry); see docs/simulator.md")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S s of sim time")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--exit-with-parent", type=int, metavar="PID",
                   help="stop cleanly when process PID (the launcher) is gone: a child sim "
                   "in its own session must not outlive an app killed with -9")
    p.set_defaults(func=run)


def build_config(args: argparse.Namespace):
    from uam_offboard.errors import ConfigError
    from uam_offboard.sim.server import config_from_mapping

    values = {field: getattr(args, flag) for flag, field in _FLAG_TO_FIELD.items()
              if getattr(args, flag, None) is not None}
    if getattr(args, "wind_schedule", None) is not None and (
            getattr(args, "wind", None) is not None or getattr(args, "turbulence", None)):
        raise ConfigError("<command line>", "--wind-schedule", "give --wind-schedule or "
                          "--wind/--turbulence, not both", args.wind_schedule)
    if getattr(args, "home", None):
        parts = args.home.split(",")
        try:
            lat, lon, alt = (float(x) for x in parts)
        except ValueError:
            raise ConfigError("<command line>", "--home", "expected LAT,LON,ALT (three numbers)",
                              args.home) from None
        values.update(home_lat_deg=lat, home_lon_deg=lon, home_alt_m=alt)
    return config_from_mapping(values)


def run(args: argparse.Namespace) -> int:
    from uam_offboard.sim.server import SimServer

    cfg = build_config(args)
    status = _StatusLine() if not args.quiet else None
    server = SimServer(cfg, status_callback=status)
    server.open()
    # handlers first: a supervisor may signal the moment it reads READY (a loaded machine
    # widens that window), and a SIGTERM then must stop the sim cleanly, not kill it
    previous = {s: signal.signal(s, lambda *_: server.stop()) for s in (signal.SIGINT,
                                                                           signal.SIGTERM)}
    print(server.ready_line(), flush=True)
    if args.exit_with_parent:
        _watch_parent(args.exit_with_parent, server.stop)
    try:
        stats = server.run()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if status is not None:
            status.close()
        server.close()
    print("STATS " + json.dumps(stats), flush=True)
    return 0


def _watch_parent(pid: int, stop) -> None:
    """A daemon thread that calls ``stop()`` once ``pid`` is no longer our parent (it died:
    we were re-parented) or no longer exists."""
    import os
    import threading

    def watch() -> None:
        while os.getppid() == pid:
            if threading.Event().wait(0.5):
                return
        stop()

    threading.Thread(target=watch, name="uam-sim-parent", daemon=True).start()


class _StatusLine:
    """One live line on stderr (rich) when it is a terminal; else a line every 5 s."""

    def __init__(self):
        from rich.console import Console

        self.console = Console(stderr=True)
        self.live = None
        self._last_plain = -1e9
        if self.console.is_terminal:
            from rich.live import Live
            from rich.text import Text

            self._text = Text
            # stdout stays ours: READY and STATS are machine-read there
            self.live = Live(Text(""), console=self.console, auto_refresh=False,
                             transient=False, redirect_stdout=False, redirect_stderr=False)
            self.live.start()

    def __call__(self, line: str) -> None:
        if self.live is not None:
            self.live.update(self._text(line), refresh=True)
            return
        now = time.monotonic()
        if now - self._last_plain >= 5.0:
            self._last_plain = now
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
