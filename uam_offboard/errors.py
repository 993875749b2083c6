"""The project's small exception hierarchy. Exceptions are for the edges (files, links,
command line); inside control loops validity is data (see ``control``)."""

from __future__ import annotations

import reprlib

# A message is one line of bounded length whatever the file holds: the value shown after
# "got" is cut like reprlib does, and control characters in a key or file name are escaped.
_GOT_REPR = reprlib.Repr()
_GOT_REPR.maxstring = 60
_GOT_REPR.maxother = 60
_GOT_REPR.maxlong = 40
_GOT_REPR.maxlist = _GOT_REPR.maxtuple = 8
_GOT_REPR.maxdict = _GOT_REPR.maxset = 6
_GOT_REPR.maxlevel = 3
_MAX_PART = 120   # [characters] of a key or of a file name shown


def one_line(text: object, limit: int = _MAX_PART) -> str:
    """``text`` with control characters escaped (a YAML key may hold a newline) and cut to
    ``limit`` characters."""
    s = str(text)
    if not s.isprintable():
        s = "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)
    return s if len(s) <= limit else s[:limit - 3] + "..."


def short_repr(value: object) -> str:
    """A bounded repr of a value from a file (a 5000-digit int, a 200 KiB string)."""
    try:
        return one_line(_GOT_REPR.repr(value), 2 * _MAX_PART)
    except Exception:   # noqa: BLE001 - a repr of hostile data must never break the message
        return f"<{type(value).__name__}>"


class UamError(Exception):
    """Base of every error this package raises on purpose."""


class ConfigError(UamError, ValueError):
    """A vehicle, mission or controller file (or flag) is wrong.

    The message always names the file, the key (dotted path), the line where known,
    and what was expected, e.g.
    ``missions/x.yaml:12: segments[1].speed_m_s: expected a number > 0, got -1``.
    """

    def __init__(self, file: str | None, key: str | None, expected: str,
                 got: object = None, line: int | None = None, *, has_got: bool = True):
        self.file = file
        self.key = key
        self.line = line
        self.expected = expected
        self.got = got
        where = one_line(file, 240) if file else "<config>"
        if line is not None:
            where += f":{line}"
        msg = f"{where}: "
        if key:
            msg += f"{one_line(key)}: "
        msg += one_line(expected, 400)
        if has_got:
            msg += f", got {short_repr(got)}"
        super().__init__(msg)


class MissionError(ConfigError):
    """A mission file is wrong (same message shape as ConfigError)."""


class LinkError(UamError, ConnectionError):
    """The MAVLink/MAVSDK link failed: no vehicle, no health, a refused command."""


class SafetyAbort(UamError):
    """A flight was ended by a safety rule (geofence, stale telemetry, watchdog)."""
