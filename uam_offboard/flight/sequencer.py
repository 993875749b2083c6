"""The flight's sequencer: an explicit phase machine, ``step(t, observation) -> actions``.

Pure (no asyncio, no sockets, no clock: time is an input, on any one clock). In the style of
PX4's flight tasks, each phase has an entry (``_enter``) and an update (``_update_*``); the
machine never waits: it looks at the observation and the time and says what to do. A driver
performs the actions (``app/runner.py`` over MAVSDK, ``app/offline.py`` against the
simulator's vehicle in process) and reports the outcome of every vehicle command with
:meth:`Sequencer.command_done`.

The normal flight (``Step``)::

    PREFLIGHT -> ARMING -> TAKING_OFF -> PRESTREAM -> ENGAGING -> APPROACH -> SETTLE
              -> TRACKING -> LANDING -> AWAIT_DISARM -> DONE

- PREFLIGHT ends with :meth:`Sequencer.preflight_done` (the driver's health and parameter
  checks passed) or :meth:`Sequencer.refuse`; an armed or airborne vehicle is refused here
  too. A refusal ends the flight with **no** vehicle action (exit 3).
- ARMING: ARM, then the armed state within ``ARM_CONFIRM_S``; TAKING_OFF (``takeoff.method:
  action``): TAKEOFF, then the height within ``TAKEOFF_ALT_TOL_M`` of ``takeoff.altitude_m``
  and PX4 out of its TAKEOFF mode.
- PRESTREAM: START_STREAM with a reference that follows the vehicle (no learning) for
  ``PRESTREAM_S``; ``PRELOAD_BEFORE_S`` before its end, PRELOAD of the hand-over estimate.
- ENGAGING: REQUEST_OFFBOARD; a refusal that may pass (PX4: stream too young) is retried
  ``offboard_retries`` times, ``OFFBOARD_RETRY_S`` apart; anything else ends the flight.
- APPROACH (the mission's approach from the vehicle's position and velocity), SETTLE
  (``takeoff.settle_s`` at the start point), TRACKING (``mission.duration_s``).
- LANDING: STOP_STREAM, LAND, then on the ground within ``LANDED_TIMEOUT_S`` (+ height /
  ``LAND_SPEED_BOUND_M_S``); AWAIT_DISARM: PX4's own disarm within ``DISARM_WAIT_S``, else
  DISARM.

The abnormal end (:meth:`Sequencer.abort`: a safety trip, the watchdog, a lost link, a signal,
a refused command): STOP_STREAM at once, then by what the vehicle does - nothing commanded
yet: DONE; the link lost: LINK_WAIT up to ``LINK_RETURN_WAIT_S``; disarmed: DONE; on the
ground: DISARM; in the air: HOLD (unless PX4 already holds or lands), ``HOLD_BEFORE_LAND_S``,
then LANDING as above. A second signal (:meth:`Sequencer.hurry`) stops the waiting.

The pilot is in charge (:meth:`Sequencer.step`, every phase from arming on): a flight mode the
current phase did not command, or a disarm the app did not command, ends the app's part at
once: STOP_STREAM and YIELD_TO_PILOT (the driver then sends nothing that changes the
vehicle), phase PILOT. It is ``autopilot_failsafe`` when a STATUSTEXT containing "failsafe"
came within ``FAILSAFE_TEXT_WINDOW_S`` before the change (PX4 announces its failsafe actions
so, e.g. "Failsafe activated: ..."; the built-in sim: "Failsafe: offboard setpoints lost ..."),
else ``pilot_takeover``. The machine then watches (logging) until the vehicle is disarmed or
``pilot_watch_s`` passed, and finishes.
"""

from __future__ import annotations

import enum
import math
import re
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from uam_offboard.control import Reference
from uam_offboard.flight.setpoint import HandoverEstimate
from uam_offboard.flight.vocabulary import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, End, Phase

__all__ = ["Sequencer", "SequencerOptions", "Observation", "Action", "Act", "Step",
           "FollowVehicle", "HoldAt", "ApproachRef", "TrackRef",
           "PRESTREAM_S", "PRELOAD_BEFORE_S", "OFFBOARD_RETRY_S", "HOLD_BEFORE_LAND_S",
           "TAKEOFF_ALT_TOL_M", "ARM_CONFIRM_S", "LANDED_TIMEOUT_S", "LAND_SPEED_BOUND_M_S",
           "DISARM_WAIT_S", "DISARM_CONFIRM_S", "LINK_RETURN_WAIT_S", "FAILSAFE_TEXT_WINDOW_S",
           "MODE_CHANGE_GRACE_S", "PILOT_WATCH_S"]

