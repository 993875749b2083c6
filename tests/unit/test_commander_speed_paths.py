"""Issue 13 item 5, the simulator side of an offline tick (branch ``commander``): each
faster path of the commander, the setpoint rules, the battery and the offline loop gives
the same numbers as the path it replaced, to the last bit.

Every pin is a computed comparison: the replaced path is still callable (the vehicle's
checked ``command_attitude``, the MAVLink message path, the parameter store's lookups) or
rebuilt here from the code it replaced, and both are run on the same inputs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.model.params import UamParams
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import SimVehicle

POLYGON = Path(__file__).resolve().parents[2] / "missions" / "polygon_1m8.yaml"


def _same(a, b) -> bool:
    """Equal to the last bit, NaN where NaN, signs of zero included."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return (a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b))
            and np.array_equal(np.signbit(a), np.signbit(b))
            and np.array_equal(np.nan_to_num(a), np.nan_to_num(b)))


def _vehicle() -> SimVehicle:
    v = SimVehicle(UamParams.paper(), PropulsionParams(), seed=2)
    v.reset((0.0, 0.0, -1.0), yaw_rad=0.3)
    return v


def _quats(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    unit = rng.standard_normal((n, 4))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    qs = list(unit * rng.uniform(0.51, 3.0, (n, 1)))       # norms 0.51 .. 3
    qs += list(unit * (1.0 + rng.standard_normal((n, 1)) * 1e-9))   # nearly unit
    qs += [np.array(v, dtype=float) for v in ([1.0, 0.0, 0.0, 0.0], [-0.0, 1.0, -0.0, 0.0],
                                                [0.0, 0.0, 0.0, -1.0], [0.5, 0.5, 0.5, 0.5])]
    return qs


# ----------------------------------------------------------------------- the vehicle entry
def test_the_unchecked_attitude_command_writes_what_the_checked_one_writes():
    """SimVehicle.command_attitude_unchecked (the commander's checks guard it) against
    command_attitude: the same setpoint array and mode, for unit and non-unit quaternions,
    signed zeros and thrusts outside 0..1 (clipped both ways)."""
    a, b = _vehicle(), _vehicle()
    thrusts = [0.5, -0.0, 0.0, -0.3, 1.0, 1.7, 1e-300, 0.999999999]
    for i, q in enumerate(_quats(3000)):
        u = thrusts[i % len(thrusts)]
        a.command_rates(np.array([0.1, -0.2, 0.3]), 0.4)    # leaves rates in the array
        b.command_rates(np.array([0.1, -0.2, 0.3]), 0.4)
        a.command_attitude(q.copy(), u)
        b.command_attitude_unchecked(*q.tolist(), u)
        assert _same(a._sp, b._sp), (q, u)
        assert a._mode == b._mode
    assert a.invalid_commands == b.invalid_commands == 0


def test_the_numpy_branch_of_the_unchecked_command_is_the_compiled_one(monkeypatch):
    """Where sim/blasnorm is not numpy's (another BLAS), the vehicle takes numpy's dot: the
    same array as the compiled write here."""
    import uam_offboard.sim.vehicle as vehicle_mod
    a, b = _vehicle(), _vehicle()
    for i, q in enumerate(_quats(500, seed=8)):
        u = (0.3, -0.2, 1.4, -0.0)[i % 4]
        a.command_attitude_unchecked(*q.tolist(), u)
        with monkeypatch.context() as mp:
            mp.setattr(vehicle_mod, "_EXACT_NORM", False)
            b.command_attitude_unchecked(*q.tolist(), u)
        assert _same(a._sp, b._sp), q


# ----------------------------------------------------------------------- the compiled norm
def test_the_compiled_norm_is_numpys_dot_on_this_machine():
    """blasnorm.EXACT was checked at import on its own sample; a fresh sample (other seed,
    the scales of real setpoints and far beyond) agrees too, and so does unit_quaternion's
    norm and quotients with numpy's q / n."""
    from uam_offboard.sim import blasnorm
    if not blasnorm.EXACT:
        # numpy's BLAS here sums differently: the verdict must be the import sample's own
        # (reproducible), so the callers stay on numpy's dot
        assert not blasnorm.agrees_with_numpy(blasnorm._sample())
        return
    rng = np.random.default_rng(77)
    qs = np.vstack([rng.standard_normal((20000, 4)),
                    rng.standard_normal((5000, 4)) * np.exp(rng.uniform(-60, 60, (5000, 1))),
                    [[0.0] * 4, [-0.0, 0.0, -0.0, 0.0], [np.nan, 1, 0, 0], [np.inf, 0, 0, 0],
                     [1e-320, 0, 0, 0], [1e200, 1e200, 0, 0]]])
    assert blasnorm.agrees_with_numpy(qs)
    for q in qs[:3000]:
        n, *qn = blasnorm.unit_quaternion(*q.tolist())
        assert _same(n, np.linalg.norm(q)) and _same(qn, q / np.linalg.norm(q))


def test_a_disagreeing_norm_is_noticed(monkeypatch):
    """agrees_with_numpy fails for a norm summed without fused multiply-adds, which differs
    from numpy's dot in the last bit on about a quarter of random vectors here (the check
    that switches the callers to numpy's dot has teeth)."""
    from uam_offboard.sim import blasnorm
    qs = np.random.default_rng(3).standard_normal((64, 4))
    assert blasnorm.agrees_with_numpy(qs) == blasnorm.EXACT
    monkeypatch.setattr(blasnorm, "quat_norm",
                        lambda w, x, y, z: math.sqrt(((w * w + x * x) + y * y) + z * z))
    plain = [math.sqrt(((w * w + x * x) + y * y) + z * z) for w, x, y, z in qs.tolist()]
    if any(a != math.sqrt(float(q.dot(q))) for a, q in zip(plain, qs, strict=True)):
        assert not blasnorm.agrees_with_numpy(qs)


# ----------------------------------------------------------------------- the setpoint rules
_MASKS = (7, 7 | 64, 7 | 128, 7 | 32, 1 | 2 | 4 | 128, 0, 3, 4 | 128, 255, 7 | 8)


@pytest.mark.parametrize("mask", _MASKS)
def test_attitude_target_of_a_list_equals_its_numpy_path(monkeypatch, mask):
    """The compiled norm (a list of four numbers) against the numpy path the function
    still has (blasnorm off): the same Setpoint or Refused for unit, nearly unit, short,
    zero, NaN and infinite quaternions, clipped and non-finite thrusts."""
    from uam_offboard.sim import setpoints
    rng = np.random.default_rng(mask)
    qs = [list(q) for q in rng.standard_normal((300, 4))]
    qs += [q.tolist() for q in _quats(100, seed=mask)]
    qs += [[0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0], [math.nan, 1.0, 0.0, 0.0],
           [math.inf, 0.0, 0.0, 0.0], [1, 0, 0, 0], [0.0, -0.0, 1.0, -0.0]]
    thrusts = (0.5, 1.7, -0.4, -0.0, math.nan, math.inf)
    for i, q in enumerate(qs):
        u = thrusts[i % len(thrusts)]
        yr = (0.0, 0.3, math.nan)[i % 3]
        new = setpoints.attitude_target(mask, list(q), 0.1, -0.2, yr, u, (0.0, 0.0, -0.6))
        with monkeypatch.context() as mp:
            mp.setattr(setpoints, "_EXACT", False)
            old = setpoints.attitude_target(mask, list(q), 0.1, -0.2, yr, u, (0.0, 0.0, -0.6))
        assert type(new) is type(old) and new == old, (q, u)
        if isinstance(new, setpoints.Setpoint) and new.q is not None:
            assert _same(new.q, old.q)


# ----------------------------------------------------------------------- the battery
def _old_battery_update(b, t_s, armed, thrust_norm, p):
    """Battery.update as it was before the speed work (every number read from ``p``)."""
    from uam_offboard.sim import battery as bm
    dt = 0.0 if b._t is None else min(max(t_s - b._t, 0.0), 1.0)
    b._t = t_s
    hover = max(p["MPC_THR_HOVER"], 0.05)
    cap_mah = p["BAT1_CAPACITY"]
    hover_a = cap_mah * 3.6 / max(p["UAM_BAT_FLIGHT_S"], 1.0)
    b.current_a = hover_a * max(thrust_norm, 0.0) / hover if armed else 0.3
    if armed and dt > 0.0:
        used = b.current_a * dt / 3.6
        b.consumed_mah += used
        b.remaining = max(b.remaining - used / cap_mah, 0.0)
    level = bm.WARNING_NONE
    if b.remaining < p["BAT_EMERGEN_THR"]:
        level = bm.WARNING_EMERGENCY
    elif b.remaining < p["BAT_CRIT_THR"]:
        level = bm.WARNING_CRITICAL
    elif b.remaining < p["BAT_LOW_THR"]:
        level = bm.WARNING_LOW
    if level > b.warning:
        b.warning = level
        return level
    return None


def test_the_battery_drains_and_warns_as_before():
    """A seeded sequence (arming on and off, thrusts below 0 and NaN, time steps backwards,
    of zero and above the 1 s cap, parameters changed on the way - thresholds in odd order,
    a faster drain - and a warning set by hand) through both updates: equal state and
    answers at every step."""
    from uam_offboard.sim.battery import Battery
    from uam_offboard.sim.commander import ParamStore
    rng = np.random.default_rng(11)
    p = ParamStore(UAM_BAT_FLIGHT_S=40.0)
    new, old = Battery(remaining=0.9), Battery(remaining=0.9)
    t = 0.0
    changes = {500: ("BAT_LOW_THR", 0.5), 900: ("BAT_CRIT_THR", 0.45), 1300: ("UAM_BAT_FLIGHT_S", 15.0),
               1700: ("MPC_THR_HOVER", 0.3), 2100: ("BAT_EMERGEN_THR", 0.35),
               2500: ("BAT1_CAPACITY", 2000.0)}
    for i in range(4000):
        if i in changes:
            assert p.set(*changes[i]) is None
        if i == 3000:
            new.warning = old.warning = 0          # a test knob (as tests/unit do)
        t += float(rng.choice([0.01, 0.0, -0.05, 1.7, 0.004]))
        armed = bool(rng.random() < 0.8)
        u = float(rng.choice([0.5, 0.7, -0.2, 1.0, 0.0])) if i < 3990 else math.nan
        a, b = new.update(t, armed, u, p), _old_battery_update(old, t, armed, u, p)
        assert a == b, i
        for f in ("remaining", "consumed_mah", "current_a", "warning", "_t"):
            assert _same(getattr(new, f), getattr(old, f)), (i, f)
        if i == 3989:
            assert new.warning == 3 and new.remaining < 0.35   # the sequence got that far
    assert math.isnan(new.remaining)            # NaN thrust at the end: NaN on both sides
    d = {s.name: p[s.name] for s in p.specs}                # a plain mapping: no version
    assert Battery(remaining=0.2).update(1.0, True, 0.5, d) == \
        _old_battery_update(Battery(remaining=0.2), 1.0, True, 0.5, d)


# ----------------------------------------------------------------------- the commander
def _armed_offboard(cmd, v, t=1.0):
    from uam_offboard.app.offline import mavlink
    v._land[:] = 1.0                      # on the ground to arm
    cmd.handle_attitude_target(7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5, t)
    assert cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0,) * 6, t)
    cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6, 0, 0, 0, 0, 0), t)
    from uam_offboard.sim.commander import OFFBOARD
    assert cmd.armed and cmd.mode is OFFBOARD


