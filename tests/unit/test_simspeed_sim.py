"""The paced sim's catch-up (``--max-lag``, which ``fly --sim --speed`` sets): a sim that
fell behind its schedule by less than the limit catches up - its time agrees with the
app's free-running clock again - instead of re-anchoring and staying behind for good."""

from __future__ import annotations

import time

import pytest

from uam_offboard.sim.server import MAX_LAG_WALL_S, SimConfig, SimServer


def _stalled_run(monkeypatch, **cfg) -> SimServer:
    """1 s of sim time at speed 4, with one 0.25 s (wall) stall in the physics."""
    server = SimServer(SimConfig(speed=4.0, duration_s=1.0, offboard_local_port=0,
                                 gcs_local_port=0, offboard_port=9, gcs_port=9, **cfg))
    server.open()
    v = server.instances[0].vehicle
    real, calls = v.step, []

    def step(n=1):
        calls.append(n)
        if len(calls) == 20:
            time.sleep(0.25)
        real(n)
    monkeypatch.setattr(v, "step", step)
    try:
        server.run()
    finally:
        server.close()
    return server


def test_by_default_a_stall_longer_than_the_lag_limit_re_anchors(monkeypatch):
    s = _stalled_run(monkeypatch)
    assert s.cfg.max_lag_wall_s == MAX_LAG_WALL_S
    assert s.overruns >= 1
    assert s.wall_s >= 0.25 + 0.25 - 0.02      # ran late by the stall: 1 s / 4 + 0.25 s


def test_with_a_larger_limit_the_sim_catches_up(monkeypatch):
    s = _stalled_run(monkeypatch, max_lag_wall_s=1.0)
    assert s.overruns == 0
    assert s.instances[0].t_s == pytest.approx(1.0)
