"""Pre-flight: what ``uam-offboard fly`` checks before it commands anything.

Nothing here sends a command that changes the vehicle's state: it listens (heartbeat,
extended state, health) and reads parameters (PARAM_REQUEST_READ). A refusal raises
:class:`PreflightRefused`; the driver ends on it *without any vehicle command* (no hold,
land, disarm, mode change), prints its one line and exits :data:`EXIT_REFUSED` (3).

Order (each step only if the previous passed):

1. :func:`check_log_dir` - before connecting: the log folder can be created and written.
2. :func:`run_preflight` after the connection:

   a. the vehicle's state is known (a heartbeat with a PX4 mode, a landed state);
   b. it is disarmed and on the ground (``uam-offboard`` flies from the ground; an armed
      or flying vehicle belongs to someone else - it is not disarmed or landed for them);
   c. health: local position, home, pre-arm checks (``VehicleLink.wait_healthy``);
   d. b again (the state may change while we wait for health);
   e. the safety parameters (:data:`SAFETY_PARAMS`) are read and judged by
      :func:`assess_params`, a pure function of the values and the :class:`PreflightPolicy`.

The rules of e, and why (PX4's parameter reference, ``commander_params.c`` /
``failsafe.cpp`` of PX4 v1.14-v1.16; docs/flying.md "Pre-flight refusals"):

* ``COM_OBL_RC_ACT`` is what PX4 does when our setpoints stop (offboard loss). Refused
  unless ``--allow-unsafe-failsafe``: a value PX4 does not define (-1 is "Disabled" in PX4
  <= v1.13; an unknown value means we cannot say what the vehicle will do), 6 Terminate and
  7 Disarm (both drop an airborne vehicle and its arm out of the sky).
* ``COM_OF_LOSS_T`` is how long PX4 keeps flying our last setpoint after the stream stops.
  An attitude setpoint is open-loop in position: frozen at a tilt theta it accelerates the
  vehicle sideways at g tan(theta), so in T seconds it drifts 0.5 g tan(theta) T^2 - at a
  modest 10 deg, 0.9 m after PX4's default 1 s but 3.5 m after :data:`MAX_OF_LOSS_T_S` = 2 s
  and 7.8 m after 3 s. Longer than 2 s (twice PX4's default) is refused unless
  ``--allow-unsafe-failsafe``. Unreadable: refused the same way (we cannot know).
* ``MPC_THR_HOVER`` scales every thrust the app sends (``ThrustModel``). Unreadable: refused
  unless ``--hover-thrust U`` gives it (no silent default); outside PX4's range 0.1 .. 0.8:
  refused (the app would otherwise fly a clamped, wrong thrust model).
* ``THR_MDL_FAC`` (thrust curve): unreadable -> 0 (a linear curve, PX4's default), said on
  the start line and recorded; not a refusal.
* ``NAV_DLL_ACT`` (GCS link loss) and ``GF_ACTION`` (geofence breach), where the vehicle has
  them: shown and recorded; 0 Disabled / 0 None and the Terminate / Disarm actions are
  warnings, not refusals (PX4's own default for NAV_DLL_ACT is 0 Disabled).
"""

from __future__ import annotations

import asyncio
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from uam_offboard.errors import LinkError, UamError

__all__ = [
    "EXIT_REFUSED", "EXIT_LOG_INCOMPLETE", "MAX_OF_LOSS_T_S", "HOVER_THRUST_RANGE",
    "SAFETY_PARAMS", "OFFBOARD_LOSS_ACTIONS", "DATALINK_LOSS_ACTIONS", "GEOFENCE_ACTIONS",
    "PreflightRefused", "PreflightPolicy", "Assessment", "PreflightReport",
    "assess_params", "state_refusal", "check_log_dir", "run_preflight",
]

EXIT_REFUSED = 3          # refused before flight, the vehicle untouched
EXIT_LOG_INCOMPLETE = 6   # completed and landed, but the flight log is incomplete