def _flying_commander():
    from uam_offboard.sim.commander import Commander
    v = _vehicle()
    cmd = Commander(v)
    _armed_offboard(cmd, v)
    v._land[:] = 0.0                      # the land detector says: in the air
    return cmd, v


def test_a_parameter_set_between_updates_acts_at_the_next_update():
    """The per-tick rules read a view of the parameters: a COM_OF_LOSS_T, GF_MAX_HOR_DIST
    or UAM_OF_STALE_T set between two updates (or a new parameter store) acts at once."""
    from uam_offboard.sim.commander import HOLD, OFFBOARD, ParamStore
    cmd, v = _flying_commander()
    cmd.handle_attitude_target(7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5, 2.0)
    assert cmd.update(2.5) == [] and cmd.mode is OFFBOARD
    assert cmd.params.set("COM_OF_LOSS_T", 0.2) is None
    texts = [o.msg.text for o in cmd.update(2.5)]
    assert cmd.mode is HOLD and any("offboard setpoints lost > 0.2s" in str(t) for t in texts)
    # the fence: off, then at most 0.5 m above home (the vehicle is 1 m above the origin)
    cmd, v = _flying_commander()
    cmd.home_ned_m = np.zeros(3)
    cmd.update(1.1)
    assert cmd.mode is OFFBOARD and cmd._fence_off
    assert cmd.params.set("GF_MAX_VER_DIST", 0.5) is None
    cmd.update(1.2)
    assert cmd.mode is HOLD and cmd.failsafe_reason == "geofence violated"
    # staleness, and a store swapped whole
    cmd, v = _flying_commander()
    cmd.params = ParamStore(UAM_OF_STALE_T=0.3, COM_OF_LOSS_T=5.0)
    cmd.handle_attitude_target(7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5, 1.15)
    cmd.update(1.2)
    assert cmd.mode is OFFBOARD
    cmd.update(1.45)                       # the same content since 1.0: stale after 0.3 s
    assert cmd.mode is HOLD and "stale" in cmd.failsafe_reason


