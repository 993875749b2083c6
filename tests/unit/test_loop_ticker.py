"""The ticker's timers and ``Ticker.run``: the timerfd (Linux) wakes the loop itself, one
callback per tick, no thread; the tick is called straight from the timer's callback; the
grid, the overrun accounting and the stop/raise/cancel rules are those of ``async for``."""

from __future__ import annotations

import asyncio
import sys
import threading
import time

import pytest

from uam_offboard.app.clock import FlightClock
from uam_offboard.app.ticker import Ticker, timerfd_available

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")


def _run(tk: Ticker, on_tick) -> None:
    async def go():
        try:
            await tk.run(on_tick)
        finally:
            tk.close()
    asyncio.run(go())


@linux
def test_auto_picks_the_timerfd_on_linux_and_the_thread_elsewhere_or_when_asked():
    assert timerfd_available()
    assert Ticker(250.0).timer == "timerfd"
    assert Ticker(250.0, timer="thread").timer == "thread"
    assert Ticker(250.0, precise=False).timer == "coarse"
    # a flight clock that is not time.monotonic cannot be waited for by a CLOCK_MONOTONIC fd
    other = FlightClock(1.0, wall=time.perf_counter)
    assert Ticker(250.0, clock=other).timer == "thread"
    with pytest.raises(ValueError, match="timerfd.*time.monotonic"):
        Ticker(250.0, clock=other, timer="timerfd")
    with pytest.raises(ValueError, match="timer"):
        Ticker(250.0, timer="hrtimer")


@pytest.mark.parametrize("timer", ["timerfd", "thread"])
def test_run_calls_the_tick_on_the_grid_counts_overruns_and_stops_when_told(timer):
    """run(on_tick): one call per deadline t0 + k T, never before it; a tick that blocks
    the loop 23 ms at 200 Hz makes the next call the tick of the latest deadline, the
    missed ones counted; on_tick returning True stops the ticks; done() is recorded after
    each call (the slot of the blocking tick holds its 23 ms)."""
    if timer == "timerfd" and not timerfd_available():
        pytest.skip("no timerfd here")
    tk = Ticker(200.0, timer=timer)
    seen = []

    def on_tick(t):
        seen.append((t.index, t.deadline_s, t.start_s, t.missed))
        if len(seen) == 11:
            time.sleep(0.023)  # blocks the loop on purpose: 3 deadlines missed
        return len(seen) >= 40

    _run(tk, on_tick)
    assert len(seen) == 40 and tk.stats.ticks == 40
    t0 = seen[0][1]
    for k, deadline, start, _ in seen:
        assert deadline == pytest.approx(t0 + k * 0.005, abs=1e-9)
        assert start >= deadline
    idx = [k for k, *_ in seen]
    for a, b, m in zip(idx, idx[1:], [m for *_, m in seen][1:], strict=False):
        assert b == a + 1 + m
    assert idx[11] >= idx[10] + 4
    assert sum(m for *_, m in seen) == tk.stats.overruns >= 3
    assert tk.stats.compute_s[10] > 0.02


@linux
def test_with_the_timerfd_the_tick_runs_straight_from_the_timers_callback_with_no_thread():
    """No task step, no future between the timer and the tick (asyncio.current_task() is
    None inside on_tick), no extra thread, and the loop runs exactly one callback per tick
    (counted on the loop's Handle._run)."""
    import asyncio.events as ev

    tk = Ticker(250.0)
    tasks, threads = [], []
    counts = {"handles": 0}
    real_run = ev.Handle._run

    def counting(self):
        counts["handles"] += 1
        return real_run(self)

    def on_tick(t):
        tasks.append(asyncio.current_task())
        threads.append(frozenset(threading.enumerate()))
        if len(tasks) == 11:
            counts["at10"] = counts["handles"]
        if len(tasks) == 61:
            counts["at60"] = counts["handles"]
        return len(tasks) >= 61

    n0 = frozenset(threading.enumerate())
    ev.Handle._run = counting
    try:
        _run(tk, on_tick)
    finally:
        ev.Handle._run = real_run
    assert tasks and all(task is None for task in tasks)
    # no thread the ticker started: every thread alive in a tick was alive before (a count
    # would also see a thread of an earlier test on this worker ending meanwhile: 1 != 2
    # once in a CI run beside a CPU hog)
    assert all(th <= n0 for th in threads), [th - n0 for th in threads if not th <= n0][:1]
    assert counts["at60"] - counts["at10"] == 50      # 50 calls, 50 loop callbacks