MAX_OF_LOSS_T_S = 2.0              # longest accepted COM_OF_LOSS_T [s] (module doc)
HOVER_THRUST_RANGE = (0.1, 0.8)    # PX4's MPC_THR_HOVER @min/@max [norm]
STATE_TIMEOUT_S = 5.0              # wait this long for a heartbeat mode + landed state [s]

# PX4 v1.14+ commander_params.c / failsafe.cpp (Failsafe::fromOffboardLossActParam)
OFFBOARD_LOSS_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized",
                         3: "Return mode", 4: "Land mode", 5: "Hold mode", 6: "Terminate",
                         7: "Disarm"}
UNSAFE_OFFBOARD_LOSS = {6, 7}
# commander_params.c NAV_DLL_ACT (GCS connection loss)
DATALINK_LOSS_ACTIONS = {0: "Disabled", 1: "Hold mode", 2: "Return mode", 3: "Land mode",
                         5: "Terminate", 6: "Disarm"}
# navigator/geofence_params.c GF_ACTION
GEOFENCE_ACTIONS = {0: "None", 1: "Warning", 2: "Hold mode", 3: "Return mode",
                    4: "Terminate", 5: "Land mode"}

# name -> (PX4's type "i" INT32 / "f" FLOAT, what it is)
SAFETY_PARAMS: dict[str, tuple[str, str]] = {   # read in this order (the ones judged first)
    "COM_OF_LOSS_T": ("f", "offboard-loss timeout [s]"),
    "COM_OBL_RC_ACT": ("i", "offboard-loss action"),
    "MPC_THR_HOVER": ("f", "hover thrust [norm]"),
    "THR_MDL_FAC": ("f", "thrust curve factor"),
    "NAV_DLL_ACT": ("i", "GCS link-loss action"),
    "GF_ACTION": ("i", "geofence action"),
}

Note = Callable[..., None]


class PreflightRefused(UamError):
    """The flight is refused before anything was commanded; the vehicle is untouched.

    ``kind``: ``log_dir``, ``state``, ``armed``, ``in_air``, ``unhealthy``, ``params``;
    ``str(exc)`` is the one line to print. ``exit_code`` is :data:`EXIT_REFUSED`.
    ``report``: the :class:`PreflightReport` of a ``params`` refusal (what was read)."""

    exit_code = EXIT_REFUSED

    def __init__(self, kind: str, message: str, report: PreflightReport | None = None):
        self.kind = kind
        self.report = report
        super().__init__(" ".join(message.split()))


class PreflightRefusal(Exception):
    """Raised in ``FlightRunner._preflight`` from a :class:`PreflightRefused` (or a refused
    parameter read): one line, exit 3, the vehicle untouched."""


@dataclass(frozen=True)
class PreflightPolicy:
    """The flags that change the pre-flight rules (``uam-offboard fly``)."""

    hover_thrust_norm: float | None = None   # --hover-thrust: used instead of MPC_THR_HOVER
    allow_unsafe_failsafe: bool = False      # --allow-unsafe-failsafe
    health_timeout_s: float = 30.0
    state_timeout_s: float = STATE_TIMEOUT_S
    param_timeout_s: float = 8.0             # one parameter (MAVSDK gives up after ~3 s)

    def __post_init__(self):
        h = self.hover_thrust_norm
        if h is not None and not (math.isfinite(h) and
                                  HOVER_THRUST_RANGE[0] <= h <= HOVER_THRUST_RANGE[1]):
            raise ValueError(f"--hover-thrust {h!r}: expected {HOVER_THRUST_RANGE[0]} .. "
                             f"{HOVER_THRUST_RANGE[1]} (PX4's MPC_THR_HOVER range)")


