"""Fixed-rate ticks on absolute deadlines of the event loop's clock, with timing statistics.

Deadlines are ``t0 + k T``: a late tick never shifts the ones after it (no drift). A tick that
starts one period or more late counts the deadlines it missed as overruns, runs at once (as
the tick of the latest deadline not after now) and the schedule continues on the grid. :class:`TickStats` keeps every tick's lateness (start minus
deadline), period (start minus the previous start) and compute time (wall, and the loop
thread's CPU time) in preallocated rings for the summary.

Waiting: ``asyncio.sleep`` sleeps in ``epoll`` whose timeout Python rounds *up* to whole
milliseconds, so a tick would start 0-1 ms late at random. With ``precise=True`` (default)
the wait ends by a wake-up from a small timer thread that sleeps to the deadline with
microsecond resolution (``time.sleep``: ``clock_nanosleep``) and then wakes the loop
(``call_soon_threadsafe``); the loop itself still only awaits. Both modes use the same clock (``time.monotonic`` = ``loop.time``).

The flight's clock: ``Ticker(rate, clock=FlightClock(speed))`` puts the deadlines, the
lateness, the periods and the compute times on that clock (``app/clock.py``; ``fly --sim
--speed X``: sim seconds, X times faster than the wall); the waits are converted to the wall
clock (:meth:`FlightClock.wall_at`). Without one the clock is ``time.monotonic``.
``spin_s`` is wall time (it is about the wake-up latency of the host, not of the flight).
"""

from __future__ import annotations

import asyncio
import math
import os
import queue
import threading
import time

import numpy as np

from uam_offboard.app.clock import FlightClock

__all__ = ["Ticker", "TickStats", "Tick"]


class TickStats:
    """Timing of the last ``capacity`` ticks (ring buffers) and running totals."""

    def __init__(self, period_s: float, capacity: int = 1 << 16):
        self.period_s = period_s
        self.capacity = capacity
        self.lateness_s = np.zeros(capacity)
        self.period_meas_s = np.zeros(capacity)
        self.compute_s = np.zeros(capacity)
        self.compute_cpu_s = np.zeros(capacity)   # the loop thread's CPU time of the work
        self.missed = np.zeros(capacity, dtype=np.int64)   # deadlines dropped before a tick
        self.ticks = 0
        self.overruns = 0
        self.first_start_s = math.nan
        self.last_start_s = math.nan

    def _slice(self, a: np.ndarray) -> np.ndarray:
        n = min(self.ticks, self.capacity)
        return a[:n]

    def summary(self, first: int = 0, last: int | None = None) -> dict:
        """rate_hz (measured), p50/p99/max lateness, p99 |period - T|, overruns, compute time,
        over ticks ``first`` .. ``last`` (default: all those still in the rings)."""
        last = self.ticks if last is None else min(last, self.ticks)
        first = max(first, last - self.capacity, 0)
        n = last - first
        if n < 2:
            return {"rate_hz": 0.0, "target_rate_hz": 1.0 / self.period_s, "ticks": n,
                    "overruns": self.overruns, "p99_jitter_ms": math.nan}
        idx = np.arange(first, last) % self.capacity
        lat = self.lateness_s[idx] * 1e3
        per = self.period_meas_s[idx][1:]
        comp = self.compute_s[idx] * 1e3
        cpu = self.compute_cpu_s[idx] * 1e3
        span = float(per.sum())
        return {
            "rate_hz": (n - 1) / span if span > 0 else 0.0,
            "target_rate_hz": 1.0 / self.period_s,
            "ticks": n,
            "overruns": int(self.missed[idx].sum()),
            "p99_jitter_ms": float(np.percentile(lat, 99)),
            "p50_lateness_ms": float(np.percentile(lat, 50)),
            "max_lateness_ms": float(lat.max()),
            "p99_period_error_ms": float(np.percentile(np.abs(per - self.period_s) * 1e3, 99)),
            "mean_compute_ms": float(comp.mean()),
            "p99_compute_ms": float(np.percentile(comp, 99)),
            "median_compute_cpu_ms": float(np.median(cpu)),
            "p99_compute_cpu_ms": float(np.percentile(cpu, 99)),
        }


class Tick:
    __slots__ = ("index", "deadline_s", "start_s", "lateness_s", "period_s", "missed")

    def __init__(self):
        self.index = -1
        self.deadline_s = self.start_s = self.lateness_s = self.period_s = 0.0
        self.missed = 0


