"""``fly --sim --speed X``: one flight clock (``app/clock.py``) that runs X times the wall
clock, and the ticker, the watchdog and the runner on it; the flags' contract (a real
vehicle runs in real time)."""

from __future__ import annotations

import argparse
import asyncio
import time
from pathlib import Path

import pytest

from uam_offboard.app.clock import MAX_SPEED, SANE_SPEED, FlightClock
from uam_offboard.app.ticker import Ticker
from uam_offboard.app.watchdog import LoopWatchdog
from uam_offboard.cli import main

ROOT = Path(__file__).resolve().parents[2]
MISSION = str(ROOT / "missions" / "hover.yaml")
NOWHERE = "udpin://127.0.0.1:9"


class FakeWall:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def test_the_clock_runs_speed_times_the_wall_and_converts_back():
    wall = FakeWall()
    c = FlightClock(4.0, wall=wall)
    t0 = c()
    assert t0 == 100.0                       # anchored: starts at the wall's reading
    wall.t += 0.5
    assert c() - t0 == pytest.approx(2.0)    # 0.5 s of wall = 2 s of flight
    assert c.wall_at(t0 + 2.0) == pytest.approx(100.5)
    assert c.wall_span(1.0) == 0.25


def test_at_speed_1_the_clock_is_the_wall_clock_itself():
    wall = FakeWall(5.0)
    c = FlightClock(1.0, wall=wall)
    wall.t = 123.456789
    assert c() == 123.456789 and c.wall_at(7.0) == 7.0
    assert FlightClock().speed == 1.0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_speed_is_refused(bad):
    with pytest.raises(ValueError, match="speed"):
        FlightClock(bad)


def test_the_ticker_keeps_its_rate_on_the_flight_clock_and_runs_faster_on_the_wall():
    """20 ticks at 50 Hz at speed 4: 0.38 s of flight time, 0.095 s of wall."""
    clock = FlightClock(4.0)

    async def go():
        tk = Ticker(50.0, clock=clock)
        w0, starts = time.monotonic(), []
        async for t in tk:
            starts.append(t.start_s)
            tk.done()
            if len(starts) == 20:
                break
        tk.close()
        return time.monotonic() - w0, starts, tk.stats.summary()
    wall, starts, summ = asyncio.run(go())
    assert starts[-1] - starts[0] >= 19 / 50.0 - 1e-9      # deadlines on the flight clock
    assert summ["rate_hz"] == pytest.approx(50.0, rel=0.1)
    assert 19 / 50.0 / 4.0 - 1e-3 <= wall < 19 / 50.0 * 0.8   # faster than real time


def test_the_tickers_spin_is_checked_against_the_wall_period():
    Ticker(100.0, spin_s=1e-3)                      # half the period is 5 ms of wall
    with pytest.raises(ValueError, match="spin_s"):
        Ticker(100.0, spin_s=1e-3, clock=FlightClock(8.0))   # 0.625 ms of wall


def test_the_watchdog_judges_the_stall_on_the_flight_clock():
    """A 1 s (flight) timeout at speed 10 trips after about 0.1 s of wall time, and says
    how long the loop was silent in flight seconds."""
    trips = []
    wd = LoopWatchdog(1.0, lambda s: trips.append(s) or "held", clock=FlightClock(10.0))
    wd.start()
    wd.arm()
    w0 = time.monotonic()
    try:
        while not wd.tripped and time.monotonic() - w0 < 2.0:
            time.sleep(0.005)
    finally:
        wd.stop()
        wd.join(1.0)
    assert wd.tripped and trips and trips[0] > 1.0
    assert time.monotonic() - w0 < 0.6        # a wall-clock watchdog would need > 1 s


@pytest.mark.parametrize("argv, words", [
    (["--connect", NOWHERE, "--speed", "2"], ["--speed", "needs --sim",
                                               "a real vehicle runs in real time"]),
    (["--sim", "--speed", "20"], ["--speed", f"{MAX_SPEED:g}"]),
    (["--sim", "--speed", "0"], ["--speed", "0.25"]),
    (["--connect", NOWHERE, "--sim-config", "x.yaml"], ["--sim-config", "needs --sim"]),
])
def test_speed_and_sim_config_flags_are_checked_before_anything_starts(argv, words, capsys,
                                                                       tmp_path):
    rc = main(["fly", MISSION, "--log-dir", str(tmp_path), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("uam-offboard fly: error:") and "\n" not in err
    for w in words:
        assert w in err


def test_a_bad_settings_file_exits_2_naming_file_and_key(capsys, tmp_path):
    bad = tmp_path / "bad.sim.yaml"
    bad.write_text("attitude_gains:\n  rate_p: [1, 2, -3]\n")
    t0 = time.monotonic()
    rc = main(["fly", MISSION, "--sim", "--sim-config", str(bad), "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "bad.sim.yaml:2: attitude_gains.rate_p[2]" in err, err
    assert time.monotonic() - t0 < 10.0        # no simulator was started


def test_a_speed_above_the_measured_limit_warns(capsys):
    from uam_offboard.app.cli import _check_sim_flags
    _check_sim_flags(argparse.Namespace(sim=True, speed=SANE_SPEED, sim_config=None))
    assert capsys.readouterr().err == ""
    _check_sim_flags(argparse.Namespace(sim=True, speed=SANE_SPEED * 2, sim_config=None))
    assert "warning" in capsys.readouterr().err