@pytest.mark.parametrize("timer", ["timerfd", "thread"])
def test_an_exception_in_the_tick_ends_run_with_it_and_stops_the_timer(timer):
    if timer == "timerfd" and not timerfd_available():
        pytest.skip("no timerfd here")
    tk = Ticker(250.0, timer=timer)
    calls = []

    def on_tick(t):
        calls.append(t.index)
        if len(calls) == 5:
            raise RuntimeError("tick broke")
        return False

    async def go():
        with pytest.raises(RuntimeError, match="tick broke"):
            await tk.run(on_tick)
        await asyncio.sleep(0.03)        # ~7 deadlines: no tick may come any more
        tk.close()
    asyncio.run(go())
    assert len(calls) == 5


@pytest.mark.parametrize("timer", ["timerfd", "thread"])
def test_cancelling_run_stops_the_ticks(timer):
    if timer == "timerfd" and not timerfd_available():
        pytest.skip("no timerfd here")
    tk = Ticker(250.0, timer=timer)
    calls = []

    async def go():
        task = asyncio.ensure_future(tk.run(lambda t: calls.append(t.index)))
        await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        n = len(calls)
        await asyncio.sleep(0.03)
        tk.close()
        return n
    n = asyncio.run(go())
    assert n >= 3 and len(calls) == n


def test_a_ticker_runs_once():
    tk = Ticker(250.0)

    async def go():
        await tk.run(lambda t: True)
        with pytest.raises(RuntimeError, match="already ticked"):
            await tk.run(lambda t: True)
        tk.close()
    asyncio.run(go())


@linux
@pytest.mark.parametrize(("rate", "spin"), [(250.0, 0.0), (250.0, 5e-4), (30.0, 0.0)])
def test_the_timerfd_never_starts_a_tick_before_its_deadline(rate, spin):
    """Rounding to the fd's nanoseconds (30 Hz: a period of 33,333,333.3 ns, put back on
    the float grid once a second), or the spin's early alarm, never lets a tick start before
    its deadline, and a tick is never a period late for it (both ways of driving it)."""
    n = 60 if rate > 100 else 45
    tk = Ticker(rate, spin_s=spin)
    _run(tk, lambda t: t.index >= n)
    assert tk.timer == "timerfd"
    st = tk.stats
    lat = st.lateness_s[:st.ticks]
    assert st.ticks >= n // 2 and float(lat.min()) >= 0.0
    assert float(lat.max()) < 1.0 / rate

    async def iterate():
        tk2 = Ticker(250.0, spin_s=spin)
        async for t in tk2:
            tk2.done()
            if t.index >= 60:
                break
        tk2.close()
        return tk2
    st2 = asyncio.run(iterate()).stats
    assert float(st2.lateness_s[:st2.ticks].min()) >= 0.0


@linux
def test_the_timerfd_keeps_the_flight_clocks_rate_at_speed():
    """At speed 4, 20 ticks at 50 Hz take 0.38 s of flight time and a quarter on the wall
    (the fd waits on the wall: FlightClock.wall_at)."""
    tk = Ticker(50.0, clock=FlightClock(4.0))
    starts = []
    w0 = time.monotonic()
    _run(tk, lambda t: starts.append((t.index, t.deadline_s, t.start_s)) or len(starts) >= 20)
    wall = time.monotonic() - w0
    assert tk.timer == "timerfd"
    k0, d0, _ = starts[0]
    for k, deadline, start in starts:     # (a loaded host may skip a deadline: counted)
        assert deadline - d0 == pytest.approx((k - k0) / 50.0, abs=1e-9)
        assert start >= deadline
    assert starts[-1][1] - d0 >= 19 / 50.0 - 1e-9
    assert 19 / 50.0 / 4.0 - 1e-3 <= wall < 19 / 50.0 * 0.8


@linux
def test_the_timerfd_of_run_is_periodic_one_read_per_tick_no_rearm(monkeypatch):
    """run()'s fd is armed once with the period (the kernel re-arms it), re-armed onto the
    float grid once a second: 300 ticks at 250 Hz -> 2 settime calls, not 300."""
    from uam_offboard.app import ticker as T

    arms = []
    real = T._TimerFd.arm_at
    monkeypatch.setattr(T._TimerFd, "arm_at", lambda self, when_s, every_s=0.0: (
        arms.append(every_s), real(self, when_s, every_s))[1])
    tk = Ticker(250.0)
    _run(tk, lambda t: tk.stats.ticks >= 300)
    assert tk.stats.ticks == 300
    assert arms == [pytest.approx(0.004)] * (1 + (tk._k - 1) // 250)
    assert len(arms) <= 2
