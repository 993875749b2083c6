"""The control-loop watchdog: a thread, outside the event loop, that commands Hold when the
loop stops ticking.

Why a thread, and why it must command the vehicle itself: while offboard is active MAVSDK
re-sends the last setpoint at 20 Hz from its own C++ thread whenever the app sends none
(docs/flying.md, MAVLINK_NOTES.md). A hung or blocked event loop therefore does *not* starve
the autopilot of setpoints and PX4's offboard-loss failsafe never fires: the vehicle flies
the last attitude and thrust, stale, for as long as the stall lasts. So the deadman has to
live in the app but outside the loop. Each tick the loop calls :meth:`LoopWatchdog.kick`;
the thread wakes every ``timeout_s / 5`` and, if armed and the last kick is older than
``timeout_s``, calls ``on_trip`` once, *on this thread*. The app's ``on_trip`` is
:meth:`uam_offboard.link.VehicleLink.stop_offboard_blocking`: MAVSDK's synchronous
``offboard.stop()`` on the same plugin object, which stops MAVSDK's re-sending first and then
asks for Hold, without any help from the blocked loop.

Time: ``timeout_s`` and the gaps are on ``clock``, the flight's clock (``app/clock.py``: at
``fly --sim --speed X`` sim seconds, so the deadman allows the same sim-time stall at every
speed); the thread's own wake-ups are wall time, ``check_period_s`` converted by the clock's
``wall_span`` when it has one.

Limits: the thread needs the GIL. A loop blocked in Python code or in a call that releases
the GIL (sleeping, I/O, most C extensions) lets it run within the interpreter's switch
interval (5 ms); a C extension that holds the GIL for seconds would block it too.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable

__all__ = ["LoopWatchdog"]

log = logging.getLogger(__name__)


class LoopWatchdog(threading.Thread):
    """Deadman for the control loop (see the module docstring).

    ``on_trip(stall_s) -> str`` runs on the watchdog thread, once; its return value (what
    it did) is kept in :attr:`action` and passed to ``on_tripped(stall_s, action)``, which
    the app uses to tell the event loop (``loop.call_soon_threadsafe``).
    """

    def __init__(self, timeout_s: float, on_trip: Callable[[float], str], *,
                 on_tripped: Callable[[float, str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, check_period_s: float | None = None):
        super().__init__(name="uam-loop-watchdog", daemon=True)
        if not timeout_s > 0.0:
            raise ValueError(f"watchdog timeout_s: expected > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.check_period_s = float(check_period_s or timeout_s / 5.0)   # on ``clock``
        span = getattr(clock, "wall_span", None)
        self._wait_wall_s = span(self.check_period_s) if span else self.check_period_s
        self._on_trip = on_trip
        self._on_tripped = on_tripped
        self._clock = clock
        self._last_kick = clock()
        self._armed = False
        self._quit = threading.Event()
        self.tripped = False
        self.stall_s = 0.0
        self.tripped_at_s = float("nan")
        self.action = ""
        self.worst_gap_s = 0.0          # longest gap between kicks seen while armed

    def kick(self) -> None:
        """Called by the loop every tick (one float store)."""
        self._last_kick = self._clock()

    def arm(self) -> None:
        """Start watching (when the app takes charge: offboard engaged)."""
        self._last_kick = self._clock()
        self._armed = True

    def disarm(self) -> None:
        self._armed = False

    @property
    def armed(self) -> bool:
        return self._armed

    def stop(self) -> None:
        self._quit.set()

    async def stop_and_join(self, timeout_s: float = 8.0) -> None:
        """Stop, and wait (off the event loop) for the thread to end: a trip in progress is
        inside its action (the app's: MAVSDK's ``offboard.stop()``, answered within ~3 s),
        which must finish before the link it uses is closed."""
        self.stop()
        if self.is_alive():
            await asyncio.get_running_loop().run_in_executor(None, self.join, timeout_s)

    def stall_text(self) -> str:
        """The flight's abort reason once tripped."""
        return (f"control loop stalled {self.stall_s:.2f} s (> {self.timeout_s:g} s): the "
                "watchdog stopped the setpoints and commanded Hold")

    def run(self) -> None:
        while not self._quit.wait(self._wait_wall_s):
            if not self._armed or self.tripped:
                continue
            gap = self._clock() - self._last_kick
            if gap > self.worst_gap_s:
                self.worst_gap_s = gap
            if gap > self.timeout_s:
                self._trip(gap)

    def _trip(self, gap: float) -> None:
        self.tripped = True
        self.stall_s = gap
        self.tripped_at_s = self._clock()
        log.critical("watchdog: control loop silent for %.3f s (> %.3f s): commanding Hold",
                     gap, self.timeout_s)
        try:
            self.action = self._on_trip(gap)
        except Exception as exc:  # noqa: BLE001 - the thread must survive to report it
            self.action = f"watchdog action failed: {type(exc).__name__}: {exc}"
            log.exception("watchdog action failed")
        log.critical("watchdog: %s", self.action)
        if self._on_tripped is not None:
            try:
                self._on_tripped(gap, self.action)
            except RuntimeError as exc:  # the event loop may be closed already
                log.warning("watchdog could not notify the loop: %s", exc)
