"""``uam-offboard`` command line: ``main(argv) -> exit code``.

Each subcommand lives beside the code it drives, in a module exposing
``register(subparsers)`` that adds its parser and sets ``func(args) -> int``.
Modules are imported lazily-by-list so that ``--help`` stays fast and one broken
optional dependency does not take the whole tool down.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from uam_offboard import __version__
from uam_offboard.errors import ConfigError, UamError

# (module, what it adds) in the order shown by --help
_COMMAND_MODULES = (
    "uam_offboard.app.cli",        # fly
    "uam_offboard.mission.cli",    # check
    "uam_offboard.sim.cli",        # sim
    "uam_offboard.study.cli",      # reproduce
    "uam_offboard.records.cli",    # report, replay
    "uam_offboard.model.cli",      # demo (plant demo)
    "uam_offboard.campaign.cli",   # campaign
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uam-offboard",
        description="CNGFTSM + RBF offboard control for aerial manipulators on PX4.",
    )
    parser.add_argument("--version", action="version", version=f"uam-offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            parts = name.split(".")
            owners = {".".join(parts[:i]) for i in range(2, len(parts) + 1)}
            if exc.name in owners:  # the subcommand (or its package) is not in this build
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"uam-offboard {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except UamError as exc:
        print(f"uam-offboard {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
