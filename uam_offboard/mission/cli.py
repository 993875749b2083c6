"""``uam-offboard check MISSION``: validate a mission file and print its plan.

Exit 0 with the plan (rich table, or ``--json``); a bad file raises MissionError, which
``uam_offboard.cli.main`` turns into exit 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import io
import json
from typing import TYPE_CHECKING

from uam_offboard.config import parse_yaml
from uam_offboard.errors import ConfigError, MissionError

if TYPE_CHECKING:   # importing the mission package here would load it for --help
    from uam_offboard.mission.plan import Plan


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check", help="validate a mission file and print its plan",
        description="Validate a mission file (every key, the reference against the safety "
                    "limits) and print what it asks of the vehicle: duration, path length, "
                    "peak speed, acceleration and tilt needed, per segment.")
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (see docs/missions.md)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key (dotted, e.g. sim.wind_gear=2; VALUE is YAML); "
                        "repeatable")
    p.add_argument("--vehicle", metavar="FILE",
                   help="vehicle YAML the thrust limits are checked against (mass, hover "
                        "thrust); default: the paper's vehicle at hover thrust 0.5")
    p.set_defaults(func=run)


def vehicle_limits(path: str | None):
    """The :class:`~uam_offboard.mission.vehicle.VehicleLimits` of a vehicle file (its
    ``model:`` mass and its ``propulsion:`` hover thrust, THR_MDL_FAC and ceiling, as the
    simulator reads them), or the paper's vehicle for None. Errors name the vehicle file."""
    from uam_offboard.mission.vehicle import VehicleLimits

    if path is None:
        return VehicleLimits.paper()
    from uam_offboard.model.params import load_vehicle_file
    from uam_offboard.model.propulsion import PropulsionParams

    params, prop_raw = load_vehicle_file(path)
    prop = PropulsionParams.from_mapping(prop_raw, file=str(path))
    return VehicleLimits.from_params(
        params, hover_thrust_norm=prop.hover_thrust_norm, thr_mdl_fac=prop.thr_mdl_fac,
        max_thrust_norm=prop.max_thrust_norm,
        source=f"vehicle {path}: {params.total_mass_kg:g} kg, hover thrust "
               f"{prop.hover_thrust_norm:g}")


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise MissionError("<command line>", "--set", "expected KEY=VALUE "
                               "(e.g. sim.wind_gear=2)", item)
        try:
            out[key.strip()] = parse_yaml(text, "<command line>")[0]
        except ConfigError as exc:
            raise MissionError("<command line>", key.strip(), f"expected a YAML value "
                               f"({exc.expected})", text) from None
    return out


def run(args: argparse.Namespace) -> int:
    from uam_offboard.mission import load_mission

    vehicle = vehicle_limits(args.vehicle)
    mission = load_mission(args.mission, parse_overrides(args.overrides) or None,
                           vehicle=vehicle)
    plan = mission.plan()
    if args.json:
        print(json.dumps(plan.as_dict(), indent=2))
    else:
        from rich.console import Console

        console = Console()
        console.print(plan_renderable(plan))
        console.print(f"[green]ok[/green]: {args.mission} is a valid mission")
    return 0


# --------------------------------------------------------------------------- rendering
def plan_renderable(plan: Plan):
    """The plan as a rich renderable: a head, the figures and the segments table."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    head = Text()
    head.append(f"{plan.name}", style="bold")
    head.append(f"  ({plan.source_file})")
    if plan.description:
        head.append(f"\n{plan.description}")

    figs = Table(title="plan of the tracking phase", show_header=False, box=None,
                 pad_edge=False)
    figs.add_column("figure", style="cyan")
    figs.add_column("value")
    figs.add_row("duration", f"{plan.duration_s:.2f} s")
    figs.add_row("path length", f"{plan.path_length_m:.3f} m")
    figs.add_row("peak speed", f"{plan.peak_speed_m_s:.3f} m/s")
    figs.add_row("peak acceleration", f"{plan.peak_acc_m_s2:.3f} m/s^2")
    figs.add_row("peak jerk", f"{plan.peak_jerk_m_s3:.3f} m/s^3")
    figs.add_row("peak tilt needed", f"{plan.peak_tilt_deg:.2f} deg "
                 f"(limit {plan.safety['max_tilt_deg']:g} deg)")
    figs.add_row("start point", f"{list(plan.start_pos_m)} m from home (z up)")
    figs.add_row("altitude range", f"{plan.altitude_range_m[0]:.2f} .. "
                 f"{plan.altitude_range_m[1]:.2f} m")
    figs.add_row("farthest from home", f"{plan.max_distance_from_home_m:.2f} m horizontally")
    figs.add_row("arm", f"{plan.arm}; peak joint rate {plan.peak_arm_rate_rad_s:.3f} rad/s")
    gains = ", ".join(f"{k}={v}" for k, v in plan.gains.items()) or "defaults"
    figs.add_row("controller", f"{plan.controller} (gains: {gains})")
    figs.add_row("loop rate", f"{plan.loop_rate_hz:g} Hz")
    s = plan.safety
    figs.add_row("safety", f"geofence {s['geofence']}; min altitude {s['min_altitude_m']:g}"
                 f" m; max speed {s['max_speed_m_s']:g} m/s; tilt <= {s['max_tilt_deg']:g}"
                 f" deg; thrust {s['thrust_min_norm']:g}..{s['thrust_max_norm']:g}; stale "
                 f"telemetry {s['stale_telemetry_s']:g} s; watchdog "
                 f"{s['watchdog_timeout_s']:g} s; link lost {s['link_lost_s']:g} s")
    k = plan.takeoff
    figs.add_row("takeoff", f"{k['method']} to {k['altitude_m']:g} m, climb "
                 f"{k['climb_speed_m_s']:g} m/s, settle {k['settle_s']:g} s")
    m = plan.sim
    figs.add_row("sim only", f"wind gear {m['wind_gear']}, disturbance {m['disturbance']},"
                 f" turbulence {'on' if m['turbulence'] else 'off'}, seed {m['seed']}")

    segs = Table(title="segments (peaks per segment)")
    for col, just in (("#", "right"), ("type", "left"), ("t0 s", "right"),
                      ("t1 s", "right"), ("len m", "right"), ("v m/s", "right"),
                      ("a m/s^2", "right"), ("tilt°", "right")):
        segs.add_column(col, justify=just, no_wrap=True)
    segs.add_column("what", justify="left")
    for sp in plan.segments:
        segs.add_row(str(sp.index), sp.type, f"{sp.start_s:.2f}", f"{sp.end_s:.2f}",
                     f"{sp.path_length_m:.3f}", f"{sp.peak_speed_m_s:.3f}",
                     f"{sp.peak_acc_m_s2:.3f}", f"{sp.peak_tilt_deg:.2f}", sp.detail)
    parts = [head, figs, segs]
    if plan.discontinuities:
        warn = Text("the reference jumps (not flyable as is):\n", style="yellow")
        warn.append("\n".join(f"  - {d}" for d in plan.discontinuities))
        parts.append(warn)
    return Group(*parts)


def format_plan(plan: Plan, width: int = 110) -> str:
    """The plan as plain text (the table ``check`` prints, without colours)."""
    from rich.console import Console

    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False).print(
        plan_renderable(plan))
    return buf.getvalue()