PRESTREAM_S = 1.3            # setpoints before asking for OFFBOARD (PX4 v1.16: > 1 s) [s]
PRELOAD_BEFORE_S = 0.4       # the compensator is preloaded this long before asking [s]
OFFBOARD_RETRY_S = 0.5       # a refused OFFBOARD request is repeated after this [s]
HOLD_BEFORE_LAND_S = 1.0     # abnormal end: hold this long, then land [s]
TAKEOFF_ALT_TOL_M = 0.3      # PX4 takeoff counts as done within this of the altitude [m]
ARM_CONFIRM_S = 5.0          # the armed state must show this long after the arm ack [s]
LANDED_TIMEOUT_S = 60.0      # landing must end on the ground within this ... [s]
LAND_SPEED_BOUND_M_S = 0.5   # ... plus the height over this speed [m/s]
DISARM_WAIT_S = 6.0          # PX4 disarms this long after landing, else we disarm [s]
DISARM_CONFIRM_S = 5.0       # our disarm must show within this [s]
LINK_RETURN_WAIT_S = 10.0    # after a lost link, wait this long for it to return [s]
FAILSAFE_TEXT_WINDOW_S = 3.0  # a "failsafe" STATUSTEXT this long before a change: PX4's [s]
MODE_CHANGE_GRACE_S = 3.0    # after a commanded change the old mode is accepted this long [s]
PILOT_WATCH_S = 10.0         # after a takeover, watch (log) at most this long [s]

_FAILSAFE_TEXT = re.compile(r"failsafe", re.IGNORECASE)
_AIRBORNE_STATES = ("IN_AIR", "TAKING_OFF", "LANDING")
_RETRYABLE = ("COMMAND_DENIED", "BUSY", "TIMEOUT", "DENIED", "TEMPORARILY_REJECTED")


class Act(enum.Enum):
    """What the driver must do (:class:`Action`)."""

    ARM = "arm"                            # command: arm
    TAKEOFF = "takeoff"                    # command: PX4 takeoff to ``value`` m above home
    START_STREAM = "start_stream"          # send the setpoints of the setpoint path
    STOP_STREAM = "stop_stream"            # send no more setpoints (no mode change)
    SET_REFERENCE = "set_reference"        # the reference source is now ``ref`` (local)
    PRELOAD = "preload"                    # preload the compensator with ``value`` (local)
    REQUEST_OFFBOARD = "request_offboard"  # command: switch to OFFBOARD (one attempt)
    HOLD = "hold"                          # command: PX4 Hold
    LAND = "land"                          # command: PX4 Land
    DISARM = "disarm"                      # command: disarm
    YIELD_TO_PILOT = "yield_to_pilot"      # send nothing that changes the vehicle any more
    FINISH = "finish"                      # the flight is over: shut down


COMMANDS = frozenset({Act.ARM, Act.TAKEOFF, Act.REQUEST_OFFBOARD, Act.HOLD, Act.LAND,
                      Act.DISARM})


@dataclass(frozen=True)
class Action:
    kind: Act
    text: str = ""
    value: object = None       # TAKEOFF: altitude [m]; PRELOAD: f (3,) z-up [m/s^2]
    token: int = 0             # commands: pass back to command_done


class Step(enum.Enum):
    """The machine's phases (finer than the log's :class:`Phase`)."""

    PREFLIGHT = ("preflight", Phase.PREFLIGHT)
    ARMING = ("arming", Phase.TAKEOFF)
    TAKING_OFF = ("taking_off", Phase.TAKEOFF)
    PRESTREAM = ("prestream", Phase.TO_START)
    ENGAGING = ("engaging", Phase.TO_START)
    APPROACH = ("approach", Phase.TO_START)
    SETTLE = ("settle", Phase.TO_START)
    TRACKING = ("tracking", Phase.TRACKING)
    ABORTING = ("aborting", Phase.HOLD)
    LINK_WAIT = ("link_wait", Phase.HOLD)
    HOLDING = ("holding", Phase.HOLD)
    LANDING = ("landing", Phase.LANDING)
    AWAIT_DISARM = ("await_disarm", Phase.LANDING)
    PILOT = ("pilot", Phase.PILOT)
    DONE = ("done", Phase.LANDED)

    @property
    def phase(self) -> Phase:
        return self.value[1]


@dataclass
class Observation:
    """What the machine looks at each step (filled by the driver from its telemetry)."""

    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: str = "UNKNOWN"
    in_air: bool = False
    height_m: float = math.nan                 # above home [m]
    pos_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))   # z-up, from home
    vel_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # z-up
    link_ok: bool = True                       # a message of any kind within link_lost_s
    texts: tuple[str, ...] = ()                # STATUSTEXT lines received since the last step


@dataclass(frozen=True)
class SequencerOptions:
    offboard_retries: int = 5            # refused OFFBOARD requests repeated this often
    pilot_watch_s: float = PILOT_WATCH_S  # after a takeover, watch at most this long [s]
    prestream_follow: bool = True        # pre-stream reference: follow the vehicle (else hold)
    approach_from_velocity: bool = True  # the approach starts from the vehicle's velocity