class _Alarm(threading.Thread):
    """Wakes an asyncio future at an absolute monotonic time, with microsecond resolution.

    Requests come through a ``queue.SimpleQueue`` (C: no Python-level condition variable
    per tick) and the wait is ``time.sleep`` to the deadline (``clock_nanosleep`` on Linux);
    one outstanding request at a time is what the ticker makes, a stale one (its future
    cancelled) wakes nothing."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        super().__init__(name="uam-tick-alarm", daemon=True)
        self._loop = loop
        self._q: queue.SimpleQueue = queue.SimpleQueue()

    def request(self, when_s: float, fut: asyncio.Future) -> None:
        self._q.put((when_s, fut))

    def close(self) -> None:
        self._q.put(None)

    def run(self) -> None:
        get, clock, sleep = self._q.get, time.monotonic, time.sleep
        while True:
            item = get()
            if item is None:
                return
            when, fut = item
            while True:
                left = when - clock()
                if left <= 0.0:
                    break
                sleep(left)
            try:
                self._loop.call_soon_threadsafe(_wake, fut)
            except RuntimeError:   # loop closed
                return


def _wake(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


class Ticker:
    """``async for tick in Ticker(rate_hz)`` -> one :class:`Tick` per deadline.

    Call :meth:`done` at the end of each tick's work to record its compute time.
    """

    def __init__(self, rate_hz: float, *, precise: bool = True, spin_s: float = 0.0,
                 clock: FlightClock | None = None):
        if not 0.0 < rate_hz <= 1000.0:
            raise ValueError(f"rate_hz: expected 0 < rate <= 1000, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.precise = precise
        self.flight_clock = clock if clock is not None else FlightClock(1.0)
        speed = self.flight_clock.speed
        if not 0.0 <= spin_s < 0.5 / (self.rate_hz * speed):
            raise ValueError(f"spin_s: expected 0 <= spin < half a period (wall), got "
                             f"{spin_s!r}")
        self.spin_s = float(spin_s)
        self.stats = TickStats(self.period_s)
        self._tick = Tick()
        self._t0 = math.nan
        self._k = 0
        self._alarm: _Alarm | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        # the flight's clock (time.monotonic = the event loop's clock at speed 1)
        self.clock = self.flight_clock
        self._cpu0 = 0

    def close(self) -> None:
        if self._alarm is not None:
            self._alarm.close()
            self._alarm = None

    async def _sleep_until(self, when_s: float) -> None:
        """Until the flight clock reads ``when_s`` (the waits themselves are on the wall)."""
        loop = self._loop
        wall = self.flight_clock.wall_at(when_s)
        if not self.precise:
            await asyncio.sleep(max(0.0, wall - loop.time()))
            return
        if self._alarm is None:
            self._alarm = _Alarm(loop)
            self._alarm.start()
        fut = loop.create_future()
        spin = self.spin_s
        self._alarm.request(wall - spin, fut)
        await fut
        if spin > 0.0:
            # the last stretch on the loop's own thread, so the tick does not also wait for
            # the loop thread's wake-up; sched_yield releases the GIL, so MAVSDK's callback
            # threads run meanwhile (the spin is on the loop's clock, nothing sleeps)
            clock = self.clock
            while clock() < when_s:
                os.sched_yield()

    def __aiter__(self):
        return self

    async def __anext__(self) -> Tick:
        clock = self.clock
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
            self._t0 = clock()
            self._k = 0
        else:
            self._k += 1
        deadline = self._t0 + self._k * self.period_s
        if clock() < deadline:
            await self._sleep_until(deadline)
        now = clock()
        missed = 0
        if now - deadline >= self.period_s:   # overran: the missed deadlines are dropped
            missed = int((now - deadline) / self.period_s)
            self._k += missed
            deadline = self._t0 + self._k * self.period_s   # the latest one not after now
        t = self._tick
        st = self.stats
        t.period_s = now - t.start_s if t.index >= 0 else self.period_s
        t.index, t.deadline_s, t.start_s = self._k, deadline, now
        t.lateness_s = now - deadline
        t.missed = missed
        st.overruns += missed
        i = st.ticks % st.capacity
        st.lateness_s[i] = t.lateness_s
        st.missed[i] = missed
        st.period_meas_s[i] = t.period_s
        if st.ticks == 0:
            st.first_start_s = now
        st.last_start_s = now
        st.ticks += 1
        self._cpu0 = time.thread_time_ns()
        return t

    def done(self) -> float:
        """End of the current tick's work: returns and records its compute time [s] (on
        the flight clock - the wall at speed 1 - from the tick's start) and the loop thread's CPU time of it (``thread_time``: what
        the work cost, whatever else the machine was running)."""
        c = self.clock() - self._tick.start_s
        st = self.stats
        i = (st.ticks - 1) % st.capacity
        st.compute_s[i] = c
        st.compute_cpu_s[i] = (time.thread_time_ns() - self._cpu0) * 1e-9
        return c