def test_a_fence_uploaded_or_replaced_is_checked_at_the_next_update():
    from uam_offboard.sim.commander import HOLD
    from uam_offboard.sim.geofence import Fence
    cmd, v = _flying_commander()
    cmd.update(1.1)
    assert cmd._fence_off
    # an exclusion circle about where the vehicle is
    here = np.asarray(v.pos_ned_m[:2], dtype=float)
    cmd.fence = Fence(circles=((False, here, 1.0),))
    cmd.update(1.2)
    assert cmd.mode is HOLD and cmd.failsafe_reason == "geofence violated"


# ----------------------------------------------------------------------- a whole flight
def _old_paths(mp):
    """Put back the replaced paths: the MAVLink message (the caller's option), copies into
    the snapshot instead of views, numpy's dot for both norms, the vehicle's checked
    command_attitude, the battery's update as it was."""
    from uam_offboard.app import offline
    from uam_offboard.sim import setpoints
    from uam_offboard.sim import vehicle as vehicle_mod
    from uam_offboard.sim.battery import Battery
    from uam_offboard.sim.commander import Commander
    init = Commander.__init__

    def checked(self, *a, **k):
        init(self, *a, **k)
        self._att_unchecked = None

    mp.setattr(offline._InProcessVehicle, "bind", lambda self, snap, readout: None)
    mp.setattr(setpoints, "_EXACT", False)
    mp.setattr(vehicle_mod, "_EXACT_NORM", False)
    mp.setattr(Commander, "__init__", checked)
    mp.setattr(Battery, "update", _old_battery_update)


