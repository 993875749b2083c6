"""The flight's phase machine, Given/When/Then, without asyncio: every transition, every
abnormal end, the retry rules and the pilot's rules, with closed-form times."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.flight.sequencer import (
    ARM_CONFIRM_S,
    COMMANDS,
    DISARM_WAIT_S,
    FAILSAFE_TEXT_WINDOW_S,
    HOLD_BEFORE_LAND_S,
    LINK_RETURN_WAIT_S,
    MODE_CHANGE_GRACE_S,
    OFFBOARD_RETRY_S,
    PRELOAD_BEFORE_S,
    PRESTREAM_S,
    TAKEOFF_ALT_TOL_M,
    Act,
    ApproachRef,
    FollowVehicle,
    Observation,
    Sequencer,
    SequencerOptions,
    Step,
    TrackRef,
)
from uam_offboard.flight.vocabulary import End, Phase, exit_code
from uam_offboard.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
DT = 0.01


@cache
def mission(handover: str = "estimate", method: str = "action"):
    return load_mission(ROOT / "missions" / "hover.yaml",
                        {"takeoff.settle_s": 0.5, "segments": [{"type": "hold",
                                                                "duration_s": 2.0}],
                         "controller.handover": handover, "takeoff.method": method})


def kinds(actions) -> list[Act]:
    return [a.kind for a in actions]


class Flight:
    """Given: a machine and what the vehicle shows; a test plays PX4 and the clock."""

    def __init__(self, m=None, **opts):
        self.mission = m or mission()
        self.m = Sequencer(self.mission, options=SequencerOptions(**opts))
        self.obs = Observation(armed=False, flight_mode="HOLD", landed_state="ON_GROUND",
                               in_air=False, height_m=0.0, pos_m=np.zeros(3),
                               vel_m_s=np.zeros(3))
        self.t = 0.0
        self.actions: list = []

    def _keep(self, acts):
        self.actions += acts
        return acts

    def show(self, **changes) -> None:
        for k, v in changes.items():
            setattr(self.obs, k, v)
        if "height_m" in changes:
            self.obs.pos_m = np.array([0.0, 0.0, changes["height_m"]])

    def step(self, dt: float = DT, texts=(), **changes):
        self.show(**changes)
        self.obs.texts = tuple(texts)
        self.t += dt
        return self._keep(self.m.step(self.t, self.obs))

    def wait(self, seconds: float, **changes):
        out = []
        for _ in range(int(round(seconds / DT))):
            out += self.step(**changes)
        return out

    def start(self):
        return self._keep(self.m.preflight_done(self.t, self.obs))

    def ack(self, kind: Act, ok: bool = True, msg: str = "", name: str = "") -> None:
        a = [x for x in self.actions if x.kind is kind][-1]
        self.m.command_done(a.token, ok, msg, result_name=name)

    def commands_after(self, i: int) -> list[Act]:
        return [a.kind for a in self.actions[i:] if a.kind in COMMANDS]

    # ---- PX4 doing what it is told
    def fly_to(self, target: Step) -> None:
        m = self.m
        if m.step_ is Step.PREFLIGHT:
            self.start()
        while m.step_ is not target:
            s = m.step_
            if s is Step.ARMING:
                self.ack(Act.ARM)
                self.step(armed=True)
            elif s is Step.TAKING_OFF:
                self.ack(Act.TAKEOFF)
                self.step(flight_mode="TAKEOFF", in_air=True, landed_state="IN_AIR")
                self.step(height_m=self.mission.takeoff.altitude_m, flight_mode="HOLD")
            elif s is Step.PRESTREAM:
                self.step()
            elif s is Step.ENGAGING:
                if m._pending is not None:
                    self.ack(Act.REQUEST_OFFBOARD)
                    self.obs.flight_mode = "OFFBOARD"
                self.step()
            elif s is Step.APPROACH:
                self.step(pos_m=self.mission.start_pos_m.copy())
            elif s in (Step.SETTLE, Step.TRACKING, Step.HOLDING):
                self.step()
            elif s is Step.LANDING:
                if m._pending is not None:
                    self.ack(Act.LAND)
                self.step(flight_mode="LAND", landed_state="ON_GROUND", in_air=False)
            elif s is Step.AWAIT_DISARM:
                self.step(armed=False)
            else:
                raise AssertionError(f"fly_to({target}) stuck in {s}")


# ======================================================================= preflight
def test_given_a_grounded_vehicle_when_preflight_passes_then_it_arms_first():
    f = Flight()
    acts = f.start()
    assert kinds(acts) == [Act.ARM]
    assert f.m.step_ is Step.ARMING and f.m.phase is Phase.TAKEOFF


def test_given_preflight_when_refused_then_finish_with_no_vehicle_action_exit_3():
    f = Flight()
    acts = f.m.refuse(0.0, "MPC_THR_HOVER unreadable")
    assert kinds(acts) == [Act.FINISH]
    assert f.m.end is End.REFUSED and exit_code(f.m.end) == 3
    assert f.m.done and f.step() == []


@pytest.mark.parametrize("shown", [{"armed": True}, {"in_air": True}])
def test_given_an_armed_or_airborne_vehicle_when_preflight_passes_then_refused_untouched(shown):
    f = Flight()
    f.show(**shown)
    assert kinds(f.start()) == [Act.FINISH]
    assert f.m.end is End.REFUSED
    f.m.abort(1.0, "interrupted", "Ctrl-C")          # nothing to undo either
    assert f.commands_after(0) == []


def test_given_preflight_when_aborted_then_finish_without_commands():
    f = Flight()
    acts = f.m.abort(0.5, "link", "no autopilot heard")
    assert kinds(acts) == [Act.FINISH] and f.m.end is End.FAILSAFE
    assert exit_code(f.m.end) == 1


# ======================================================================= arming, takeoff
def test_given_arming_when_acked_and_armed_then_takeoff_to_the_missions_altitude():
    f = Flight()
    f.start()
    f.ack(Act.ARM)
    acts = f.step(armed=True)
    assert kinds(acts) == [Act.TAKEOFF] and acts[0].value == f.mission.takeoff.altitude_m


def test_given_arming_when_refused_then_ends_with_no_further_command():
    f = Flight()
    f.start()
    f.ack(Act.ARM, ok=False, msg="arming: the vehicle refused (DENIED)")
    f.wait(0.1)
    assert f.m.done and f.commands_after(1) == []
    assert f.m.failsafes[0]["kind"] == "command_refused" and exit_code(f.m.end) == 1


def test_given_an_arm_ack_when_armed_never_shows_then_timeout_after_arm_confirm():
    f = Flight()
    f.start()
    f.ack(Act.ARM)
    f.wait(ARM_CONFIRM_S - 0.05)
    assert f.m.step_ is Step.ARMING
    f.wait(0.2)
    assert f.m.failsafes[0]["kind"] == "timeout" and f.m.done


def test_given_takeoff_when_within_tolerance_and_out_of_takeoff_mode_then_prestream():
    f = Flight()
    f.fly_to(Step.TAKING_OFF)
    f.ack(Act.TAKEOFF)
    alt = f.mission.takeoff.altitude_m
    f.step(flight_mode="TAKEOFF", height_m=alt)               # still in PX4's TAKEOFF
    assert f.m.step_ is Step.TAKING_OFF
    f.step(flight_mode="HOLD", height_m=alt - TAKEOFF_ALT_TOL_M - 0.01)   # too low
    assert f.m.step_ is Step.TAKING_OFF
    acts = f.step(height_m=alt - TAKEOFF_ALT_TOL_M + 0.01)
    assert kinds(acts) == [Act.SET_REFERENCE, Act.START_STREAM]
    assert f.m.streaming and not f.m.adapt and isinstance(f.m.reference, FollowVehicle)


def test_given_takeoff_when_the_altitude_never_comes_then_timeout_then_hold_and_land():
    f = Flight()
    f.fly_to(Step.TAKING_OFF)
    f.ack(Act.TAKEOFF)
    f.show(flight_mode="TAKEOFF", in_air=True, landed_state="IN_AIR", height_m=0.5)
    n = len(f.actions)
    f.wait(f.mission.takeoff.timeout_s + 0.05)
    assert f.m.failsafes[0]["kind"] == "timeout"
    f.wait(0.05)
    assert f.commands_after(n) == [Act.HOLD]


# ======================================================================= pre-stream, engage
def test_given_prestream_then_preload_at_its_time_and_offboard_at_prestream_end():
    f = Flight()
    f.fly_to(Step.PRESTREAM)
    t0 = f.t
    seen = {}
    while f.m.step_ is Step.PRESTREAM:
        for a in f.step():
            seen.setdefault(a.kind, f.t - t0)
        f.m.handover is not None and f.m.handover.add(f.t, np.zeros(3), np.zeros(3))
    assert seen[Act.PRELOAD] == pytest.approx(PRESTREAM_S - PRELOAD_BEFORE_S, abs=DT + 1e-9)
    assert seen[Act.REQUEST_OFFBOARD] == pytest.approx(PRESTREAM_S, abs=DT + 1e-9)
    assert f.m.handover_f == [0.0, 0.0, 0.0]       # level and at rest: no disturbance


def test_given_a_zero_handover_mission_then_no_preload():
    f = Flight(mission("zero"))
    f.fly_to(Step.ENGAGING)
    assert Act.PRELOAD not in kinds(f.actions) and f.m.handover is None


def test_given_offboard_denied_then_retried_every_retry_wait_up_to_the_retries():
    f = Flight(offboard_retries=2)
    f.fly_to(Step.ENGAGING)
    for attempt in (1, 2):
        f.ack(Act.REQUEST_OFFBOARD, ok=False, msg="denied", name="COMMAND_DENIED")
        t_refused = f.t
        acts = []
        while Act.REQUEST_OFFBOARD not in kinds(acts):
            acts = f.step()
        assert f.t - t_refused == pytest.approx(OFFBOARD_RETRY_S + DT, abs=DT + 1e-9)
        assert f.m.offboard_attempts == attempt + 1
    f.ack(Act.REQUEST_OFFBOARD, ok=False, msg="denied", name="COMMAND_DENIED")
    f.step()
    assert f.m.failsafes[0]["kind"] == "command_refused"
    assert "refused 3 times" in f.m.failsafes[0]["message"]


def test_given_offboard_refused_for_good_then_no_retry():
    f = Flight()
    f.fly_to(Step.ENGAGING)
    f.ack(Act.REQUEST_OFFBOARD, ok=False, msg="unsupported", name="UNSUPPORTED")
    f.step()
    assert f.m.offboard_attempts == 1 and f.m.failsafes[0]["kind"] == "command_refused"


def test_given_engaged_then_approach_from_the_vehicles_state_with_learning():
    f = Flight()
    f.fly_to(Step.ENGAGING)
    f.ack(Act.REQUEST_OFFBOARD)
    f.obs.flight_mode = "OFFBOARD"
    acts = f.step(vel_m_s=np.array([0.1, 0.0, 0.0]))
    assert kinds(acts) == [Act.SET_REFERENCE]
    assert f.m.engaged and f.m.adapt and isinstance(f.m.reference, ApproachRef)
    ref0 = f.m.reference.at(f.t)
    np.testing.assert_allclose(ref0.vel_m_s, [0.1, 0.0, 0.0], atol=1e-9)


def test_given_approach_when_at_the_start_after_its_duration_then_settle_then_track():
    f = Flight()
    f.fly_to(Step.APPROACH)
    dur = f.m.reference.approach.duration_s
    t_a = f.m.reference.t0_s
    f.show(pos_m=f.mission.start_pos_m + [0.0, 0.0, 2 * f.mission.takeoff.reach_tolerance_m])
    while f.t - t_a < dur + 0.2:
        f.step()
    assert f.m.step_ is Step.APPROACH                      # too far from the start point
    f.step(pos_m=f.mission.start_pos_m.copy())
    assert f.m.step_ is Step.SETTLE
    t_s = f.t
    while f.m.step_ is Step.SETTLE:
        f.step()
    assert f.t - t_s == pytest.approx(f.mission.takeoff.settle_s, abs=DT + 1e-9)
    assert isinstance(f.m.reference, TrackRef) and f.m.t_track_s == pytest.approx(f.t)


def test_given_tracking_when_the_mission_ends_then_stop_stream_and_land_then_completed():
    f = Flight()
    f.fly_to(Step.TRACKING)
    t_tr = f.t
    acts = []
    while Act.LAND not in kinds(acts):
        acts = f.step()
    assert f.t - t_tr == pytest.approx(f.mission.duration_s, abs=DT + 1e-9)
    assert kinds(acts) == [Act.STOP_STREAM, Act.LAND] and f.m.tracking_done
    assert not f.m.streaming and not f.m.engaged
    f.ack(Act.LAND)
    f.step(flight_mode="LAND", landed_state="ON_GROUND", in_air=False)
    assert f.m.step_ is Step.AWAIT_DISARM
    acts = f.step(armed=False)
    assert kinds(acts) == [Act.FINISH] and f.m.end is End.COMPLETED and f.m.landed
    assert exit_code(f.m.end) == 0


def test_given_landed_when_px4_does_not_disarm_then_we_disarm_after_the_wait():
    f = Flight()
    f.fly_to(Step.AWAIT_DISARM)
    n = len(f.actions)
    f.wait(DISARM_WAIT_S - 0.05)
    assert f.commands_after(n) == []
    f.wait(0.1)
    assert f.commands_after(n) == [Act.DISARM]
    f.ack(Act.DISARM)
    assert kinds(f.step(armed=False)) == [Act.FINISH] and f.m.end is End.COMPLETED


# ======================================================================= abnormal end
def test_given_tracking_when_a_safety_trip_then_stop_at_once_hold_wait_land_disarm():
    f = Flight()
    f.fly_to(Step.TRACKING)
    acts = f.m.abort(f.t, "geofence", "outside")
    assert kinds(acts) == [Act.STOP_STREAM] and not f.m.streaming
    acts = f.step()
    assert kinds(acts) == [Act.HOLD]
    f.ack(Act.HOLD)
    t_hold = f.t
    f.show(flight_mode="HOLD")
    for _ in range(int(10 * HOLD_BEFORE_LAND_S / DT)):     # bounded: never hang the suite
        if Act.LAND in kinds(f.step()):
            break
    assert f.t - t_hold == pytest.approx(HOLD_BEFORE_LAND_S, abs=DT + 1e-9)
    f.fly_to(Step.DONE)
    assert f.m.end is End.FAILSAFE and exit_code(f.m.end) == 1 and f.m.landed
    assert [x["kind"] for x in f.m.failsafes] == ["geofence"]


def test_given_px4_already_holding_when_aborted_then_no_hold_command():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.m.abort(f.t, "watchdog", "stalled")       # the watchdog thread commanded Hold itself
    n = len(f.actions)
    f.wait(HOLD_BEFORE_LAND_S + 0.05, flight_mode="HOLD")
    assert f.commands_after(n) == [Act.LAND]
    assert f.m.takeover is None                  # our own Hold is no takeover


def test_given_armed_on_the_ground_when_aborted_then_disarm_only():
    f = Flight()
    f.fly_to(Step.TAKING_OFF)                    # armed, the takeoff not yet acked
    n = len(f.actions)
    f.m.abort(f.t, "interrupted", "Ctrl-C")
    f.step()
    assert f.commands_after(n) == [Act.DISARM]
    f.ack(Act.DISARM)
    assert kinds(f.step(armed=False)) == [Act.FINISH]


def test_given_a_lost_link_when_aborting_then_wait_for_it_and_land_when_back():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.m.abort(f.t, "link_lost", "link lost")
    n = len(f.actions)
    f.wait(LINK_RETURN_WAIT_S / 2, link_ok=False, flight_mode="POSCTL")   # PX4's own failsafe
    assert f.m.step_ is Step.LINK_WAIT and f.commands_after(n) == []
    f.step(link_ok=True)
    f.step()
    assert f.commands_after(n) == [Act.HOLD] and f.m.takeover is None


def test_given_a_lost_link_that_never_returns_then_finish_without_commands():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.m.abort(f.t, "stale_telemetry", "stale")
    n = len(f.actions)
    f.wait(LINK_RETURN_WAIT_S + 0.1, link_ok=False)
    assert f.m.done and f.commands_after(n) == []
    assert [x["kind"] for x in f.m.failsafes] == ["stale_telemetry", "link_lost"]


def test_given_a_signal_then_interrupted_exit_128_plus_it_and_a_second_stops_waiting():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.m.interrupt(f.t, "SIGTERM", 15)
    f.step()
    f.ack(Act.HOLD)
    f.step(flight_mode="HOLD")
    assert f.m.step_ is Step.HOLDING
    acts = f.m.interrupt(f.t, "SIGTERM", 15)
    assert kinds(acts) == [Act.FINISH] and f.m.hurried
    assert f.m.end is End.INTERRUPTED and exit_code(f.m.end, f.m.signum) == 143


def test_given_a_trip_already_ending_when_one_signal_then_the_landing_goes_on():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.m.abort(f.t, "tilt", "tilted")
    assert f.m.interrupt(f.t, "SIGHUP", 1) == []
    assert f.m.end is End.FAILSAFE and not f.m.done


def test_stale_command_results_are_ignored():
    f = Flight()
    f.start()
    token = f.actions[-1].token
    f.m.command_done(token + 7, False, "not ours")
    f.step()
    assert f.m.step_ is Step.ARMING and not f.m.failsafes


# ======================================================================= the pilot
@pytest.mark.parametrize("at", [Step.PRESTREAM, Step.APPROACH, Step.TRACKING, Step.HOLDING,
                                Step.LANDING])
def test_given_any_phase_when_the_pilot_switches_to_position_then_hands_off(at):
    f = Flight()
    if at is Step.HOLDING:
        f.fly_to(Step.TRACKING)
        f.m.abort(f.t, "speed", "fast")
        f.step()
        f.ack(Act.HOLD)
        f.step(flight_mode="HOLD")
    else:
        f.fly_to(at)
    if at is Step.LANDING:
        f.ack(Act.LAND)
        f.step(flight_mode="LAND")
    n = len(f.actions)
    acts = f.step(flight_mode="POSCTL")
    assert Act.YIELD_TO_PILOT in kinds(acts) and not f.m.streaming
    assert f.m.step_ is Step.PILOT and f.m.phase is Phase.PILOT
    assert f.m.end is End.PILOT_TAKEOVER and exit_code(f.m.end) == 4
    tk = f.m.takeover
    assert tk["mode"] == "POSCTL" and tk["t_s"] == pytest.approx(f.t)
    # nothing that changes the vehicle, whatever happens next
    f.m.abort(f.t, "geofence", "out")
    f.wait(1.0, flight_mode="LAND")
    f.m.interrupt(f.t, "Ctrl-C", 2)
    assert f.commands_after(n) == [] and f.m.done


def test_given_tracking_when_disarmed_from_outside_then_hands_off():
    f = Flight()
    f.fly_to(Step.TRACKING)
    acts = f.step(armed=False)
    assert Act.YIELD_TO_PILOT in kinds(acts) and f.m.takeover["armed"] is False
    assert f.m.end is End.PILOT_TAKEOVER
    assert kinds(f.step()) == [Act.FINISH]         # disarmed: nothing left to watch


def test_given_a_failsafe_text_before_the_change_then_autopilot_failsafe_exit_5():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.step(texts=["Failsafe: offboard setpoints lost > 1s, Position"])
    f.wait(FAILSAFE_TEXT_WINDOW_S - 0.1)
    f.step(flight_mode="POSCTL")
    assert f.m.end is End.AUTOPILOT_FAILSAFE and exit_code(f.m.end) == 5


def test_given_a_failsafe_text_long_before_the_change_then_it_is_the_pilot():
    f = Flight()
    f.fly_to(Step.TRACKING)
    f.step(texts=["Failsafe activated"])
    f.wait(FAILSAFE_TEXT_WINDOW_S + 0.1)
    f.step(flight_mode="POSCTL")
    assert f.m.end is End.PILOT_TAKEOVER


def test_given_just_engaged_then_an_old_hold_heartbeat_is_accepted_for_the_grace_only():
    f = Flight()
    f.fly_to(Step.ENGAGING)
    f.ack(Act.REQUEST_OFFBOARD)
    f.step(pos_m=f.mission.start_pos_m + 1.0)  # the heartbeat still shows HOLD
    assert f.m.step_ is Step.APPROACH and f.m.takeover is None
    f.wait(MODE_CHANGE_GRACE_S - 0.1)
    assert f.m.takeover is None
    f.wait(0.2)
    assert f.m.end is End.PILOT_TAKEOVER     # OFFBOARD never showed: not ours


def test_given_offboard_shown_then_a_later_hold_is_a_takeover_at_once():
    f = Flight()
    f.fly_to(Step.APPROACH)
    f.step(flight_mode="OFFBOARD")
    f.step(flight_mode="HOLD")
    assert f.m.end is End.PILOT_TAKEOVER


def test_given_a_takeover_when_the_pilot_keeps_flying_then_finish_after_the_watch():
    f = Flight(pilot_watch_s=2.0)
    f.fly_to(Step.TRACKING)
    f.step(flight_mode="POSCTL")
    f.wait(2.0 - 2 * DT)
    assert not f.m.done
    f.wait(3 * DT)
    assert f.m.done and f.m.end is End.PILOT_TAKEOVER


def test_the_log_phases_of_a_normal_flight_in_order():
    f = Flight()
    f.fly_to(Step.DONE)
    steps = [name for _, name in f.m.history]
    assert steps == ["preflight", "arming", "taking_off", "prestream", "engaging", "approach",
                     "settle", "tracking", "landing", "await_disarm", "done"]
    assert [c for c in f.commands_after(0)] == [Act.ARM, Act.TAKEOFF, Act.REQUEST_OFFBOARD,
                                                Act.LAND]


def test_given_landed_when_px4_disarms_and_changes_mode_then_it_is_no_takeover():
    f = Flight()
    f.fly_to(Step.AWAIT_DISARM)
    acts = f.step(armed=False, flight_mode="HOLD")
    assert kinds(acts) == [Act.FINISH] and f.m.end is End.COMPLETED and f.m.takeover is None