# ------------------------------------------------------------------ reference sources
class FollowVehicle:
    """Pre-stream: where the vehicle is and how it moves (from the tick's own state), no
    learning: the streamed setpoints are what holding the vehicle as it is takes, close to
    PX4's hold, so the switch to OFFBOARD is not a step (docs/flying.md, "Hand-over")."""

    needs_state = True

    def __init__(self, yaw_rad: float, arm_rad):
        self.yaw_rad = float(yaw_rad)
        self.arm_rad = np.asarray(arm_rad, dtype=float)

    def arm_at(self, _t_s: float) -> np.ndarray:
        return self.arm_rad

    def at(self, _t_s: float, state=None) -> Reference:
        return Reference(pos_m=state.pos_m.copy(), vel_m_s=state.vel_m_s.copy(),
                         yaw_rad=self.yaw_rad, arm_rad=self.arm_rad.copy())

    def pos_at(self, t_s: float, state=None) -> np.ndarray:
        """``at(t_s, state).pos_m`` (the error sample reads the position alone)."""
        return self.at(t_s, state).pos_m


class HoldAt:
    """Pre-stream without following: hold a fixed point (the point where takeoff ended)."""

    needs_state = False

    def __init__(self, pos_m, yaw_rad: float, arm_rad):
        self._ref = Reference(pos_m=np.asarray(pos_m, dtype=float).copy(), yaw_rad=yaw_rad,
                              arm_rad=np.asarray(arm_rad, dtype=float))

    def arm_at(self, _t_s: float) -> np.ndarray:
        return self._ref.arm_rad

    def at(self, _t_s: float, state=None) -> Reference:
        return self._ref

    def pos_at(self, t_s: float, state=None) -> np.ndarray:
        return self._ref.pos_m


class ApproachRef:
    """The mission's approach to the start point, started at ``t0_s``."""

    needs_state = False

    def __init__(self, approach, t0_s: float):
        self.approach, self.t0_s = approach, float(t0_s)

    def arm_at(self, t_s: float) -> np.ndarray:
        return self.at(t_s).arm_rad

    def at(self, t_s: float, state=None) -> Reference:
        return self.approach.reference(t_s - self.t0_s)

    def pos_at(self, t_s: float, state=None) -> np.ndarray:
        return self.at(t_s).pos_m


class TrackRef:
    """The mission's reference r(t), mission time 0 at ``t0_s``."""

    needs_state = False

    def __init__(self, mission, t0_s: float):
        self.mission, self.t0_s = mission, float(t0_s)

    def arm_at(self, t_s: float) -> np.ndarray:
        return self.at(t_s).arm_rad

    def at(self, t_s: float, state=None) -> Reference:
        return self.mission.reference(t_s - self.t0_s)

    def pos_at(self, t_s: float, state=None) -> np.ndarray:
        """``at(t_s).pos_m`` without the rest of r(t) (velocity, acceleration, the arm's
        profile, the Reference): ``Mission.reference``'s position, path + start point, by
        the same operations (tests/unit/test_speed_core.py pins it to the last bit)."""
        tau = t_s - self.t0_s
        m = self.mission
        if tau != tau:
            return m.reference(tau).pos_m
        p = m.path.at(tau)[0]
        p += m.start_pos_m
        return p