def _events(mp, events):
    """Run ``events`` [(t, fn(cmd, t))] from a wrapper around Commander.update."""
    from uam_offboard.sim.commander import Commander
    update = Commander.update
    todo = sorted(events, key=lambda e: e[0])

    def with_events(self, t_s):
        while todo and todo[0][0] <= t_s:
            todo.pop(0)[1](self, t_s)
        return update(self, t_s)

    mp.setattr(Commander, "update", with_events)


def _param(name, value):
    return lambda cmd, t: cmd.params.set(name, value)


def _sticks(roll):
    from uam_offboard.app.offline import mavlink
    return lambda cmd, t: cmd.handle_message(mavlink.MAVLink_manual_control_message(
        1, 0, int(roll * 1000), 500, 0, 0), t)


_FLIGHTS = {
    # wind, the indoor_mocap estimate, a lossy link, a low battery: Return, then Land
    "battery_lossy_wind": (dict(setpoint_jitter_s=0.003, setpoint_loss_frac=0.02,
                                telemetry_jitter_s=0.002, telemetry_loss_frac=0.03,
                                wind_gear=2),
                           [(0.0, _param("UAM_BAT_FLIGHT_S", 12.0)),
                            (0.0, _param("COM_LOW_BAT_ACT", 3)),
                            (0.0, _param("BAT_LOW_THR", 0.5)), (0.0, _param("BAT_CRIT_THR", 0.3))]),
    # a pilot who moves the sticks in OFFBOARD (take-over to Position), then lets go of
    # the link (manual-control loss: Return)
    "pilot_then_sticks_lost": (dict(wind_gear=1),
                               [(0.0, _param("COM_RC_OVERRIDE", 3))]
                               + [(6.0 + 0.05 * i, _sticks(0.0)) for i in range(80)]
                               + [(10.0 + 0.05 * i, _sticks(0.8)) for i in range(40)]),
}


