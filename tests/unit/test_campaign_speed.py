"""The campaign's speed work changes no figure: the plant's scratch space is scratch, the
offline loop's in-place telemetry equals the vehicle's read-outs, and the cached wind
schedule changes the gear at the same physics steps."""

from __future__ import annotations

import numpy as np

from uam_offboard.app.offline import _InProcessVehicle
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.model.params import UamParams
from uam_offboard.model.plant import ARM_MODES, Plant, _step, _step_ws
from uam_offboard.sim.commander import Commander
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import SimVehicle
from uam_offboard.sim.wind import WindSchedule


def test_plant_step_in_a_dirty_workspace_equals_the_allocating_step():
    p = Plant(UamParams.paper(), dt_s=1e-3, actuation="underactuated", arm="servo")
    x = p.initial_state(pos_m=(0.1, -0.2, 1.0), euler_rad=(0.05, -0.03, 0.4))
    x[8:16] = np.linspace(-0.3, 0.4, 8)
    u = np.array([30.0, 0.01, -0.02, 0.003, 0.0, 0.0, 0.0, 0.0])
    te = np.linspace(-0.1, 0.1, 8)
    arm = np.array([0.3, -0.2])
    a = np.empty(16)
    b = np.empty(16)
    mode = ARM_MODES["servo"]
    _step(0.0, x, 1e-3, u, te, p.prm, 0, mode, p.arm_prm, arm, a)
    ws16, ws8, ws88 = np.full((6, 16), np.nan), np.full((6, 8), 1e300), np.full((3, 8, 8), -7.0)
    for _ in range(2):      # reused: the second call starts from the first call's leftovers
        _step_ws(0.0, x, 1e-3, u, te, p.prm, 0, mode, p.arm_prm, arm, b, ws16, ws8, ws88)
        assert np.array_equal(a, b)


def test_offline_snapshot_equals_the_vehicles_readouts():
    v = SimVehicle(UamParams.paper(), PropulsionParams(), sensors="indoor_mocap", seed=3)
    v.reset((0.0, 0.0, -1.0), yaw_rad=0.7)
    v.command_position(np.array([0.5, -0.3, -1.5]))
    v.step(700)
    sim = _InProcessVehicle(v, Commander(v))
    snap = TelemetrySnapshot()
    sim.snapshot(snap, v.t_s)
    for mine, theirs in ((snap.pos_ned_m, v.pos_ned_m), (snap.vel_ned_m_s, v.vel_ned_m_s),
                         (snap.q_ned, v.q_ned), (snap.omega_frd_rad_s, v.omega_frd_rad_s),
                         (snap.arm_rad, v.arm_rad), (snap.arm_rate_rad_s, v.arm_rate_rad_s)):
        assert np.array_equal(np.signbit(mine), np.signbit(theirs))
        assert np.array_equal(mine, theirs)
    assert np.any(snap.vel_ned_m_s != 0.0)


def _fly(chunk: int):
    sched = WindSchedule.parse("0:0,0.0105:1,0.02:2+turb,0.031:0", "start")
    v = SimVehicle(UamParams.paper(), PropulsionParams(), wind_schedule=sched, seed=5)
    v.reset((0.0, 0.0, -1.0))
    v.command_position(np.array([0.0, 0.0, -1.0]))
    gears = set()
    n = 0
    while n < 60:
        m = min(chunk, 60 - n)
        v.step(m)
        n += m
        gears.add(v.wind_gear)
    return v._x.copy(), v._ws.copy(), gears


def test_wind_schedule_changes_at_the_same_steps_whatever_the_chunking():
    x1, w1, g1 = _fly(1)
    assert g1 == {0, 1, 2}
    for chunk in (7, 60):
        x, w, _ = _fly(chunk)
        assert np.array_equal(x, x1) and np.array_equal(w, w1)