# ------------------------------------------------------------------ the machine
class Sequencer:
    """One flight's phase machine (see the module docstring).

    Read by the driver each tick: :attr:`step_`, :attr:`phase` (the log's), :attr:`reference`
    (the reference source, or None), :attr:`streaming`, :attr:`adapt`, :attr:`engaged`,
    :attr:`handover` (a :class:`HandoverEstimate` collecting samples, or None) and
    :attr:`events` (``(level, text)`` lines for the log and the dashboard; the driver drains it).
    """

    def __init__(self, mission, *, gravity_m_s2: float = 9.81,
                 options: SequencerOptions | None = None):
        self.mission = mission
        self.options = options or SequencerOptions()
        self.g = float(gravity_m_s2)
        self.step_ = Step.PREFLIGHT
        self.history: list[tuple[float, str]] = [(0.0, Step.PREFLIGHT.value[0])]
        self.reference = None
        self.streaming = False
        self.adapt = False
        self.engaged = False               # OFFBOARD confirmed, the app in charge
        self.handover: HandoverEstimate | None = None
        self.events: deque[tuple[str, str]] = deque()
        self.failsafes: list[dict] = []    # {"t_s", "kind", "message", "phase"}
        self.takeover: dict | None = None  # {"t_s", "kind", "mode", "armed", "message"}
        self.end: End | None = None
        self.end_reason = ""
        self.tracking_done = False
        self.landed = False
        self.hurried = False
        self.signum: int | None = None
        self.offboard_attempts = 0
        self.t_engage_s = math.nan
        self.t_settle0_s = math.nan        # the approach reference comes to rest
        self.t_track_s = math.nan
        self.t_track_end_s = math.nan
        self.handover_f: list[float] | None = None
        self._t_phase = 0.0
        self._t_takeoff = math.nan
        self._token = 0
        self._pending: tuple[Act, int] | None = None
        self._result: tuple[bool, str, bool] | None = None
        self._commanded_any = False
        self._armed_seen = False
        self._expect_armed = False
        self._allowed: frozenset[str] = frozenset()
        self._grace_modes: frozenset[str] = frozenset()
        self._grace_until = -math.inf
        self._baseline_mode = "UNKNOWN"
        self._failsafe_text_t = -math.inf
        self._approach = None
        self._hold_t = math.nan
        self._land_deadline = math.nan
        self._last_t = 0.0
        self._obs = Observation()
        self._last_mode = "UNKNOWN"
        self._last_height = math.nan
        self._signals = 0
        self._retry_at = math.inf
        self._approach_deadline = math.inf
        self._disarm_sent = False
        self._preloaded = False
        self._follow_q0 = np.zeros(2)

    # ================================================================ properties
    @property
    def t_track_s(self) -> float:
        """When the tracking began (mission seconds; NaN before)."""
        return self._t_track_s

    @t_track_s.setter
    def t_track_s(self, t_s: float) -> None:
        self._t_track_s = t_s
        # the tracking's end, _update_tracking's threshold (kept: step's common case)
        self._track_end_s = t_s + self.mission.duration_s - 1e-9

    @property
    def phase(self) -> Phase:
        return self.step_.phase

    @property
    def done(self) -> bool:
        return self.step_ is Step.DONE

    @property
    def aborting(self) -> bool:
        return bool(self.failsafes) or self.end is not None

    # ================================================================ inputs
    def preflight_done(self, t_s: float, obs: Observation) -> list[Action]:
        """The driver's pre-flight checks passed: arm (or refuse an armed/airborne vehicle)."""
        if self.step_ is not Step.PREFLIGHT:
            return []
        if obs.armed or obs.in_air:
            return self.refuse(t_s, "the vehicle is already armed or in the air; land and "
                               "disarm it first (uam-offboard flies from the ground)")
        self._baseline_mode = obs.flight_mode
        self._obs = obs
        self._last_mode = obs.flight_mode
        self._last_height = obs.height_m
        return self._enter(Step.ARMING, t_s)

    def refuse(self, t_s: float, reason: str) -> list[Action]:
        """Refused before flight: no vehicle action, ever (exit 3)."""
        if self._commanded_any:
            return self.abort(t_s, "error", reason)
        self._record("refused", reason, t_s)
        self.end = End.REFUSED
        self.end_reason = reason
        return self._finish(t_s)

    def command_done(self, token: int, ok: bool, message: str = "", *,
                     result_name: str = "") -> None:
        """The outcome of the command action ``token`` (stale tokens are ignored)."""
        if self._pending is None or self._pending[1] != token:
            return
        self._result = (bool(ok), message, result_name.upper() in _RETRYABLE)

    def abort(self, t_s: float, kind: str, message: str) -> list[Action]:
        """An app-side reason to end the flight (safety trip, watchdog, link, signal, error).
        The first reason is the flight's; later ones are recorded too."""
        if self.step_ in (Step.DONE, Step.PILOT):
            if self.step_ is Step.PILOT and kind == "interrupted":
                self._note("warning", "interrupted while the pilot flies: the app stops "
                           "watching (nothing is sent)")
                return self._finish(t_s)
            return []
        first = not self.failsafes
        self._record(kind, message, t_s)
        if not first:
            return []
        if self.end is None:
            self.end = End.INTERRUPTED if kind == "interrupted" else End.FAILSAFE
        self.end_reason = message
        out = self._stop_stream()
        # the changes our own end causes are expected (the watchdog's Hold, ours, the Land)
        self._expect(self._allowed | {MODE_HOLD, MODE_LAND}, t_s=t_s)
        if not self._commanded_any:
            return out + self._finish(t_s)
        return out + self._enter(Step.ABORTING, t_s)

    def interrupt(self, t_s: float, signame: str, signum: int) -> list[Action]:
        """SIGINT/SIGTERM/SIGHUP: the first one ends the flight (hold, land, disarm); a
        second one stops the waiting (:meth:`hurry`)."""
        self._signals += 1
        if self.step_ is Step.PILOT:
            self._note("warning", f"interrupted ({signame}) while the pilot flies: the app "
                       "stops watching (nothing is sent)")
            return self._finish(t_s)
        if self._signals > 1:
            return self.hurry(t_s)
        self.signum = signum
        if self.failsafes and self.step_ is not Step.DONE:
            self._record("interrupted", f"interrupted ({signame}) while already ending; "
                         "signal again to stop waiting", t_s)
            return []
        return self.abort(t_s, "interrupted", f"interrupted ({signame}): hold, then land")

    def hurry(self, t_s: float) -> list[Action]:
        """Stop waiting for the landing (the vehicle keeps landing on its own)."""
        if self.step_ is Step.DONE:
            return []
        self.hurried = True
        self._note("warning", "second signal: not waiting for the landing to finish (the "
                   "vehicle keeps landing on its own)")
        if self.step_ in (Step.HOLDING, Step.LANDING, Step.AWAIT_DISARM, Step.LINK_WAIT,
                          Step.ABORTING, Step.PILOT):
            self.end_reason += "; left landing on its own (second signal)"
            return self._finish(t_s)
        return []

    # ================================================================ the step
    def step(self, t_s: float, obs: Observation) -> list[Action]:
        """One step at time ``t_s``: what to do now."""
        self._last_t = t_s
        self._obs = obs
        mode = self._last_mode = obs.flight_mode
        self._last_height = obs.height_m
        texts = obs.texts
        if texts:
            for text in texts:
                if _FAILSAFE_TEXT.search(text):
                    self._failsafe_text_t = t_s
        step = self.step_
        if step is _PREFLIGHT or step is _DONE:
            return []
        if (obs.armed and obs.link_ok and self._armed_seen and mode in self._allowed
                and mode != "UNKNOWN" and step is not _PILOT and step is not _LINK_WAIT):
            # the common case of _check_takeover (armed, in a commanded mode): no takeover;
            # a commanded mode showed, so the grace of the previous ones is over
            self._grace_until = -math.inf
            if step is _TRACKING:
                # _update_tracking's common case (the end not reached), its comparison
                if t_s < self._track_end_s:
                    return []
        else:
            out = self._check_takeover(t_s, obs)
            if out is not None:
                return out
        return _UPDATE[step](self, t_s, obs)

    # ================================================================ takeover
    def _check_takeover(self, t_s: float, obs: Observation) -> list[Action] | None:
        if self.step_ in (Step.PILOT, Step.LINK_WAIT) or not obs.link_ok:
            return None
        if obs.armed:
            self._armed_seen = True
        what = None
        if self._expect_armed and self._armed_seen and not obs.armed:
            what = "disarmed"
        elif (obs.armed and self._armed_seen and self._allowed
              and obs.flight_mode != "UNKNOWN"):   # a disarmed vehicle's mode is no threat
            ok = obs.flight_mode in self._allowed or (
                t_s <= self._grace_until and obs.flight_mode in self._grace_modes)
            if obs.flight_mode in self._allowed:
                self._grace_until = -math.inf      # a commanded mode showed: grace over
            if not ok:
                what = f"mode {obs.flight_mode}"
        if what is None:
            return None
        px4 = t_s - self._failsafe_text_t <= FAILSAFE_TEXT_WINDOW_S
        kind = End.AUTOPILOT_FAILSAFE if px4 else End.PILOT_TAKEOVER
        msg = (f"{'PX4 failsafe' if px4 else 'pilot took over'}: {what} in phase "
               f"{self.phase.name} (not commanded by the app); hands off")
        self.takeover = {"t_s": t_s, "kind": kind.value, "mode": obs.flight_mode,
                         "armed": bool(obs.armed), "message": msg,
                         "phase": self.phase.name}
        self.end = kind
        self.end_reason = msg
        self._note("critical", msg)
        out = self._stop_stream()
        out.append(Action(Act.YIELD_TO_PILOT, msg))
        self._pending = None
        return out + self._enter(Step.PILOT, t_s)

    def _expect(self, modes, *, armed: bool | None = None, t_s: float = 0.0) -> None:
        """The modes this phase accepts; the previous ones stay accepted until one of the new
        ones shows (or MODE_CHANGE_GRACE_S passed): heartbeats lag the command's ack."""
        new = frozenset(modes)
        if new != self._allowed:
            old = self._allowed | {self._last_mode}
            self._grace_modes = old | self._grace_modes if t_s <= self._grace_until else old
            self._grace_until = t_s + MODE_CHANGE_GRACE_S
            self._allowed = new
        if armed is not None:
            self._expect_armed = armed

    # ================================================================ phases
    def _enter(self, step: Step, t_s: float) -> list[Action]:
        prev = self.step_
        self.step_ = step
        self._t_phase = t_s
        self.history.append((t_s, step.value[0]))
        if step.phase is not prev.phase or step in (Step.DONE, Step.PILOT):
            self._note("notice", f"phase {step.phase.name}: {step.value[0]}")
        fn = getattr(self, "_enter_" + step.value[0], None)
        return fn(t_s) if fn is not None else []

    def _command(self, kind: Act, text: str = "", value=None) -> Action:
        self._token += 1
        self._pending = (kind, self._token)
        self._result = None
        self._commanded_any = True
        return Action(kind, text, value, self._token)

    def _take_result(self, t_s: float):
        r, self._result = self._result, None
        if r is not None:
            self._pending = None
            if r[0] and t_s <= self._grace_until:   # the change starts at the ack
                self._grace_until = t_s + MODE_CHANGE_GRACE_S
        return r

    def _stop_stream(self) -> list[Action]:
        out = []
        if self.streaming:
            self.streaming = False
            out.append(Action(Act.STOP_STREAM))
        self.reference = None
        self.handover = None
        return out

    def _finish(self, t_s: float) -> list[Action]:
        if self.end is None:
            ok = self.tracking_done and self.landed and not self.failsafes
            self.end = End.COMPLETED if ok else End.FAILSAFE
        if self.end is End.COMPLETED and not self.end_reason:
            self.end_reason = "mission completed, landed"
        self.step_ = Step.DONE
        self.history.append((t_s, Step.DONE.value[0]))
        self._pending = None
        self._note("notice", f"end: {self.end_reason}")
        return [Action(Act.FINISH, self.end_reason)]

    # ---- arming and takeoff
    def _enter_arming(self, t_s: float) -> list[Action]:
        self._expect({self._baseline_mode, MODE_HOLD, "READY"}, armed=False, t_s=t_s)
        return [self._command(Act.ARM, "arming")]

    def _update_arming(self, t_s: float, obs: Observation) -> list[Action]:
        r = self._take_result(t_s)
        if r is not None and not r[0]:
            return self.abort(t_s, "command_refused", r[1] or "arming refused")
        if self._pending is None:
            if obs.armed:
                self._expect_armed = True
                self._t_takeoff = t_s
                if self.mission.takeoff.method == "action":
                    return self._enter(Step.TAKING_OFF, t_s)
                return self._enter(Step.PRESTREAM, t_s)
            if t_s - self._t_phase > ARM_CONFIRM_S:
                return self.abort(t_s, "timeout", f"the vehicle did not show armed within "
                                  f"{ARM_CONFIRM_S:g} s of the arm command")
        return []

    def _enter_taking_off(self, t_s: float) -> list[Action]:
        alt = self.mission.takeoff.altitude_m
        self._expect({"TAKEOFF", MODE_HOLD, "READY", self._baseline_mode}, t_s=t_s)
        return [self._command(Act.TAKEOFF, f"takeoff to {alt:g} m (PX4 takeoff)", alt)]

    def _update_taking_off(self, t_s: float, obs: Observation) -> list[Action]:
        r = self._take_result(t_s)
        if r is not None:
            if not r[0]:
                return self.abort(t_s, "command_refused", r[1] or "takeoff refused")
            self._expect({"TAKEOFF", MODE_HOLD}, t_s=t_s)
        if self._pending is not None:
            return []
        target = self.mission.takeoff.altitude_m
        if (obs.height_m > target - TAKEOFF_ALT_TOL_M
                and obs.flight_mode not in ("TAKEOFF", "UNKNOWN", "READY")):
            return self._enter(Step.PRESTREAM, t_s)
        if t_s - self._t_phase > self.mission.takeoff.timeout_s:
            return self.abort(t_s, "timeout", f"timed out after "
                              f"{self.mission.takeoff.timeout_s:g} s waiting for the takeoff "
                              f"to {target:g} m")
        return []

    # ---- pre-stream, hand-over
    def _enter_prestream(self, t_s: float) -> list[Action]:
        m = self.mission
        modes = {MODE_HOLD} if m.takeoff.method == "action" else {MODE_HOLD,
                                                                   self._baseline_mode}
        self._expect(modes, t_s=t_s)
        q0 = np.asarray(m.reference(0.0).arm_rad, dtype=float)
        self._follow_q0 = q0
        self.reference = (FollowVehicle(m.yaw_rad, q0) if self.options.prestream_follow
                          else HoldAt(self._obs.pos_m, m.yaw_rad, q0))
        self.adapt = False
        self.streaming = True
        if m.controller.handover == "estimate" and m.takeoff.method == "action":
            self.handover = HandoverEstimate(self.g)
        self._preloaded = False
        return [Action(Act.SET_REFERENCE, "pre-stream: follow the vehicle"),
                Action(Act.START_STREAM, "pre-streaming setpoints")]

    def _update_prestream(self, t_s: float, obs: Observation) -> list[Action]:
        out = []
        if not self._preloaded and t_s >= self._t_phase + PRESTREAM_S - PRELOAD_BEFORE_S - 1e-9:
            self._preloaded = True
            h, self.handover = self.handover, None
            if h is not None:
                f = h.value()
                if f is None:
                    self._note("info", "hand-over: too few samples; compensator starts at "
                               "zero")
                else:
                    self.handover_f = [float(v) for v in f]
                    out.append(Action(Act.PRELOAD, f"the hold's disturbance, {h.n} samples "
                                      f"over {h.span_s:.2f} s", np.array(f)))
        if t_s >= self._t_phase + PRESTREAM_S - 1e-9:
            return out + self._enter(Step.ENGAGING, t_s)
        return out

    def _enter_engaging(self, t_s: float) -> list[Action]:
        self.offboard_attempts += 1
        self._expect(self._allowed | {MODE_OFFBOARD}, t_s=t_s)
        return [self._command(Act.REQUEST_OFFBOARD,
                              f"requesting OFFBOARD (attempt {self.offboard_attempts})")]

    def _update_engaging(self, t_s: float, obs: Observation) -> list[Action]:
        r = self._take_result(t_s)
        if r is not None:
            ok, msg, retryable = r
            if ok:
                return self._enter(Step.APPROACH, t_s)
            n = self.offboard_attempts
            if not retryable or n > self.options.offboard_retries:
                return self.abort(t_s, "command_refused", f"offboard refused {n} times "
                                  f"({msg}); the vehicle needs a steady setpoint stream "
                                  "first (PX4: > 1 s at >= 2 Hz) and a valid local position")
            self._note("info", f"offboard refused ({msg}), attempt {n}/"
                       f"{self.options.offboard_retries + 1}; retrying in "
                       f"{OFFBOARD_RETRY_S:g} s")
            self._retry_at = t_s + OFFBOARD_RETRY_S
        if self._pending is None and t_s >= self._retry_at:
            self._retry_at = math.inf
            return self._enter_engaging(t_s)
        return []

    # ---- approach, settle, tracking
    def _enter_approach(self, t_s: float) -> list[Action]:
        m = self.mission
        self.engaged = True
        self.t_engage_s = t_s
        self._expect({MODE_OFFBOARD}, t_s=t_s)
        self._note("notice", f"offboard engaged after {self.offboard_attempts} attempt(s); "
                   "flying to the start point")
        obs = self._obs
        v0 = obs.vel_m_s.copy() if self.options.approach_from_velocity else None
        self._approach = m.approach(obs.pos_m.copy(), v0)
        self.reference = ApproachRef(self._approach, t_s)
        self.adapt = m.takeoff.method == "action"
        self.t_settle0_s = t_s + self._approach.duration_s
        left = m.takeoff.timeout_s - (t_s - self._t_takeoff)
        self._approach_deadline = t_s + max(left, 1.0)
        return [Action(Act.SET_REFERENCE, "approach to the start point")]

    def _update_approach(self, t_s: float, obs: Observation) -> list[Action]:
        m = self.mission
        if not self.adapt and obs.in_air:
            self.adapt = True               # offboard takeoff: learn once airborne
        tol = m.takeoff.reach_tolerance_m
        ref_t = self.reference.t0_s
        if (t_s - ref_t >= self._approach.duration_s - 1e-9
                and float(np.linalg.norm(obs.pos_m - m.start_pos_m)) <= tol):
            return self._enter(Step.SETTLE, t_s)
        if t_s > self._approach_deadline:
            return self.abort(t_s, "timeout", f"timed out reaching the start point within "
                              f"{tol:g} m")
        return []

    def _enter_settle(self, t_s: float) -> list[Action]:
        self.adapt = True
        self._note("info", f"at the start point; settling {self.mission.takeoff.settle_s:g} s")
        return []

    def _update_settle(self, t_s: float, obs: Observation) -> list[Action]:
        if t_s >= self._t_phase + self.mission.takeoff.settle_s - 1e-9:
            return self._enter(Step.TRACKING, t_s)
        return []

    def _enter_tracking(self, t_s: float) -> list[Action]:
        self.t_track_s = t_s
        self.reference = TrackRef(self.mission, t_s)
        return [Action(Act.SET_REFERENCE, f"tracking {self.mission.duration_s:g} s")]

    def _update_tracking(self, t_s: float, obs: Observation) -> list[Action]:
        if t_s >= self._track_end_s:
            self.tracking_done = True
            self.t_track_end_s = t_s
            self._note("notice", "tracking complete; landing")
            return self._enter(Step.LANDING, t_s)
        return []

    # ---- landing
    def _enter_landing(self, t_s: float) -> list[Action]:
        out = self._stop_stream()
        self.engaged = False
        h = self._last_height if math.isfinite(self._last_height) else 0.0
        self._land_deadline = t_s + LANDED_TIMEOUT_S + max(0.0, h) / LAND_SPEED_BOUND_M_S
        self._expect({MODE_LAND}, t_s=t_s)
        return out + [self._command(Act.LAND, "landing")]

    def _lost_link(self, t_s: float) -> list[Action]:
        if not any(f["kind"] == "link_lost" for f in self.failsafes):
            self._record("link_lost", "link lost: no message from the vehicle; our "
                         "setpoints are stopped, so the vehicle's own failsafe is in charge "
                         "(PX4: COM_OF_LOSS_T -> COM_OBL_RC_ACT, then NAV_DLL_ACT)", t_s)
        self._pending = None
        return self._enter(Step.LINK_WAIT, t_s)

    def _update_landing(self, t_s: float, obs: Observation) -> list[Action]:
        if not obs.link_ok:
            return self._lost_link(t_s)
        r = self._take_result(t_s)
        if r is not None and not r[0]:
            self._record("command_refused", r[1] or "land refused", t_s)
            self.end_reason += f"; {r[1] or 'land refused'}"
            return self._finish(t_s)
        if obs.landed_state == "ON_GROUND" and self._pending is None:
            return self._enter(Step.AWAIT_DISARM, t_s)
        if t_s > self._land_deadline:
            self._record("timeout", "timed out waiting for the landing", t_s)
            return self._finish(t_s)
        return []

    def _enter_await_disarm(self, t_s: float) -> list[Action]:
        self._expect_armed = False
        self._disarm_sent = False
        return []

    def _update_await_disarm(self, t_s: float, obs: Observation) -> list[Action]:
        if not obs.link_ok:
            return self._lost_link(t_s)
        r = self._take_result(t_s)
        if not obs.armed:
            self.landed = True
            self._note("notice", "landed and disarmed")
            return self._finish(t_s)
        if r is not None and not r[0]:
            self.end_reason += f"; {r[1] or 'disarm refused'}"
            return self._finish(t_s)
        if not self._disarm_sent and t_s - self._t_phase > DISARM_WAIT_S:
            self._disarm_sent = True
            self._t_phase = t_s
            self._note("info", "still armed on the ground: disarming")
            return [self._command(Act.DISARM, "disarming")]
        if self._disarm_sent and self._pending is None and t_s - self._t_phase > \
                DISARM_CONFIRM_S:
            self.end_reason += "; still armed after our disarm"
            return self._finish(t_s)
        return []

    # ---- abnormal end
    def _update_aborting(self, t_s: float, obs: Observation) -> list[Action]:
        self._pending = None
        self.engaged = False
        if not obs.link_ok:
            return self._lost_link(t_s)
        if not obs.armed:
            self.landed = True
            self._note("notice", "on the ground, disarmed")
            return self._finish(t_s)
        airborne = obs.in_air or obs.landed_state in _AIRBORNE_STATES
        if not airborne:
            self._note("info", "on the ground: disarming")
            self._expect_armed = False
            self._enter(Step.AWAIT_DISARM, t_s)
            self._disarm_sent = True
            return [self._command(Act.DISARM, "disarming on the ground")]
        return self._enter(Step.HOLDING, t_s)

    def _update_link_wait(self, t_s: float, obs: Observation) -> list[Action]:
        if obs.link_ok:
            self._note("warning", "link back: hold, then land")
            self._allowed = frozenset()      # what changed meanwhile was not seen: no verdict
            return self._enter(Step.ABORTING, t_s)
        if t_s - self._t_phase > LINK_RETURN_WAIT_S:
            self.end_reason += (f"; the link did not come back within {LINK_RETURN_WAIT_S:g} s: "
                                "the vehicle's own failsafe is in charge")
            return self._finish(t_s)
        return []

    def _enter_holding(self, t_s: float) -> list[Action]:
        self._hold_t = t_s
        mode = self._last_mode
        self._expect({MODE_HOLD, MODE_LAND}, t_s=t_s)
        if mode in (MODE_HOLD, MODE_LAND):
            return []
        return [self._command(Act.HOLD, "holding")]

    def _update_holding(self, t_s: float, obs: Observation) -> list[Action]:
        if not obs.link_ok:
            return self._lost_link(t_s)
        r = self._take_result(t_s)
        if r is not None and not r[0]:
            self._note("warning", f"hold refused: {r[1]}; landing")
            return self._enter(Step.LANDING, t_s)
        if self._pending is None and t_s - self._hold_t >= HOLD_BEFORE_LAND_S - 1e-9:
            return self._enter(Step.LANDING, t_s)
        return []

    # ---- the pilot's
    def _enter_pilot(self, t_s: float) -> list[Action]:
        self.engaged = False
        self._allowed = frozenset()
        self._expect_armed = False
        return []

    def _update_pilot(self, t_s: float, obs: Observation) -> list[Action]:
        if not obs.armed:
            self.landed = True
            self._note("notice", "the vehicle is disarmed (under the pilot's command)")
            return self._finish(t_s)
        if t_s - self._t_phase >= self.options.pilot_watch_s:
            self._note("info", f"watched the pilot's flight {self.options.pilot_watch_s:g} s; "
                       "the app ends (nothing was sent)")
            return self._finish(t_s)
        return []

    # ================================================================ helpers
    def _note(self, level: str, text: str) -> None:
        self.events.append((level, text))

    def _record(self, kind: str, message: str, t_s: float) -> None:
        self.failsafes.append({"t_s": t_s, "kind": kind, "message": message,
                               "phase": self.phase.name})
        level = "warning" if kind == "interrupted" else "critical"
        self._note(level, f"failsafe {kind}: {message}")


# the phases Sequencer.step tests, as globals (an Enum member by its class costs ~70 ns)
_PREFLIGHT, _DONE, _PILOT, _LINK_WAIT, _TRACKING = (Step.PREFLIGHT, Step.DONE, Step.PILOT,
                                                    Step.LINK_WAIT, Step.TRACKING)

# the phases' update functions, looked up once (Sequencer.step)
_UPDATE = {st: getattr(Sequencer, "_update_" + st.value[0]) for st in Step
           if hasattr(Sequencer, "_update_" + st.value[0])}
