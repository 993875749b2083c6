"""Fixed-rate ticks on absolute deadlines of the event loop's clock, with timing statistics.

Deadlines are ``t0 + k T``: a late tick never shifts the ones after it (no drift). A tick that
starts one period or more late counts the deadlines it missed as overruns, runs at once (as
the tick of the latest deadline not after now) and the schedule continues on the grid.
:class:`TickStats` keeps every tick's lateness (start minus deadline), period (start minus
the previous start) and compute time (wall, and the loop thread's CPU time) in preallocated
rings for the summary.

Two ways to be driven, the same ticks and the same statistics either way:

- ``async for tick in ticker: ...; ticker.done()`` (tests, tools);
- ``await ticker.run(on_tick)``: ``on_tick(tick)`` is called once per deadline, straight
  from the timer's callback on the event loop (no future, no task step in between), and
  :meth:`done` is recorded after it; ``on_tick`` returns True to stop. The flying app's loop
  (``app/runner.py``).

Waiting: ``asyncio.sleep`` sleeps in ``epoll`` whose timeout Python rounds *up* to whole
milliseconds, so a tick would start 0-1 ms late at random. With ``precise=True`` (default)
the wait ends with microsecond resolution by one of two timers (``timer=``):

- ``"timerfd"`` (Linux; ``"auto"`` picks it there): a ``timerfd`` on ``CLOCK_MONOTONIC``
  (``time.monotonic`` is that clock) armed at the absolute deadline
  (``TFD_TIMER_ABSTIME``) and registered with the loop's selector (``loop.add_reader``): the
  kernel's timer makes the fd readable and ``epoll`` wakes the loop thread itself. One
  wake-up per tick, no extra thread, no self-pipe, no GIL hand-over between threads.
  ``timerfd_create(2)``/``timerfd_settime(2)`` come from ``os`` where Python has them (3.13+),
  else from the C library through ctypes (``PyDLL``: the calls are non-blocking syscalls,
  made without releasing the GIL).
- ``"thread"`` (elsewhere, or when the timerfd cannot be made): a small timer thread sleeps
  to the deadline (``time.sleep``: ``clock_nanosleep``) and wakes the loop
  (``call_soon_threadsafe``: a Handle, a write to the loop's self-pipe).

``spin_s`` makes either timer fire that much early and the loop thread busy-wait the rest.

The flight's clock: ``Ticker(rate, clock=FlightClock(speed))`` puts the deadlines, the
lateness, the periods and the compute times on that clock (``app/clock.py``; ``fly --sim
--speed X``: sim seconds, X times faster than the wall); the waits are converted to the wall
clock (:meth:`FlightClock.wall_at`). Without one the clock is ``time.monotonic``.
``spin_s`` is wall time (it is about the wake-up latency of the host, not of the flight).
"""

from __future__ import annotations

import asyncio
import ctypes
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from uam_offboard.app.clock import FlightClock

__all__ = ["Ticker", "TickStats", "Tick", "TIMERS", "timerfd_available"]

TIMERS = ("auto", "timerfd", "thread")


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


class _timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _timespec), ("it_value", _timespec)]


_CLOCK_MONOTONIC = getattr(time, "CLOCK_MONOTONIC", 1)
_TFD_TIMER_ABSTIME = 1          # <sys/timerfd.h>
_TFD_NONBLOCK, _TFD_CLOEXEC = os.O_NONBLOCK, getattr(os, "O_CLOEXEC", 0o2000000)
_libc_timerfd = None            # (timerfd_create, timerfd_settime, read) or False: none


def _libc():
    """The C library's timerfd calls (and read) as ctypes functions that keep the GIL
    (``PyDLL``: the calls do not block); False when there are none (not Linux)."""
    global _libc_timerfd
    if _libc_timerfd is None:
        _libc_timerfd = False
        if sys.platform.startswith("linux"):
            try:
                lib = ctypes.PyDLL(None, use_errno=True)
                create, settime, read = lib.timerfd_create, lib.timerfd_settime, lib.read
            except (OSError, AttributeError):
                return _libc_timerfd
            create.argtypes, create.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_itimerspec),
                                ctypes.c_void_p]
            settime.restype = ctypes.c_int
            read.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t]
            read.restype = ctypes.c_ssize_t
            _libc_timerfd = (create, settime, read)
    return _libc_timerfd


