"""The flight core's tick (``uam_offboard.flight.Flight``) on synthetic snapshots: what it
streams when, what a trip does, the summary's end and exit code, the vocabulary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uam_offboard.flight import Act, End, Flag, Flight, Phase, Step, exit_code, px4_mode_name
from uam_offboard.flight.core import ARM_CMD_HZ, ARM_KEEPALIVE_S, ArmCommandLimiter
from uam_offboard.flight.setpoint import DT_CLAMP_PERIODS, clamp_dt
from uam_offboard.flight.vocabulary import landed_state_name, signal_exit_code
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams

ROOT = Path(__file__).resolve().parents[2]


def snapshot(t, *, armed=False, mode="HOLD", height=0.0, landed="ON_GROUND"):
    s = TelemetrySnapshot()
    s.t_s = t
    s.pos_ned_m[:] = (0.0, 0.0, -height)
    s.vel_ned_m_s[:] = 0.0
    s.q_ned[:] = (1.0, 0.0, 0.0, 0.0)
    s.omega_frd_rad_s[:] = 0.0
    s.arm_rad[:] = 0.0
    s.arm_rate_rad_s[:] = 0.0
    s.age_posvel_s = s.age_attitude_s = s.age_rates_s = s.age_arm_s = s.age_any_s = 0.002
    s.posvel_seq = int(t * 1000)
    s.attitude_seq = 1
    s.posvel_rx_s = t
    s.armed, s.flight_mode, s.landed_state, s.in_air = armed, mode, landed, height > 0.05
    return s


@pytest.fixture
def flight():
    m = load_mission(ROOT / "missions" / "hover.yaml")
    f = Flight(m, UamParams.paper(), period_s=0.01, t0_s=100.0)
    acts = f.preflight_done(100.0, snapshot(100.0), hover_thrust_norm=0.5, thr_mdl_fac=0.0)
    assert [a.kind for a in acts] == [Act.ARM]
    return f


def test_nothing_is_computed_or_streamed_before_the_prestream(flight):
    out = flight.tick(100.01, snapshot(100.01))
    assert out.setpoint is None and not out.send and out.arm_rad is None


def test_prestream_streams_a_hold_of_the_vehicle_at_the_hover_thrust(flight):
    m = flight.machine
    m.command_done(1, True)
    flight.tick(100.02, snapshot(100.02, armed=True))
    m.command_done(2, True)                          # takeoff acked
    alt = flight.mission.takeoff.altitude_m
    out = flight.tick(100.03, snapshot(100.03, armed=True, height=alt))
    assert Act.START_STREAM in [a.kind for a in out.actions]
    out = flight.tick(100.04, snapshot(100.04, armed=True, height=alt))
    assert m.step_ is Step.PRESTREAM and out.send and out.setpoint.valid
    # at rest where it is: level, the hover thrust (closed form of the thrust model)
    assert abs(out.setpoint.roll_deg) < 0.5 and abs(out.setpoint.pitch_deg) < 0.5
    assert out.setpoint.thrust_norm == pytest.approx(0.5, abs=0.02)
    assert out.flags & Flag.ARMED and not out.flags & Flag.OFFBOARD
    assert out.arm_rad is not None                    # the joints are commanded with it


def test_a_trip_while_engaged_stops_sending_in_the_same_tick(flight):
    m = flight.machine
    m.command_done(1, True)
    flight.tick(100.02, snapshot(100.02, armed=True))
    m.step_, m.engaged, m.streaming, m.adapt = Step.TRACKING, True, True, True
    from uam_offboard.flight.sequencer import TrackRef

    m.reference, m.t_track_s = TrackRef(flight.mission, 0.0), 0.0
    m._allowed = frozenset({"OFFBOARD"})
    s = snapshot(100.05, armed=True, mode="OFFBOARD", height=2.0)
    s.age_posvel_s = s.age_attitude_s = s.age_rates_s = 0.5        # stale
    out = flight.tick(100.05, s)
    assert not out.send and Act.STOP_STREAM in [a.kind for a in out.actions]
    assert out.flags & Flag.TELEMETRY_STALE and m.failsafes[0]["kind"] == "stale_telemetry"


def test_the_summary_says_how_it_ended_and_a_log_fault_makes_exit_6(flight):
    m = flight.machine
    m.tracking_done, m.landed, m.end, m.end_reason = True, True, End.COMPLETED, "done"
    doc = flight.summary(loop={}, extra={})
    assert doc["end_kind"] == "completed" and doc["exit_code"] == 0 and doc["log_complete"]
    doc = flight.summary(loop={}, extra={}, log_fault="disk full")
    assert doc["end_kind"] == "log_incomplete" and doc["exit_code"] == 6
    assert doc["completed"] is True and doc["log_complete"] is False
    assert doc["end"] == "done; the flight log is incomplete (disk full)"


def test_the_dt_clamp_is_the_one_for_floats_and_arrays():
    lo, hi = DT_CLAMP_PERIODS
    assert clamp_dt(0.0, 0.01) == pytest.approx(lo * 0.01)
    assert clamp_dt(1.0, 0.01) == pytest.approx(hi * 0.01)
    np.testing.assert_allclose(clamp_dt(np.array([0.0, 0.01, 1.0]), 0.01),
                               [lo * 0.01, 0.01, hi * 0.01])


def test_arm_commands_are_rate_limited_and_kept_alive():
    lim = ArmCommandLimiter()
    q = np.array([0.1, 0.2])
    assert lim.due(0.0, q)
    lim.sent(0.0, q)
    assert not lim.due(0.5 / ARM_CMD_HZ, q + 0.1)          # too soon
    assert lim.due(1.0 / ARM_CMD_HZ, q + 0.1)              # moved, in time
    assert not lim.due(0.5, q)                              # unchanged
    assert lim.due(ARM_KEEPALIVE_S, q)                      # keep-alive


@pytest.mark.parametrize(("custom", "name"), [
    (6 << 16, "OFFBOARD"), ((4 << 16) | (3 << 24), "HOLD"), ((4 << 16) | (6 << 24), "LAND"),
    ((4 << 16) | (2 << 24), "TAKEOFF"), (3 << 16, "POSCTL"), ((4 << 16) | (5 << 24),
                                                               "RETURN_TO_LAUNCH"),
    (0, "UNKNOWN")])
def test_px4_mode_names_are_mavsdks(custom, name):
    assert px4_mode_name(custom) == name


def test_exit_codes_and_names():
    assert [exit_code(e) for e in (End.COMPLETED, End.FAILSAFE, End.REFUSED,
                                   End.PILOT_TAKEOVER, End.AUTOPILOT_FAILSAFE,
                                   End.LOG_INCOMPLETE, End.INTERNAL_ERROR)] == [0, 1, 3, 4, 5,
                                                                                6, 70]
    assert exit_code(End.INTERRUPTED, 15) == 143 == signal_exit_code(15)
    assert exit_code(End.INTERRUPTED, 1) == 129 and exit_code(End.INTERRUPTED, 2) == 130
    assert landed_state_name(1) == "ON_GROUND" and landed_state_name(4) == "LANDING"
    assert Phase.PILOT == 8 and Flag.PILOT_TAKEOVER == 256


def test_the_printed_summary_names_a_takeover_and_an_incomplete_log(flight):
    from uam_offboard.flight.summary import format_summary

    m = flight.machine
    m.end, m.end_reason = End.PILOT_TAKEOVER, "pilot took over"
    m.takeover = {"t_s": 12.5, "kind": "pilot_takeover", "mode": "POSCTL", "armed": True,
                  "message": "x", "phase": "TRACKING"}
    text = format_summary(flight.summary(loop={}, extra={}, log_fault="disk full"))
    assert "pilot_takeover: mode POSCTL, armed, at 12.50 s" in text
    assert "INCOMPLETE" in text and "exit code          4 (pilot_takeover)" in text


@pytest.mark.parametrize("lead_s", [0.0, 0.08])
def test_the_setpoint_path_matches_the_previous_one_on_a_recorded_sequence(lead_s):
    """OffboardControl.step (one compiled call for the packing and the law, the lead
    compiled, the attitude from the raw output vector) against the path before issue 14
    item 6, which replay still uses: UamController.step -> attitude_setpoint_ned ->
    thrust_setpoint_norm. Telemetry of a swinging, turning vehicle through the flight's own
    state_from_telemetry, a few stale ticks among them: the setpoints agree within float
    rounding, validity and reasons exactly."""
    from uam_offboard.control import UamController, VehicleState
    from uam_offboard.flight.setpoint import (
        attitude_setpoint_ned,
        build_offboard_control,
        state_from_telemetry,
        thrust_setpoint_norm,
    )
    from uam_offboard.rotations import euler_zyx_to_quat

    m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
    p = UamParams.paper()
    new = build_offboard_control(m, p, hover_thrust_norm=0.45, thr_mdl_fac=0.3,
                                 attitude_lead_s=lead_s)
    old = UamController(new.controller.config, p, attitude_loop=False)
    s = TelemetrySnapshot()
    st = VehicleState()
    home = np.zeros(3)
    n_valid = 0
    for k in range(800):
        t = 0.004 * k
        s.t_s = t
        s.pos_ned_m[:] = (0.3 * np.sin(t), -0.2 * np.cos(0.5 * t), -1.5 + 0.1 * np.sin(2 * t))
        s.vel_ned_m_s[:] = (0.3 * np.cos(t), 0.1 * np.sin(0.5 * t), 0.2 * np.cos(2 * t))
        s.q_ned[:] = euler_zyx_to_quat(0.25 * np.sin(3 * t), -0.2 * np.cos(2 * t), 0.7 * t)
        s.omega_frd_rad_s[:] = (0.5 * np.cos(3 * t), 0.3, 0.7)
        s.age_posvel_s = 0.003
        ref = m.reference(t)
        state_from_telemetry(s, home, st, ref.arm_rad, ref.arm_rate_rad_s)
        age = 0.5 if k % 150 == 70 else 0.004
        sp = new.step(t, st, ref, 0.004, adapt=k > 50, state_age_s=age, max_state_age_s=0.3)
        out = old.step(t, st, ref, 0.004, adapt=k > 50, state_age_s=age, max_state_age_s=0.3)
        assert sp.valid == out.valid and (sp.valid or sp.reason == out.reason)
        if not out.valid:
            continue
        eul, q = attitude_setpoint_ned(old, out, lead_s, new.max_tilt_deg)
        u = thrust_setpoint_norm(new.thrust_model, out.thrust_n, new.thrust_min_norm,
                                 new.thrust_max_norm)
        np.testing.assert_allclose(sp.euler_ned_rad, eul, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sp.q_ned, q, rtol=0, atol=1e-12)
        assert sp.thrust_norm == pytest.approx(u, abs=1e-12)
        assert new.output.thrust_n == pytest.approx(out.thrust_n, rel=1e-12)
        n_valid += 1
    assert n_valid > 700