@dataclass
class Assessment:
    """What :func:`assess_params` decided (pure data)."""

    refusals: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    overridden: list[str] = field(default_factory=list)   # refusals waived by the flag
    hover_thrust_norm: float = math.nan
    hover_source: str = ""
    thr_mdl_fac: float = 0.0
    thr_mdl_fac_source: str = ""
    shown: dict[str, str] = field(default_factory=dict)   # name -> "value (meaning)"


def _action(table: Mapping[int, str], v) -> str:
    return table.get(int(v), "undefined") if _is_int(v) else "undefined"


def _is_int(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and float(v) == int(v)


def assess_params(values: Mapping[str, float | int | None],
                  policy: PreflightPolicy = PreflightPolicy()) -> Assessment:
    """Judge the safety parameters read from the vehicle (``None``: not read / absent).

    Pure: the rules of the module doc, nothing else. The refusals that
    ``policy.allow_unsafe_failsafe`` waives move to ``overridden`` (and stay warnings)."""
    a = Assessment()
    unsafe: list[str] = []
    # ---- offboard loss: the vehicle's own answer when our setpoints stop
    act = values.get("COM_OBL_RC_ACT")
    if act is None:
        unsafe.append("COM_OBL_RC_ACT (offboard-loss action) could not be read")
        a.shown["COM_OBL_RC_ACT"] = "unread"
    else:
        meaning = _action(OFFBOARD_LOSS_ACTIONS, act)
        a.shown["COM_OBL_RC_ACT"] = f"{act:g} ({meaning})"
        if meaning == "undefined":
            what = "Disabled in PX4 <= v1.13" if _is_int(act) and int(act) == -1 else \
                "not a value PX4 defines"
            unsafe.append(f"COM_OBL_RC_ACT {act:g} ({what}): the vehicle's offboard-loss "
                          "action is disabled or unknown")
        elif int(act) in UNSAFE_OFFBOARD_LOSS:
            unsafe.append(f"COM_OBL_RC_ACT {int(act)} ({meaning}) would drop the vehicle "
                          "when our setpoints stop; set 4 (Land) or 5 (Hold)")
    t = values.get("COM_OF_LOSS_T")
    if t is None:
        unsafe.append("COM_OF_LOSS_T (offboard-loss timeout) could not be read")
        a.shown["COM_OF_LOSS_T"] = "unread"
    else:
        a.shown["COM_OF_LOSS_T"] = f"{t:g} s"
        if not (math.isfinite(t) and t <= MAX_OF_LOSS_T_S):
            unsafe.append(f"COM_OF_LOSS_T {t:g} s is longer than {MAX_OF_LOSS_T_S:g} s: the "
                          "vehicle would fly our last setpoint that long after a loss")
    if policy.allow_unsafe_failsafe:
        a.overridden = unsafe
        a.warnings += [f"{u} (accepted: --allow-unsafe-failsafe)" for u in unsafe]
    else:
        a.refusals += [f"{u} (override: --allow-unsafe-failsafe)" for u in unsafe]
    # ---- link loss and geofence: shown, warned
    for name, table, off in (("NAV_DLL_ACT", DATALINK_LOSS_ACTIONS, 0),
                             ("GF_ACTION", GEOFENCE_ACTIONS, 0)):
        v = values.get(name)
        if v is None:
            a.shown[name] = "absent"
            continue
        meaning = _action(table, v)
        a.shown[name] = f"{v:g} ({meaning})"
        if meaning in ("Terminate", "Disarm", "undefined") or (_is_int(v) and int(v) == off):
            a.warnings.append(f"{name} {v:g} ({meaning})")
    # ---- thrust model
    hov = values.get("MPC_THR_HOVER")
    lo, hi = HOVER_THRUST_RANGE
    if policy.hover_thrust_norm is not None:
        a.hover_thrust_norm = float(policy.hover_thrust_norm)
        a.hover_source = "--hover-thrust"
        a.shown["MPC_THR_HOVER"] = "unread" if hov is None else f"{hov:.3f}"
        if hov is not None and math.isfinite(hov) and abs(hov - a.hover_thrust_norm) > 0.05:
            a.warnings.append(f"--hover-thrust {a.hover_thrust_norm:g} differs from the "
                              f"vehicle's MPC_THR_HOVER {hov:.3f}")
    elif hov is None:
        a.refusals.append("MPC_THR_HOVER (hover thrust) could not be read; give it with "
                          "--hover-thrust U")
        a.shown["MPC_THR_HOVER"] = "unread"
    elif not (math.isfinite(hov) and lo <= hov <= hi):
        a.refusals.append(f"MPC_THR_HOVER {hov:g} is outside PX4's range {lo:g} .. {hi:g}; "
                          "fix it on the vehicle or give --hover-thrust U")
        a.shown["MPC_THR_HOVER"] = f"{hov:g}"
    else:
        a.hover_thrust_norm = float(hov)
        a.hover_source = "MPC_THR_HOVER"
        a.shown["MPC_THR_HOVER"] = f"{hov:.3f}"
    fac = values.get("THR_MDL_FAC")
    if fac is None or not (math.isfinite(fac) and 0.0 <= fac <= 1.0):
        a.thr_mdl_fac, a.thr_mdl_fac_source = 0.0, "default 0 (THR_MDL_FAC unread)"
        a.shown["THR_MDL_FAC"] = "unread -> 0" if fac is None else f"{fac:g} invalid -> 0"
        a.warnings.append(f"THR_MDL_FAC {'unread' if fac is None else f'{fac:g}'}: "
                          "assuming 0 (a linear thrust curve)")
    else:
        a.thr_mdl_fac, a.thr_mdl_fac_source = float(fac), "THR_MDL_FAC"
        a.shown["THR_MDL_FAC"] = f"{fac:.2f}"
    return a


def state_refusal(*, armed: bool, in_air: bool, landed_state: str,
                  flight_mode: str) -> PreflightRefused | None:
    """The refusal for a vehicle that is not disarmed on the ground, else None."""
    airborne = in_air or landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")
    if airborne:
        return PreflightRefused(
            "in_air", f"the vehicle is in the air (landed state {landed_state}, mode "
            f"{flight_mode}, {'armed' if armed else 'disarmed'}); uam-offboard flies from the "
            "ground and does not take over a flying vehicle - nothing was sent to it")
    if armed:
        return PreflightRefused(
            "armed", f"the vehicle is already armed (mode {flight_mode}, on the ground); "
            "disarm it first - nothing was sent to it")
    return None


@dataclass
class PreflightReport:
    """What the pre-flight found: the parameters read and the assessment."""

    values: dict[str, float | int | None]
    errors: dict[str, str]
    assessment: Assessment
    policy: PreflightPolicy
    all_params: dict[str, int | float] = field(default_factory=dict)  # more to log, if any

    @property
    def hover_thrust_norm(self) -> float:
        return self.assessment.hover_thrust_norm

    @property
    def thr_mdl_fac(self) -> float:
        return self.assessment.thr_mdl_fac

    def start_line(self) -> str:
        """One line for the dashboard / the log: the vehicle's failsafes and thrust model."""
        s = self.assessment.shown
        return ("vehicle: offboard loss COM_OBL_RC_ACT " + s.get("COM_OBL_RC_ACT", "?")
                + " after COM_OF_LOSS_T " + s.get("COM_OF_LOSS_T", "?")
                + "; NAV_DLL_ACT " + s.get("NAV_DLL_ACT", "?")
                + "; GF_ACTION " + s.get("GF_ACTION", "?")
                + f"; hover {self.hover_thrust_norm:.3f} ({self.assessment.hover_source})"
                + f", THR_MDL_FAC {self.thr_mdl_fac:.2f} ({self.assessment.thr_mdl_fac_source})")

    def log_params(self) -> dict[str, int | float]:
        """The parameters read (and ``all_params``), for the flight log: ULog parameters
        and meta ``params``, as PX4's own logs hold them."""
        out: dict[str, int | float] = dict(self.all_params)
        for name, v in self.values.items():
            if v is None:
                continue
            out[name] = int(v) if SAFETY_PARAMS.get(name, ("f",))[0] == "i" else float(v)
        return out

    def record(self) -> dict:
        """For the log meta and the summary (JSON)."""
        a = self.assessment
        return {"params": self.log_params(),
                "unread": dict(self.errors),
                "shown": dict(a.shown),
                "warnings": list(a.warnings),
                "overridden": list(a.overridden),
                "hover_thrust_norm": a.hover_thrust_norm,
                "hover_thrust_source": a.hover_source,
                "thr_mdl_fac": a.thr_mdl_fac,
                "thr_mdl_fac_source": a.thr_mdl_fac_source,
                "allow_unsafe_failsafe": self.policy.allow_unsafe_failsafe,
                "max_of_loss_t_s": MAX_OF_LOSS_T_S}


def check_log_dir(path: str | os.PathLike) -> Path:
    """Before connecting: create ``path`` if needed and prove it takes a file (create,
    write, fsync, delete a probe). Raises :class:`PreflightRefused` (``log_dir``)."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".uam-probe-", dir=p)
        try:
            os.write(fd, b"uam-offboard log folder probe\n" * 8)
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise PreflightRefused("log_dir", f"log folder {p} is not writable "
                               f"({exc.strerror or exc}); give --log-dir DIR") from None
    return p


async def _wait_state(cache, timeout_s: float) -> bool:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while cache.flight_mode == "UNKNOWN" or cache.landed_state == "UNKNOWN":
        if loop.time() >= deadline:
            return False
        await asyncio.sleep(0.05)
    return True


def _check_state(cache) -> None:
    refusal = state_refusal(armed=bool(cache.armed), in_air=bool(cache.in_air),
                            landed_state=cache.landed_state, flight_mode=cache.flight_mode)
    if refusal is not None:
        raise refusal


async def run_preflight(link, policy: PreflightPolicy = PreflightPolicy(),
                        note: Note | None = None) -> PreflightReport:
    """Steps 2a-e of the module doc on a connected :class:`~uam_offboard.link.VehicleLink`.
    Returns the report or raises :class:`PreflightRefused`; sends nothing that changes the
    vehicle (listens and reads parameters only)."""
    note = note or (lambda text, level="info": None)
    cache = link.cache
    if not await _wait_state(cache, policy.state_timeout_s):
        raise PreflightRefused(
            "state", f"the vehicle's state is unknown after {policy.state_timeout_s:g} s "
            f"(mode {cache.flight_mode}, landed state {cache.landed_state}): no PX4 "
            "heartbeat mode or EXTENDED_SYS_STATE")
    _check_state(cache)
    note("disarmed on the ground; waiting for health")
    try:
        await link.wait_healthy(policy.health_timeout_s)
    except LinkError as exc:
        raise PreflightRefused("unhealthy", str(exc)) from None
    _check_state(cache)
    values: dict[str, float | int | None] = {}
    errors: dict[str, str] = {}
    # One by one, in order (MAVSDK serialises parameter reads; an absent one costs its own
    # timeout, ~3 s with retries). Not PARAM_REQUEST_LIST: MAVSDK 4.1 retries a missing
    # entry of the list forever, which would also block its destroy().
    for name, (kind, _) in SAFETY_PARAMS.items():
        v, err = await link.read_param(name, kind, timeout_s=policy.param_timeout_s)
        values[name] = v
        if v is None:
            errors[name] = err
    a = assess_params(values, policy)
    report = PreflightReport(values, errors, a, policy)
    if a.refusals:
        raise PreflightRefused("params", "unsafe vehicle parameters: " + "; ".join(a.refusals),
                               report)
    return report