class _TimerFd:
    """A ``CLOCK_MONOTONIC`` timerfd armed at absolute times (seconds of
    ``time.monotonic``); readable from the moment the time has come until re-armed or
    cleared. ``OSError`` when the platform has none."""

    def __init__(self):
        self._os = hasattr(os, "timerfd_create")     # Python 3.13+
        if self._os:
            self.fd = os.timerfd_create(_CLOCK_MONOTONIC,
                                        flags=os.TFD_NONBLOCK | os.TFD_CLOEXEC)
            return
        lib = _libc()
        if not lib:
            raise OSError("no timerfd on this platform")
        self._create, self._settime, self._read = lib
        fd = self._create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            e = ctypes.get_errno()
            raise OSError(e, f"timerfd_create: {os.strerror(e)}")
        self.fd = fd
        self._spec = _itimerspec()
        self._ref = ctypes.byref(self._spec)
        self._buf = ctypes.create_string_buffer(8)

    def arm_at(self, when_s: float, every_s: float = 0.0) -> None:
        """Readable at ``when_s`` (now, if that has passed) and, with ``every_s`` > 0, again
        every ``every_s`` after it (the kernel re-arms it: no call per period). Re-arming
        clears it."""
        ns = max(math.ceil(when_s * 1e9), 1)   # never before when_s; 0 would disarm
        every_ns = round(every_s * 1e9)
        if self._os:
            os.timerfd_settime_ns(self.fd, flags=os.TFD_TIMER_ABSTIME, initial=ns,
                                  interval=every_ns)
            return
        sp = self._spec
        sp.it_value.tv_sec, sp.it_value.tv_nsec = divmod(ns, 1_000_000_000)
        sp.it_interval.tv_sec, sp.it_interval.tv_nsec = divmod(every_ns, 1_000_000_000)
        if self._settime(self.fd, _TFD_TIMER_ABSTIME, self._ref, None) != 0:
            e = ctypes.get_errno()
            raise OSError(e, f"timerfd_settime: {os.strerror(e)}")

    def clear(self) -> None:
        """Consume the expiration (nothing to read: nothing happens)."""
        if self._os:
            try:
                os.read(self.fd, 8)
            except BlockingIOError:
                pass
        else:
            self._read(self.fd, self._buf, 8)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def timerfd_available() -> bool:
    """Whether ``timer="auto"`` gets a timerfd here (Linux)."""
    try:
        _TimerFd().close()
    except OSError:
        return False
    return True