@pytest.mark.parametrize("name", sorted(_FLIGHTS))
def test_a_seeded_flight_with_events_is_the_same_on_the_replaced_paths(monkeypatch, name):
    """A seeded polygon flight to its end (landed or failsafe) on the new paths and on all
    the replaced ones at once (with the message path): the same phases, failsafes, exit
    code, errors, trace and commander state to the last bit."""
    import dataclasses

    from uam_offboard.app.offline import OfflineOptions, fly_offline
    from uam_offboard.mission import load_mission
    from uam_offboard.sim.commander import Commander
    m = load_mission(POLYGON)
    m = dataclasses.replace(m, sim=dataclasses.replace(m.sim, sensors="indoor_mocap"))
    link, events = _FLIGHTS[name]
    opts = OfflineOptions(keep_trace=True, seed=5, max_time_s=30.0, **link)
    seen = []
    init = Commander.__init__

    def keep(self, *a, **k):
        init(self, *a, **k)
        seen.append(self)

    docs = []
    for old in (False, True):
        with monkeypatch.context() as mp:
            mp.setattr(Commander, "__init__", keep)
            if old:
                _old_paths(mp)
            _events(mp, list(events))
            docs.append(fly_offline(m, options=dataclasses.replace(
                opts, setpoint_messages=old)))
    new, old = docs
    assert new["exit_code"] == old["exit_code"] and new["exit_code"] in (4, 5)
    for k in ("completed", "phases", "failsafes", "end", "end_kind", "takeover", "offline",
              "mean_abs_error_m", "max_abs_error_m", "tracking_samples"):
        assert new[k] == old[k], k
    for k in ("t_s", "e_m", "f_hat_m_s2", "tilt_deg", "tilt_sp_deg"):
        assert _same(new["trace"][k], old["trace"][k]), k
    a, b = seen[-2], seen[-1]
    assert a.mode is b.mode and a.armed == b.armed and a.failsafe_reason == b.failsafe_reason
    assert _same(a.vehicle._sp, b.vehicle._sp) and _same(a.vehicle._x, b.vehicle._x)
    assert _same([a.battery.remaining, a.battery.consumed_mah],
                 [b.battery.remaining, b.battery.consumed_mah])
