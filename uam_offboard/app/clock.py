"""The flight's one clock: the time every rule of ``fly`` is judged on.

:class:`FlightClock` reads ``speed x`` the monotonic wall clock. At ``speed`` 1 (every real
vehicle, and ``fly --sim`` by default) it *is* ``time.monotonic`` - the event loop's clock -
so nothing changes. ``fly --sim --speed X`` starts the built-in simulator at X times wall
time (``sim/server.py``: sim time = X x wall, on absolute deadlines) and gives the app a
clock of the same speed: its ticker, watchdog, telemetry ages, stale-telemetry and lost-link
rules, the sequencer's hand-over and timeouts, the summary and the log then all run on sim
seconds, and the flight is the same flight, only X times shorter on the wall.

Why free running (``X x monotonic``) and not the vehicle's own time (SYSTEM_TIME, TIMESYNC
or the telemetry's ``time_boot_ms``): a clock read from the vehicle's messages stops when
the messages stop, so a silent vehicle would never look silent - the stale-telemetry and
lost-link rules need a clock that keeps running without the vehicle. The sim's paced loop
follows the same X x monotonic schedule from its own start, and ``fly --sim --speed`` starts
it with ``--max-lag 1`` so that after a stall it catches up rather than re-anchoring behind
this clock for good (then telemetry would look older and older). What is left is the
host's CPU: the summary's ``clock.sim_lag_s`` says how far the sim fell behind, and the loop
rate how well the app kept up (docs/flying.md, "Faster than real time").

What does not follow this clock: MAVSDK's own timeouts and retries (command resends 0.5 s
apart, 2 s to TIMEOUT, heartbeat loss after 3 s, the 20 Hz setpoint re-send) are wall-clock
inside MAVSDK, and so are the app's outer bounds around MAVSDK calls (connect, health,
parameters, command timeouts). At speed X they are X times longer in sim time: more lenient,
never stricter.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

__all__ = ["FlightClock", "SimLag", "MAX_SPEED", "SANE_SPEED"]

MAX_SPEED = 8.0       # fly --sim --speed above this is refused: the loop cannot keep up [x]
SANE_SPEED = 2.0      # above this fly warns: the polygon flies as in real time up to here on
                      # a loaded 2-core host, not at 4 (docs/flying.md) [x]


class FlightClock:
    """``clock() -> s``: ``speed x`` the wall clock (see the module docstring).

    The reading is anchored at construction so that it stays near ``time.monotonic``
    (``t = w0 + speed (w - w0)``); at ``speed`` 1 it returns the wall clock itself.
    :meth:`wall_at` converts a reading back to the wall clock (for sleeping until it),
    :meth:`wall_span` a duration.
    """

    __slots__ = ("speed", "_wall", "_w0")

    def __init__(self, speed: float = 1.0, *, wall: Callable[[], float] = time.monotonic):
        speed = float(speed)
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed: expected a finite factor > 0, got {speed!r}")
        self.speed = speed
        self._wall = wall
        self._w0 = wall()

    def __call__(self) -> float:
        if self.speed == 1.0:
            return self._wall()
        return self._w0 + (self._wall() - self._w0) * self.speed

    def wall_at(self, t_s: float) -> float:
        """The wall-clock time at which this clock reads ``t_s``."""
        if self.speed == 1.0:
            return t_s
        return self._w0 + (t_s - self._w0) / self.speed

    def wall_span(self, dt_s: float) -> float:
        """Wall seconds that ``dt_s`` seconds of this clock take."""
        return dt_s / self.speed

    async def sleep(self, dt_s: float) -> None:
        """``asyncio.sleep`` for ``dt_s`` seconds of this clock."""
        await asyncio.sleep(max(0.0, dt_s) / self.speed)

    def __repr__(self) -> str:
        return f"FlightClock(speed={self.speed:g})"


class SimLag:
    """How far a simulator's time fell behind the flight clock over a flight, from its truth
    samples (``TruthSample``: ``t_rx_s`` on the flight clock, ``time_usec`` on the sim's):
    the flight-clock time between the arrivals of the first and the latest sample minus the
    sim time between their stamps. Positive: the sim ran slower than the app's clock (e.g.
    when it overran at a high ``--speed``). :meth:`see` keeps the first sample (call it each
    tick until :attr:`first` is set); :meth:`report` is the summary's ``clock``."""

    __slots__ = ("first",)

    def __init__(self):
        self.first: tuple[float, int] | None = None     # (t_rx_s, time_usec)

    def see(self, truth) -> None:
        if self.first is None and truth is not None:
            self.first = (truth.t_rx_s, truth.time_usec)

    def report(self, speed: float, last) -> dict:
        """``speed``, ``sim_lag_s`` and ``sim_span_s`` (None without truth: a real vehicle),
        ``last``: the latest truth sample or None."""
        out = {"speed": speed, "sim_lag_s": None, "sim_span_s": None}
        if self.first is not None and last is not None:
            t_rx0, tu0 = self.first
            sim_span = (last.time_usec - tu0) * 1e-6
            out["sim_span_s"] = round(sim_span, 4)
            out["sim_lag_s"] = round((last.t_rx_s - t_rx0) - sim_span, 4)
        return out
