"""MAVSDK's own log, routed into Python's ``logging`` (logger ``uam_offboard.mavsdk``).

MAVSDK writes colour-coded lines, Debug included, to stderr unless a subscriber claims them.
:func:`route_mavsdk_log` installs one subscriber (process-wide, as MAVSDK's is) that hands
every line to ``logging`` and suppresses MAVSDK's own printing. It must run before the first
``Mavsdk`` is created; calling it again is harmless.
"""

from __future__ import annotations

import logging
import threading

__all__ = ["route_mavsdk_log", "MAVSDK_LOGGER"]

MAVSDK_LOGGER = "uam_offboard.mavsdk"
_lock = threading.Lock()
_installed = False


def route_mavsdk_log(logger_name: str = MAVSDK_LOGGER) -> None:
    """Send MAVSDK's log to ``logging.getLogger(logger_name)`` (idempotent)."""
    global _installed
    with _lock:
        if _installed:
            return
        import mavsdk

        log = logging.getLogger(logger_name)
        levels = {mavsdk.LogLevel.DEBUG: logging.DEBUG, mavsdk.LogLevel.INFO: logging.INFO,
                  mavsdk.LogLevel.WARN: logging.WARNING, mavsdk.LogLevel.ERROR: logging.ERROR}

        def handler(level, message, file, line) -> bool:
            # called on MAVSDK's threads; logging is thread-safe. True: MAVSDK prints nothing.
            lv = levels.get(level, logging.INFO)
            if log.isEnabledFor(lv):
                log.log(lv, "%s", message)
            return True

        mavsdk.log_subscribe(handler)
        _installed = True
