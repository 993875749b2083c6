"""Ticks on absolute deadlines: no drift, overruns counted, statistics."""

from __future__ import annotations

import asyncio
import time

import pytest

from uam_offboard.app.ticker import Ticker


@pytest.mark.parametrize(("precise", "timer"), [(True, "auto"), (True, "thread"),
                                                (False, "auto")])
def test_deadlines_are_absolute_and_late_ticks_do_not_shift_the_grid(precise, timer):
    async def go():
        tk = Ticker(200.0, precise=precise, timer=timer)
        out = []
        blocked = None
        async for tick in tk:
            out.append((tick.index, tick.deadline_s, tick.start_s, tick.missed))
            if blocked is None and tick.index >= 10:  # (the VM itself may skip tick 10)
                blocked = tick.index
                time.sleep(0.023)  # noqa: ASYNC251 - blocks the loop on purpose: 4 missed
            tk.done()
            if tick.index >= 40:
                break
        tk.close()
        return tk, out, blocked

    tk, out, b = asyncio.run(go())
    t0 = out[0][1]
    for k, deadline, start, _ in out:
        assert deadline == pytest.approx(t0 + k * 0.005, abs=1e-9)   # the grid never moves
        assert start >= deadline
    idx = [k for k, *_ in out]
    missed = [m for *_, m in out]
    j = idx.index(b)
    after = idx[j + 1]
    assert after >= b + 4                    # missed deadlines are dropped, not replayed
    assert missed[j + 1] == after - b - 1    # ... and counted (the machine may add others)
    for a, b, m in zip(idx, idx[1:], missed[1:], strict=False):
        assert b == a + 1 + m                # every skipped deadline is an overrun
    assert sum(missed) == tk.stats.overruns
    s = tk.stats.summary()
    assert s["ticks"] == len(out) and s["overruns"] == tk.stats.overruns
    assert s["target_rate_hz"] == 200.0
    # the achieved rate is what the deadlines kept: ticks over ticks + skipped deadlines
    # (how many this VM's timer skips is a benchmark figure, tools/bench_app.py, not a test)
    kept = (s["ticks"] - 1) / (s["ticks"] - 1 + tk.stats.overruns)
    assert s["rate_hz"] <= 201.0
    assert s["rate_hz"] == pytest.approx(200.0 * kept, rel=0.1)
    assert s["p99_jitter_ms"] >= s["p50_lateness_ms"] >= 0.0
    assert tk.stats.compute_s[j] > 0.02          # the j-th tick's slot holds its work


def test_rate_is_checked():
    with pytest.raises(ValueError, match="rate_hz"):
        Ticker(0.0)


def test_spin_never_starts_a_tick_before_its_deadline():
    """With the busy-wait on the loop thread a tick starts at or after its deadline, never
    before it (the alarm fires spin_s early; the spin must cover exactly that)."""
    async def go():
        tk = Ticker(250.0, spin_s=5e-4)
        async for tick in tk:
            tk.done()
            if tick.index >= 60:
                break
        tk.close()
        return tk

    st = asyncio.run(go()).stats
    lat = st.lateness_s[:st.ticks]
    assert st.ticks > 30
    assert float(lat.min()) >= 0.0


@pytest.mark.parametrize("spin", [-1e-4, 2e-3, float("nan")])
def test_spin_is_checked(spin):
    """spin_s must be within [0, half a period)."""
    with pytest.raises(ValueError, match="spin_s"):
        Ticker(250.0, spin_s=spin)


def test_compute_cpu_counts_the_work_not_the_waiting():
    """done() records the loop thread's CPU time of the tick's work beside its wall time:
    a tick that sleeps 20 ms costs wall time but almost no CPU; one that spins 5 ms costs
    both (the summary's median/p99_compute_cpu_ms)."""
    async def go():
        tk = Ticker(50.0)
        n = 0
        async for _tick in tk:
            n += 1                 # the n-th tick's slot is n - 1 (overruns skip indices)
            if n == 3:
                time.sleep(0.012)  # noqa: ASYNC251 - waiting, not working
            elif n == 5:
                t_end = time.thread_time() + 0.005
                while time.thread_time() < t_end:
                    pass
            tk.done()
            if n >= 6:
                break
        tk.close()
        return tk

    st = asyncio.run(go()).stats
    assert st.compute_s[2] >= 0.012 and st.compute_cpu_s[2] < 0.004
    assert st.compute_cpu_s[4] >= 0.005
    assert st.summary()["p99_compute_cpu_ms"] >= 4.0
