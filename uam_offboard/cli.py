"""``uam-offboard`` command line: ``main(argv) -> exit code``.

Each subcommand lives beside the code it drives, in a module exposing
``register(subparsers)`` that adds its parser and sets ``func(args) -> int``.
Modules are imported lazily-by-list so that ``--help`` stays fast and one broken
optional dependency does not take the whole tool down.

Exit codes shared by every command: 0 done; 1 a UamError (link, safety); 2 a bad file or
flag (ConfigError, one line naming file, key and what was expected); 70 an internal error
(EX_SOFTWARE): any other exception becomes one line on stderr naming the log file that holds
its traceback (:func:`internal_error_log`); 130 interrupted.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import sys
import tempfile
import traceback
from pathlib import Path

from uam_offboard import __version__
from uam_offboard.errors import ConfigError, UamError, one_line

EXIT_INTERNAL_ERROR = 70   # sysexits.h EX_SOFTWARE
ERROR_LOG_NAME = "uam-offboard-error.log"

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
    args = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"uam-offboard {getattr(args, 'command', '?')}: error: {exc}", file=sys.stderr)
        return 2
    except UamError as exc:
        print(f"uam-offboard {getattr(args, 'command', '?')}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence, see _internal_error
        return _internal_error(exc, args, argv)


# --------------------------------------------------------------------------- internal errors
def internal_error_log(args: argparse.Namespace | None) -> list[Path]:
    """Where the traceback of an internal error goes, in order of preference:

    1. a command with a log folder (``fly --log-dir``, default ``./logs``): its text log
       ``LOG_DIR/uam-offboard.log``, beside the flight's own records;
    2. ``$XDG_STATE_HOME/uam-offboard/uam-offboard-error.log`` (default
       ``~/.local/state/uam-offboard/uam-offboard-error.log``);
    3. a new temporary file (``uam-offboard-error-*.log`` in the temp folder) when neither
       can be written.
    """
    out = []
    log_dir = getattr(args, "log_dir", None)
    if log_dir:
        out.append(Path(log_dir) / "uam-offboard.log")
    state = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"),
                                                             ".local", "state")
    out.append(Path(state) / "uam-offboard" / ERROR_LOG_NAME)
    return out


def _internal_error(exc: BaseException, args, argv) -> int:
    """An exception no layer expected: one line on stderr naming the log file, the full
    traceback (with the command line and version) appended to that file, exit 70. Writing the
    log never fails the report: each place is tried in turn, then a temporary file, then (as a
    last resort) stderr itself."""
    command = getattr(args, "command", None) or "?"
    report = (f"--- {datetime.datetime.now().astimezone().isoformat(timespec='seconds')} "
              f"uam-offboard {__version__}, Python {sys.version.split()[0]}\n"
              f"command line: {' '.join(sys.argv[:1] + list(argv if argv is not None else sys.argv[1:]))}\n"
              + "".join(traceback.format_exception(exc)))
    written = None
    for path in internal_error_log(args):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("a", encoding="utf-8") as fh:
                fh.write(report)
            written = path
            break
        except OSError:
            continue
    if written is None:
        try:
            fd, name = tempfile.mkstemp(prefix="uam-offboard-error-", suffix=".log")
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(report)
            written = Path(name)
        except OSError:
            written = None
    what = one_line(f"{type(exc).__name__}: {exc}", 160)
    if written is None:
        print(f"uam-offboard {command}: internal error ({what}); no log file could be "
              "written, traceback follows", file=sys.stderr)
        print(report, file=sys.stderr, end="")
    else:
        print(f"uam-offboard {command}: internal error ({what}); the traceback is in "
              f"{written}", file=sys.stderr)
    return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
