"""``uam-offboard check MISSION``: validate a mission file and print its plan.

Exit 0 with the plan (rich table, or ``--json``); a bad file raises MissionError, which
``uam_offboard.cli.main`` turns into exit 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import json

import yaml

from uam_offboard.errors import MissionError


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
    p.set_defaults(func=run)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise MissionError("<command line>", "--set", "expected KEY=VALUE "
                               "(e.g. sim.wind_gear=2)", item)
        try:
            out[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise MissionError("<command line>", key.strip(), "expected a YAML value",
                               text) from None
    return out


def run(args: argparse.Namespace) -> int:
    from uam_offboard.mission import load_mission

    mission = load_mission(args.mission, parse_overrides(args.overrides) or None)
    plan = mission.plan()
    if args.json:
        print(json.dumps(plan.as_dict(), indent=2))
    else:
        from rich.console import Console

        console = Console()
        console.print(plan)
        console.print(f"[green]ok[/green]: {args.mission} is a valid mission")
    return 0
