"""``uam-offboard fly MISSION``: fly a mission through MAVSDK (PX4, or the built-in sim).

The mission (and every flag) is validated before anything connects: a bad file exits 2 with
one line, without arming. ``--sim`` starts ``uam-offboard sim`` as a child process on free
ports with the mission's sim settings, flies against it and stops it at the end;
``--speed X`` runs that sim at X times wall time and the app's clock with it (the same flight
in sim time, ``app/clock.py``), ``--sim-config FILE`` hands the sim a settings file (the
simulated vehicle's truth, wind, PX4 gains: ``sim/server.py`` SimSettings).
Exit codes (docs/flying.md): 0 completed and landed; 1 not completed, an app-side failsafe
(the vehicle was left holding or landing); 2 bad mission or flags; 3 refused before flight,
the vehicle untouched; 4 the pilot took over; 5 PX4's own failsafe took over; 6 completed
but the flight log is incomplete; 70 internal error; 128 + signal (130 SIGINT, 143 SIGTERM,
129 SIGHUP) after hold, land, disarm.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
from pathlib import Path

from uam_offboard.app.clock import MAX_SPEED, SANE_SPEED

__all__ = ["register", "run"]


# fly --odometry: link/vehicle.py's ODOMETRY_PATHS (not imported here: the CLI parses its
# flags without loading MAVSDK; a unit test keeps the two equal)
ODOMETRY_CHOICES = ("poll", "struct", "telemetry", "direct", "off")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fly", help="fly a mission (PX4 over MAVSDK, or --sim)",
        description="Fly a mission file with the CNGFTSM controller (or another one) through "
        "PX4 attitude setpoints over MAVSDK: connect, health, arm, take off, offboard, track, "
        "land, disarm. Ctrl-C, SIGTERM, SIGHUP: hold, land, disarm. A mode or arm change the app did "
        "not command: the app sends nothing more (exit 4, or 5 for PX4's failsafe). "
        "See docs/flying.md.")
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (docs/missions.md)")
    p.add_argument("--connect", metavar="URL", default=None,
                   help="MAVSDK connection URL (default udpin://0.0.0.0:14540, PX4 SITL's; "
                   "serial:///dev/ttyACM0:921600 for a Pixhawk)")
    p.add_argument("--sim", action="store_true",
                   help="start the built-in simulator on free ports and fly against it")
    p.add_argument("--speed", type=float, metavar="X",
                   help=f"with --sim: the simulator runs X times faster than the wall clock "
                   f"and the app's clock with it, the same flight in sim time "
                   f"(0.25 .. {MAX_SPEED:g}; above {SANE_SPEED:g} a warning: the limit "
                   "measured on 2 cores, docs/flying.md)")
    p.add_argument("--sim-config", metavar="FILE",
                   help="with --sim: the simulator's settings file (the simulated vehicle "
                   "where it differs from the controller's model, wind speeds, gusts and "
                   "Dryden intensity, PX4's attitude gains, the arm servo, MPC_THR_HOVER, "
                   "joint telemetry); `campaign --run K --write-mission` writes one")
    p.add_argument("--summary", metavar="PATH", help="write the flight summary JSON here")
    p.add_argument("--log-dir", metavar="DIR", default="logs",
                   help="directory of the flight logs (default ./logs, created)")
    p.add_argument("--quiet", action="store_true",
                   help="no live dashboard and no printed summary (scripts, CI)")
    p.add_argument("--wind", type=int, metavar="GEAR",
                   help="sim wind gear 0, 1, 2: a constant gear (overrides the mission's "
                   "sim.wind_gear and its sim.wind_schedule)")
    p.add_argument("--sensors", metavar="PROFILE",
                   help="sim sensor profile ideal, indoor_mocap or gps_outdoor (overrides "
                   "sim.sensors)")
    p.add_argument("--controller", metavar="NAME",
                   help="cngftsm, ngftsm, sm or smpid (overrides controller.name)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="control loop rate 10..250 Hz (overrides loop_rate_hz)")
    p.add_argument("--vehicle", metavar="FILE",
                   help="vehicle YAML for the controller's model (and the sim); default: "
                   "the paper's vehicle")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a mission key (dotted, VALUE is YAML); repeatable")
    p.add_argument("--hover-thrust", type=float, metavar="U",
                   help="hover thrust 0.1..0.8 (normalised) to use instead of the vehicle's "
                   "MPC_THR_HOVER; required when the vehicle's cannot be read")
    p.add_argument("--allow-unsafe-failsafe", action="store_true",
                   help="fly even when the vehicle's offboard-loss failsafe is disabled, "
                   "unknown, Terminate/Disarm, or slower than 2 s (COM_OBL_RC_ACT, "
                   "COM_OF_LOSS_T; docs/flying.md)")
    p.add_argument("--odometry", default="poll", choices=ODOMETRY_CHOICES, metavar="PATH",
                   help="how the vehicle's ODOMETRY reaches the loop: poll (default: read "
                   "at each tick), struct, telemetry or direct (a callback per message), "
                   "off (the older LOCAL_POSITION_NED + ATTITUDE_QUATERNION streams; "
                   "docs/flying.md)")
    p.set_defaults(func=run)


MIN_SPEED = 0.25     # fly --sim --speed below this is refused [x real time]


def _check_sim_flags(args: argparse.Namespace) -> None:
    """``--speed`` and ``--sim-config`` need ``--sim`` (a real vehicle runs in real time and
    has no settings file); the speed's range; the settings file read and checked now, so a
    bad one exits 2 before anything starts."""
    from uam_offboard.errors import ConfigError

    speed = getattr(args, "speed", None)
    if speed is not None:
        if not args.sim:
            raise ConfigError("<command line>", "--speed", "needs --sim: a real vehicle runs "
                              "in real time", speed)
        if not (math.isfinite(speed) and MIN_SPEED <= speed <= MAX_SPEED):
            raise ConfigError("<command line>", "--speed", f"expected {MIN_SPEED:g} .. "
                              f"{MAX_SPEED:g} (times the wall clock)", speed)
        if speed > SANE_SPEED:
            print(f"uam-offboard fly: warning: --speed {speed:g} is above {SANE_SPEED:g}, the "
                  "highest speed at which the polygon flew as in real time on a 2-core host "
                  "(docs/flying.md); the sim may fall behind and the flight differ",
                  file=sys.stderr)
    cfg = getattr(args, "sim_config", None)
    if cfg is not None:
        if not args.sim:
            raise ConfigError("<command line>", "--sim-config", "needs --sim (a settings "
                              "file of the built-in simulator)", cfg)
        from uam_offboard.sim.launch import sim_settings_args

        args.sim_settings_args = sim_settings_args(cfg)     # ConfigError naming file, key


def _setup_logging(log_dir: Path) -> logging.Handler:
    """Our log (and MAVSDK's, routed into it) goes to ``LOG_DIR/uam-offboard.log``, never to
    the terminal: the dashboard shows what matters."""
    handler = logging.FileHandler(log_dir / "uam-offboard.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("uam_offboard")
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False
    return handler


def run(args: argparse.Namespace) -> int:
    from uam_offboard.errors import ConfigError
    from uam_offboard.mission import load_mission
    from uam_offboard.mission.cli import parse_overrides, vehicle_limits

    overrides = parse_overrides(args.overrides)
    if args.wind is not None:
        overrides["sim.wind_gear"] = args.wind     # a constant gear: replaces a schedule
    if getattr(args, "sensors", None) is not None:
        overrides["sim.sensors"] = args.sensors
    if args.controller is not None:
        overrides["controller.name"] = args.controller
    if args.rate is not None:
        overrides["loop_rate_hz"] = args.rate
    mission = load_mission(args.mission, overrides or None,
                           vehicle=vehicle_limits(args.vehicle))
    if args.sim and args.connect:
        raise ConfigError("<command line>", "--connect", "give --connect or --sim, not both",
                          args.connect)
    _check_sim_flags(args)
    if args.vehicle:
        from uam_offboard.model.params import load_vehicle_file

        params, _ = load_vehicle_file(args.vehicle)
    else:
        from uam_offboard.model.params import UamParams

        params = UamParams.paper()
    from uam_offboard.app.preflight import PreflightPolicy, PreflightRefused, check_log_dir

    try:
        policy = PreflightPolicy(hover_thrust_norm=args.hover_thrust,
                                 allow_unsafe_failsafe=args.allow_unsafe_failsafe)
    except ValueError as exc:
        raise ConfigError("<command line>", "--hover-thrust", str(exc), has_got=False) from None
    args.preflight_policy = policy
    args.overrides_applied = overrides
    try:   # before connecting: an unwritable log folder is a refusal (exit 3), in one line
        log_dir = check_log_dir(args.log_dir)
    except PreflightRefused as exc:
        print(f"uam-offboard fly: refused: {exc}", file=sys.stderr)
        return exc.exit_code
    if args.summary:
        parent = Path(args.summary).resolve().parent
        if not parent.is_dir():
            raise ConfigError("<command line>", "--summary", f"directory {parent} does not "
                              "exist", args.summary)
    handler = _setup_logging(log_dir)
    try:
        if args.sim:
            return _fly_with_sim(args, mission, params, log_dir)
        from uam_offboard.link import DEFAULT_URL

        return _fly(args, mission, params, log_dir, args.connect or DEFAULT_URL, None)
    finally:
        logging.getLogger("uam_offboard").removeHandler(handler)
        handler.close()


def _fly_with_sim(args, mission, params, log_dir: Path) -> int:
    from uam_offboard.sim.launch import free_udp_port, run_sim_process

    s = mission.sim
    sim_args = s.sim_args()     # wind (constant or schedule), disturbance, seed, sensors
    if args.vehicle:
        sim_args += ["--vehicle", args.vehicle]
    if getattr(args, "speed", None) is not None:
        from uam_offboard.sim.server import CATCH_UP_WALL_S
        # the app's clock runs free at X x wall: a sim that fell behind must catch up, not
        # re-anchor and stay behind it (app/clock.py)
        sim_args += ["--speed", f"{args.speed:g}", "--max-lag", f"{CATCH_UP_WALL_S:g}"]
    sim_args += getattr(args, "sim_settings_args", [])
    port, gcs = free_udp_port(), free_udp_port()
    if not args.quiet:
        wind = f"wind gear {s.wind_gear}" if s.wind_schedule is None else \
            f"wind schedule {s.wind_schedule_text()}"
        more = f", speed x{args.speed:g}" if getattr(args, "speed", None) else ""
        if getattr(args, "sim_config", None):
            more += f", settings {args.sim_config}"
        print(f"starting the simulator ({wind}, disturbance {s.disturbance}, sensors "
              f"{s.sensors}{more})", flush=True)
    with run_sim_process(offboard_port=port, gcs_port=gcs, args=sim_args) as sim:
        logging.getLogger(__name__).info("sim ready: %s", sim.ready)
        return _fly(args, mission, params, log_dir, f"udpin://127.0.0.1:{port}", s.wind_gear)


def _fly(args, mission, params, log_dir: Path, url: str, wind_gear) -> int:
    from uam_offboard.app.dashboard import Dashboard
    from uam_offboard.app.preflight import EXIT_REFUSED
    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.app.summary import format_summary, write_summary

    speed = float(getattr(args, "speed", None) or 1.0) if args.sim else 1.0
    opts = FlyOptions(connect=url, log_dir=str(log_dir), summary_path=args.summary,
                      quiet=args.quiet, sim_wind_gear=wind_gear,
                      preflight=args.preflight_policy, speed=speed, odometry=args.odometry)
    dash = Dashboard(enabled=not args.quiet)
    meta = {"vehicle": args.vehicle or "paper", "sim": bool(args.sim),
            "overrides": dict(args.overrides_applied)}
    if wind_gear is not None:
        meta["sim_wind_gear"] = wind_gear
    if args.sim:
        meta["sim_sensors"] = mission.sim.sensors
        meta["sim_speed"] = speed
        if getattr(args, "sim_config", None):
            meta["sim_config"] = str(args.sim_config)
        if mission.sim.wind_schedule is not None:
            meta["sim_wind_schedule"] = mission.sim.wind_schedule_text()
    runner = FlightRunner(mission, opts, params=params, dashboard=dash, meta=meta)
    summary = asyncio.run(runner.run())
    if args.summary:
        write_summary(args.summary, summary)
    if summary["exit_code"] == EXIT_REFUSED:   # one line (the dashboard already said it)
        if args.quiet:
            print(f"uam-offboard fly: {summary['end']}", file=sys.stderr)
        return EXIT_REFUSED
    if not args.quiet:
        print(format_summary(summary), flush=True)
    elif summary["exit_code"] != 0:
        print(f"uam-offboard fly: {summary['end']}", file=sys.stderr)
    return int(summary["exit_code"])
