"""The fast paths of SimVehicle's wrapper (branch wrap), each pinned bit for bit against
the path it replaces, computed side by side (not against stored numbers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.model.params import UamParams
from uam_offboard.model.propulsion import thrust_norm_from_rel
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import K_THR, READOUT_LEN, SimVehicle
from uam_offboard.sim.wind import WindSchedule


class _NoHorizon(SimVehicle):
    """The old wrapper: step()'s schedule horizon never holds, so every chunk asks
    _steps_to_schedule_change and calls _apply_schedule, as before the fast path."""

    @property
    def _sched_free(self):
        return None

    @_sched_free.setter
    def _sched_free(self, value):
        pass


def _vehicle(cls, sched, seed=3):
    return cls(UamParams.paper(), PropulsionParams(), seed=seed, sensors="indoor_mocap",
               turbulence=False, wind_schedule=sched)


def _fly(v, chunks, hooks=None):
    """Take off under attitude control and step in ``chunks`` (n, sample_after); returns
    the samples, the (gear, turbulence) after each call, and the final block."""
    v.reset((0.0, 0.0, 0.0))
    buf = np.zeros(READOUT_LEN)
    samples, gears = [], []
    for i, (n, s_after) in enumerate(chunks):
        if hooks and i in hooks:
            hooks[i](v)
        v.command_attitude((1.0, 0.0, 0.0, 0.0), 0.62 if i < 150 else 0.55)
        v.step(n, sample_after=s_after, sample=buf)
        samples.append(buf.copy())
        gears.append((v.wind_gear, v.turbulence, v.wind_schedule_t0_s))
    return np.array(samples), gears, v._blk.copy(), v.t_s


@pytest.mark.parametrize("origin", ["takeoff", "start"])
def test_schedule_horizon_is_bit_identical_to_the_bookkeeping_calls(origin):
    # changes at awkward times (not multiples of the chunk), turbulence on and off
    sched = WindSchedule(((0.0, 0, False), (0.1234, 1, False), (0.5005, 2, True),
                          (0.9, 2, False), (1.2, 1, True)), origin=origin)
    rng = np.random.default_rng(7)
    chunks = []
    for _ in range(400):
        n = int(rng.choice([1, 4, 10, 10, 10, 37]))
        chunks.append((n, int(rng.integers(0, n + 1))))
    calls = []
    fast = _vehicle(SimVehicle, sched)
    slow_calls = fast._steps_to_schedule_change
    fast._steps_to_schedule_change = lambda: calls.append(1) or slow_calls()
    new = _fly(fast, chunks)
    old = _fly(_vehicle(_NoHorizon, sched), chunks)
    assert 0 < len(calls) < len(chunks) // 4               # the horizon did hold
    assert new[3] == old[3]
    assert new[1] == old[1]
    assert {g for g, _, _ in new[1]} == {0, 1, 2}          # the schedule was crossed
    assert new[0].tobytes() == old[0].tobytes()
    assert new[2].tobytes() == old[2].tobytes()


def test_schedule_horizon_sees_a_gear_set_by_hand_and_a_reset():
    sched = WindSchedule(((0.0, 0, False), (0.3, 1, False), (2.0, 2, False)),
                         origin="start")
    chunks = [(10, 8)] * 250
    hooks = {60: lambda v: v.set_wind_gear(2),              # between two changes
             120: lambda v: setattr(v, "turbulence", True)}
    for cls_pair in ((SimVehicle, _NoHorizon),):
        a = _fly(_vehicle(cls_pair[0], sched), chunks, hooks)
        b = _fly(_vehicle(cls_pair[1], sched), chunks, hooks)
        assert a[1] == b[1]
        assert a[0].tobytes() == b[0].tobytes()
        assert a[2].tobytes() == b[2].tobytes()
    # the hand-set gear lasts only to the schedule's next look (as before the fast path)
    assert a[1][60][0] == 1 and a[1][59][0] == 1
    # a second flight of the same vehicle after reset(): the same as a fresh one
    v = _vehicle(SimVehicle, sched)
    _fly(v, chunks[:100])
    again = _fly(v, chunks)
    fresh = _fly(_vehicle(SimVehicle, sched), chunks)
    assert again[0].tobytes() == fresh[0].tobytes()


def test_thrust_norm_in_python_floats_is_the_compiled_function():
    v = SimVehicle(UamParams.paper(), PropulsionParams())
    rng = np.random.default_rng(1)
    thr = np.concatenate([rng.uniform(-0.2, 1.2, 4000) * v.max_thrust_n,
                          [0.0, -0.0, v.max_thrust_n, 1e-300, -1e-300, np.nan, np.inf,
                           -np.inf, np.nextafter(v.max_thrust_n, np.inf)]])
    k_thr = K_THR
    for fac in (0.0, 1e-10, 1e-9, 0.1, 0.3, 0.7, 1.0):
        v.propulsion = PropulsionParams(thr_mdl_fac=fac)
        for x in thr:
            v._ctl[:] = 0.0
            v._ctl[k_thr] = x
            got = v.thrust_norm
            want = float(thrust_norm_from_rel(v._ctl[k_thr] / v.max_thrust_n, fac))
            assert type(got) is float
            assert (math.isnan(got) and math.isnan(want)) or \
                np.float64(got).tobytes() == np.float64(want).tobytes(), (fac, x, got, want)


def test_landed_reads_the_land_detector_as_before():
    v = SimVehicle(UamParams.paper(), PropulsionParams())
    for val in (0.0, -0.0, 1.0, 0.5, np.nan, -1.0):
        v._land[2] = val
        assert v.landed is bool(v._land[2] != 0.0)


def test_offline_snapshot_reads_the_land_detector_as_before():
    from uam_offboard.app.offline import _InProcessVehicle
    from uam_offboard.flight.vocabulary import landed_state_name
    from uam_offboard.link.telemetry import TelemetrySnapshot
    from uam_offboard.sim.commander import Commander
    from uam_offboard.sim.vehicle import R_LANDED

    v = SimVehicle(UamParams.paper(), PropulsionParams())
    cmd = Commander(v)
    sim = _InProcessVehicle(v, cmd)
    snap = TelemetrySnapshot()
    r = np.zeros(READOUT_LEN)
    sim.bind(snap, r)
    for val in (0.0, -0.0, 1.0, np.nan, 0.25):
        r[R_LANDED] = val
        sim.snapshot(snap, 0.0, r)
        old = r[R_LANDED] != 0.0                 # the numpy-scalar reading it replaces
        assert snap.in_air is (not old)
        assert snap.landed_state == landed_state_name(cmd.landed_state_of(old))


class _Loop(SimVehicle):
    """step() without its one-chunk path: always the chunk loop."""

    _FAST_STEP = False


@pytest.mark.parametrize("with_schedule", [False, True])
def test_one_chunk_step_is_bit_identical_to_the_chunk_loop(with_schedule):
    sched = (WindSchedule(((0.0, 0, False), (0.2345, 2, True), (0.8, 1, False)))
             if with_schedule else None)
    rng = np.random.default_rng(11)
    chunks = []
    for _ in range(300):     # the offline tick's calls, and the ones the fast path leaves
        n = int(rng.choice([10, 10, 10, 4, 1, 1001]))
        chunks.append((n, int(rng.choice([n, max(n - 2, 0), 0, 1]))))
    a = _fly(_vehicle(SimVehicle, sched), chunks)
    b = _fly(_vehicle(_Loop, sched), chunks)
    assert a[3] == b[3] and a[1] == b[1]
    assert a[0].tobytes() == b[0].tobytes()
    assert a[2].tobytes() == b[2].tobytes()
    # the estimator's and the wind's noise streams were consumed alike
    va, vb = _vehicle(SimVehicle, sched), _vehicle(_Loop, sched)
    _fly(va, chunks[:50])
    _fly(vb, chunks[:50])
    assert va._noise.i == vb._noise.i and va._enoise.i == vb._enoise.i


def test_one_chunk_step_still_checks_its_arguments():
    v = SimVehicle(UamParams.paper(), PropulsionParams())
    with pytest.raises(ValueError, match="sample must be"):
        v.step(10, sample_after=5, sample=np.zeros(READOUT_LEN, dtype=np.float32))
    with pytest.raises(ValueError, match="sample must be"):
        v.step(10, sample_after=5, sample=np.zeros(READOUT_LEN + 1))
    with pytest.raises(ValueError, match="sample_after"):
        v.step(10, sample_after=11, sample=np.zeros(READOUT_LEN))
    assert v.t_s == 0.0
