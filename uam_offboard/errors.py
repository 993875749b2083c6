"""The project's small exception hierarchy. Exceptions are for the edges (files, links,
command line); inside control loops validity is data (see ``control``)."""

from __future__ import annotations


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
        where = str(file) if file else "<config>"
        if line is not None:
            where += f":{line}"
        msg = f"{where}: "
        if key:
            msg += f"{key}: "
        msg += expected
        if has_got:
            msg += f", got {got!r}"
        super().__init__(msg)


class MissionError(ConfigError):
    """A mission file is wrong (same message shape as ConfigError)."""


class LinkError(UamError, ConnectionError):
    """The MAVLink/MAVSDK link failed: no vehicle, no health, a refused command."""


class SafetyAbort(UamError):
    """A flight was ended by a safety rule (geofence, stale telemetry, watchdog)."""