class Ticker:
    """``async for tick in Ticker(rate_hz)`` -> one :class:`Tick` per deadline (call
    :meth:`done` at the end of each tick's work to record its compute time), or
    ``await Ticker(rate_hz).run(on_tick)`` (see the module docstring).

    ``timer``: ``"auto"`` (the timerfd on Linux, else the thread), ``"timerfd"`` (refused
    where there is none), ``"thread"``; only with ``precise=True``. The timerfd needs the
    flight clock to run on ``time.monotonic`` (it always does outside tests); otherwise
    ``"auto"`` takes the thread. :attr:`timer` says which one runs.
    """

    def __init__(self, rate_hz: float, *, precise: bool = True, spin_s: float = 0.0,
                 clock: FlightClock | None = None, timer: str = "auto"):
        if not 0.0 < rate_hz <= 1000.0:
            raise ValueError(f"rate_hz: expected 0 < rate <= 1000, got {rate_hz!r}")
        if timer not in TIMERS:
            raise ValueError(f"timer: expected one of {TIMERS}, got {timer!r}")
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
        self._tfd: _TimerFd | None = None
        self._waiter: asyncio.Future | None = None     # async-for wait on the timerfd
        self._on_tick: Callable[[Tick], object] | None = None   # run(): the tick's work
        self._run_fut: asyncio.Future | None = None
        self._resync_k = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        # the flight's clock (time.monotonic = the event loop's clock at speed 1)
        self.clock = self.flight_clock
        self._cpu0 = 0
        self.timer = "coarse" if not precise else self._pick_timer(timer)

    def _pick_timer(self, timer: str) -> str:
        monotonic = getattr(self.flight_clock, "_wall", time.monotonic) is time.monotonic
        if timer == "thread":
            return "thread"
        ok = monotonic and timerfd_available()
        if timer == "timerfd" and not ok:
            raise ValueError("timer 'timerfd': " + (
                "not on this platform" if monotonic else
                "the flight clock does not run on time.monotonic"))
        return "timerfd" if ok else "thread"

    def close(self) -> None:
        if self._alarm is not None:
            self._alarm.close()
            self._alarm = None
        if self._tfd is not None:
            loop = self._loop
            if loop is not None and not loop.is_closed():
                loop.remove_reader(self._tfd.fd)
            self._tfd.close()
            self._tfd = None
        if self._run_fut is not None and not self._run_fut.done():
            self._run_fut.cancel()

    # ------------------------------------------------------------------ the timerfd
    def _timerfd(self) -> _TimerFd:
        if self._tfd is None:
            self._tfd = _TimerFd()
            self._loop.add_reader(self._tfd.fd, self._on_timer)
        return self._tfd

    def _on_timer(self) -> None:
        """The timerfd is readable: a deadline (minus the spin) has come."""
        tfd = self._tfd
        tfd.clear()
        if self._on_tick is None:          # async for: wake the waiting __anext__
            w = self._waiter
            if w is not None and not w.done():
                w.set_result(None)
            return
        deadline = self._t0 + self._k * self.period_s
        clock = self.clock
        if deadline - clock() > self.spin_s + 1e-4:   # not this deadline's expiry (one the
            return                                    # last tick's overrun accounted for)
        while clock() < deadline:   # the spin; or the fd's nanosecond grid vs the float one
            os.sched_yield()
        self._run_one(tfd)

    def _run_one(self, tfd: _TimerFd) -> None:
        """One tick of :meth:`run` from the timer's callback, then arm the next deadline."""
        try:
            t = self._begin(self.clock())
            stop = self._on_tick(t)
            self.done()
        except BaseException as exc:
            self._finish_run(exc)
            if not isinstance(exc, Exception):
                raise
            return
        if stop:
            self._finish_run(None)
            return
        self._k += 1
        if self._k >= self._resync_k:      # the fd's grid back onto the float grid
            self._arm_periodic(tfd)

    def _arm_periodic(self, tfd: _TimerFd) -> None:
        """Arm the fd at deadline k (minus the spin) and every period after it: the kernel
        re-arms it each period (one read per tick, no settime). Its nanosecond period
        (rounded: exact at 10, 50, 100, 200, 250 Hz) is put back onto the float grid once a
        second, so it drifts by less than a nanosecond per period between."""
        fc = self.flight_clock
        tfd.arm_at(fc.wall_at(self._t0 + self._k * self.period_s) - self.spin_s,
                   fc.wall_span(self.period_s))
        self._resync_k = self._k + max(int(self.rate_hz), 1)

    def _finish_run(self, exc: BaseException | None) -> None:
        self._on_tick = None
        if self._tfd is not None:
            self._loop.remove_reader(self._tfd.fd)
            self._tfd.close()
            self._tfd = None
        fut = self._run_fut
        if fut is not None and not fut.done():
            if exc is None:
                fut.set_result(None)
            else:
                fut.set_exception(exc)

    # ------------------------------------------------------------------ run(on_tick)
    async def run(self, on_tick: Callable[[Tick], object]) -> None:
        """Call ``on_tick(tick)`` at every deadline until it returns True (then return) or
        raises (then raise it); :meth:`done` is recorded after each call. Cancelling the
        wait stops the ticks. With the timerfd ``on_tick`` runs straight from the timer's
        callback; otherwise from this coroutine (``async for``)."""
        if self._loop is not None:
            raise RuntimeError("Ticker.run: this ticker has already ticked")
        if self.timer != "timerfd":
            await self.run_iterating(on_tick)
            return
        loop = self._loop = asyncio.get_running_loop()
        self._t0 = self.clock()
        self._k = 0
        self._on_tick = on_tick
        fut = self._run_fut = loop.create_future()
        self._arm_periodic(self._timerfd())                # the first tick at once
        try:
            await fut
        finally:
            if self._on_tick is not None:                 # cancelled: no tick after this
                self._finish_run(None)

    async def run_iterating(self, on_tick: Callable[[Tick], object]) -> None:
        """:meth:`run` by ``async for`` (each tick resumes this coroutine through a future
        set by the timer): what :meth:`run` does without a timerfd. (tools/bench_app.py
        compares the two ways with the timerfd.)"""
        async for tick in self:
            stop = on_tick(tick)
            self.done()
            if stop:
                return

    # ------------------------------------------------------------------ async for
    async def _sleep_until(self, when_s: float) -> None:
        """Until the flight clock reads ``when_s`` (the waits themselves are on the wall)."""
        loop = self._loop
        wall = self.flight_clock.wall_at(when_s)
        if not self.precise:
            await asyncio.sleep(max(0.0, wall - loop.time()))
            return
        spin = self.spin_s
        fut = loop.create_future()
        if self.timer == "timerfd":
            self._waiter = fut
            self._timerfd().arm_at(wall - spin)
        else:
            if self._alarm is None:
                self._alarm = _Alarm(loop)
                self._alarm.start()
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
        while clock() < deadline:          # (the timerfd rounds up: at most once)
            await self._sleep_until(deadline)
        return self._begin(clock())

    # ------------------------------------------------------------------ the bookkeeping
    def _begin(self, now: float) -> Tick:
        """The tick of deadline ``k`` starting at ``now`` (>= its deadline): overruns, the
        rings; the tick's CPU clock starts."""
        deadline = self._t0 + self._k * self.period_s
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
        the flight clock - the wall at speed 1 - from the tick's start) and the loop
        thread's CPU time of it (``thread_time``: what the work cost, whatever else the
        machine was running)."""
        c = self.clock() - self._tick.start_s
        st = self.stats
        i = (st.ticks - 1) % st.capacity
        st.compute_s[i] = c
        st.compute_cpu_s[i] = (time.thread_time_ns() - self._cpu0) * 1e-9
        return c
