"""MAVSDK's callback thread keeps one Python thread state (link/threadstate.py), real MAVSDK
(the app's VehicleLink) against the sim on loopback.

A ``threading.local`` lives in the thread state: a value set in one callback is there in
the next only when the state survived between them. Without the pin (the link's hook
replaced by a no-op) every callback on MAVSDK's thread starts from a new state; with it,
every callback after the first sees the state of the first. Every process started here ends.
"""

from __future__ import annotations

import asyncio
import threading

import pytest

import uam_offboard.link.telemetry as telemetry_mod
from uam_offboard.link import VehicleLink
from uam_offboard.link.threadstate import is_python_thread, pin_this_thread, pinned_threads
from uam_offboard.sim.launch import free_udp_port, run_sim_process

pytestmark = pytest.mark.integration


async def _callbacks(port: int, n: int = 60):
    """``n`` ODOMETRY callbacks of a real link: per callback (thread ident, the thread-local
    mark of an earlier callback was still there)."""
    link = VehicleLink(f"udpin://127.0.0.1:{port}", odometry="struct")
    local = threading.local()
    rows: list[tuple[int, bool]] = []
    done = asyncio.get_running_loop().create_future()
    loop = asyncio.get_running_loop()
    orig = link.cache.on_odometry

    def on_odometry(o, ud=None):
        orig(o, ud)
        rows.append((threading.get_ident(), getattr(local, "mark", None) is not None))
        local.mark = True
        if len(rows) == n:
            loop.call_soon_threadsafe(lambda: done.done() or done.set_result(None))

    link.cache.on_odometry = on_odometry
    try:
        await link.connect(10.0)
        await link.set_rates(100.0)
        await asyncio.wait_for(done, 20.0)
    finally:
        await link.close()
    return rows[:n]


def test_mavsdks_callback_thread_keeps_its_python_thread_state(monkeypatch):
    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port()):
        # without the pin: a new thread state per callback (the local's mark is gone)
        monkeypatch.setattr(telemetry_mod, "pin_this_thread", lambda: False)
        rows = asyncio.run(_callbacks(port))
        monkeypatch.undo()
        assert not any(is_python_thread(t) for t, _ in rows)   # MAVSDK's own thread(s)
        assert sum(kept for _, kept in rows) <= len(rows) // 10
        # with it (the link as shipped): the first callback's state serves all the others
        rows = asyncio.run(_callbacks(port))
    idents = {t for t, _ in rows}
    assert idents <= pinned_threads()
    firsts = {t: i for i, (t, _) in reversed(list(enumerate(rows)))}
    assert all(kept for i, (t, kept) in enumerate(rows) if i != firsts[t])


def test_a_python_thread_is_left_as_it_is():
    # judged by the record not growing: a Python thread may get the ident of an ended MAVSDK
    # thread pinned by an earlier test on this worker (pthread idents are reused; CI stop 20)
    before = pinned_threads()
    got = []
    th = threading.Thread(target=lambda: got.append(pin_this_thread()))
    th.start()
    th.join()
    assert got == [False] and pinned_threads() == before
    assert pin_this_thread() is False          # the main thread neither
    assert pinned_threads() == before
