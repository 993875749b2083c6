"""Offline replay: re-run a controller on a recorded flight's states and references and
compare its commands with the ones the flight sent - a regression tool for tuning.

At every record where the flight's law produced an output (a finite ``thrust_n``: the law
updated its RBF weights, command filter and integrators there) the recorded NED/FRD state
goes through the flight's own telemetry -> state step (``flight.setpoint.state_from_telemetry``,
as a ``TelemetrySnapshot`` of the record) and the reference is converted to the controller's
z-up ``Reference`` (with :mod:`uam_offboard.frames` only); both are passed to ``UamController.step`` with the recorded time
step (clamped as the app clamps it), the flight's resets and adaptation switches
(:func:`run_schedule`). Records where the law refused its input (stale or non-finite state)
are skipped: the law froze there too. The new attitude setpoint (quaternion) and thrust are
compared with the recorded ``q_d_ned``, ``thrust_n`` and ``thrust_norm`` where the flight
sent a command (``ctrl_valid`` = 1).

What the log does not hold is reconstructed: the reference's arm joint rates and
accelerations (and yaw rate) are differentiated from ``ref_arm_rad`` (``ref_yaw_ned_rad``) by
central differences (three-point stencils), exact for a fixed arm and O(dt^2) for a smooth
arm trajectory. The tolerance this gives and its test: docs/report_replay.md.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uam_offboard.control import ControllerConfig, Reference, UamController, VehicleState
from uam_offboard.control.config import VARIANTS, gains_from_mapping
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.errors import ConfigError
from uam_offboard.flight.setpoint import (
    attitude_setpoint_ned,
    clamp_dt,
    state_from_telemetry,
    thrust_setpoint_norm,
)
from uam_offboard.flight.vocabulary import Flag
from uam_offboard.frames import (
    ned_to_zup,
    quat_ned_to_zup,
)
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.model.params import UamParams
from uam_offboard.records.log_facts import controller_ran, log_vehicle, pyplot, save_figure
from uam_offboard.records.reader import FlightData, FlightSetup, flight_setup, read_flight_log
from uam_offboard.rotations import euler_zyx_to_quat, quat_conj, quat_mul, quat_to_euler_zyx

__all__ = ["ReplaySetup", "ReplayResult", "setup_from_log", "replay", "log_vehicle",
           "controller_ran", "run_schedule", "summary_text",
           "thrust_model_from_log", "recorded_inputs", "write_replay", "TOLERANCE",
           "quat_angle_deg"]

# Same controller and gains as the flight: the replayed commands match the recorded ones
# within these bounds when the reference's arm rates are continuous (tested in
# tests/unit/test_records_replay.py on a 100 Hz flight with a swinging arm; measured max
# 7e-5 deg, 6e-5 N, 9e-7 normalised from the CSV, 3e-4 deg, 2e-4 N, 3e-6 from the ULog: at
# least 25x below the bounds). The residual is the O(dt^2) differentiation of the
# reference's arm angles (and float32 in a ULog).
TOLERANCE = {
    "angle_max_deg": 0.01,       # attitude setpoint: largest rotation angle between them
    "thrust_max_n": 0.005,       # collective thrust [N]
    "thrust_norm_max": 1e-4,     # normalised thrust (0..1)
}

# Where a flight's settings are looked up in its log (``S.meta.json`` "meta" / "params"),
# first found wins; what is missing is listed in ``ReplaySetup.sources["log_lacks"]``.
META_KEYS = {
    "controller_config": "meta: the ControllerConfig flown, as a mapping (dataclasses.asdict)",
    "controller": "meta: the law's name (or {name, variant, gains})",
    "gains": "meta: the gains mapping as in the mission (also 'controller_gains')",
    "controller_variant": "meta: full | underactuated (default underactuated)",
    "vehicle_params": "meta: UamParams fields as a mapping (else 'vehicle_file' / 'vehicle': "
                      "a vehicle YAML path or 'paper')",
    "mission_file": "meta: the mission YAML (its gains, safety.max_tilt_deg and thrust limits)",
    "hover_thrust_norm": "meta (records.reader.flight_setup): the hover thrust the flight "
                         "used (MPC_THR_HOVER or --hover-thrust); else params MPC_THR_HOVER",
    "thr_mdl_fac": "meta (flight_setup): the THR_MDL_FAC the flight used; else params",
    "mission_safety": "meta (flight_setup): the thrust clip of the sent thrust (else the "
                      "mission file's safety)",
    "loop_rate_hz": "meta: nominal loop rate (the dt clamp)",
}
# events that change how the controller was run (effective from the next record)
EVENT_RESET = "controller reset"
EVENT_PRELOAD = "hand-over: preload f_hat_pos_zup_m_s2"   # app/runner.py's (+ JSON list)
EVENT_ADAPT_ON = "adaptation on"
EVENT_ADAPT_OFF = "adaptation off"


# ---------------------------------------------------------------------------- the log's setup
def _load_gains_file(path: str | os.PathLike) -> tuple[dict, str, dict]:
    """(gains mapping, key prefix, line map) of a mission file (``controller: {name,
    gains}``) or a gains file (``gains: {...}``)."""
    from uam_offboard.config import load_yaml

    data, lines = load_yaml(path)
    if isinstance(data, Mapping) and isinstance(data.get("controller"), Mapping):
        gains = data["controller"].get("gains") or {}
        if not isinstance(gains, Mapping):
            raise ConfigError(str(path), "controller.gains", "expected a mapping", gains,
                              lines.get("controller.gains"))
        return dict(gains), "controller.gains", lines
    if isinstance(data, Mapping) and "gains" in data:
        gains = data["gains"] or {}
        if not isinstance(gains, Mapping) or set(data) != {"gains"}:
            raise ConfigError(str(path), None, "expected a mission file (with controller: "
                              "{name, gains}) or a gains file holding only 'gains:'",
                              has_got=False)
        return dict(gains), "gains", lines
    raise ConfigError(str(path), None, "expected a mission file (controller: {name, gains}) "
                      "or a gains file (gains: {...})", has_got=False)


def _log_mission(data: FlightData):
    """The mission the log names (meta mission_file), or None."""
    mf = data.meta.get("mission_file")
    if not (isinstance(mf, str) and Path(mf).is_file()):
        return None
    from uam_offboard.mission import load_mission

    return load_mission(mf)


_ENVELOPE = ("max_tilt_deg", "thrust_min_n", "thrust_max_n")


def controller_from_log(data: FlightData, name: str, *, gains_file=None,
                        variant: str | None = None, mission=None,
                        thrust: ThrustModel | None = None) -> tuple[ControllerConfig, str]:
    """The controller ``name`` with the gains of ``gains_file`` (mission or gains YAML), else
    the flight's (meta controller_config, gains, controller_gains, the mission's), else the
    defaults; then the flight's envelope (tilt and thrust limits: from controller_config, or
    as the app derives them from the mission's safety section and the thrust model).
    Returns (config, a sentence saying where it came from)."""
    meta = data.meta
    full = meta.get("controller_config") if isinstance(meta.get("controller_config"),
                                                       Mapping) else None
    c = meta.get("controller")
    flight_variant = meta.get("controller_variant")
    flight_gains = None
    if isinstance(c, Mapping):
        flight_variant = c.get("variant", flight_variant)
        flight_gains = c.get("gains")
    for key in ("gains", "controller_gains"):
        if isinstance(meta.get(key), Mapping):
            flight_gains = meta[key]
    if full is not None:
        flight_variant = full.get("variant", flight_variant)
    variant = variant or (flight_variant if isinstance(flight_variant, str) else None) \
        or "underactuated"
    if variant not in VARIANTS:
        raise ConfigError(str(data.path), "controller_variant", f"expected one of "
                          f"{list(VARIANTS)}", variant)
    where = f"{data.path} meta"
    if gains_file is not None:
        gains, prefix, lines = _load_gains_file(gains_file)
        cfg = gains_from_mapping(name, gains, file=str(gains_file), prefix=prefix,
                                 lines=lines, variant=variant)
        src = f"gains of {gains_file}"
    elif full is not None:
        body = {k: v for k, v in full.items() if k not in ("name", "variant")}
        cfg = gains_from_mapping(name, body, file=where, prefix="controller_config",
                                 variant=variant)
        src = "the configuration recorded in the log"
    elif flight_gains is not None:
        cfg = gains_from_mapping(name, dict(flight_gains), file=where, prefix="gains",
                                 variant=variant)
        src = "gains recorded in the log"
    elif mission is not None:
        cfg = gains_from_mapping(name, dict(mission.controller.gains),
                                 file=mission.source_file, variant=variant)
        src = f"gains of the log's mission {mission.source_file}"
    else:
        cfg = gains_from_mapping(name, None, variant=variant)
        src = "default gains (the log records none)"
    # the flight envelope, whatever the gains
    if full is not None and all(k in full for k in _ENVELOPE):
        cfg = dataclasses.replace(cfg, **{k: float(full[k]) for k in _ENVELOPE})
        src += "; envelope recorded in the log"
    elif mission is not None and thrust is not None:
        s = mission.safety
        cfg = dataclasses.replace(cfg, max_tilt_deg=s.max_tilt_deg,
                                  thrust_min_n=thrust.thrust_n(s.thrust_min_norm),
                                  thrust_max_n=thrust.thrust_n(s.thrust_max_norm))
        src += "; envelope from the mission's safety limits and the thrust model"
    return cfg, f"{name} {variant}, {src}"


def _event_thrust_model(data: FlightData) -> tuple[float, float] | None:
    """(hover, THR_MDL_FAC) from the app's 'thrust model: hover H, THR_MDL_FAC F' event."""
    import re

    pat = re.compile(r"thrust model: hover ([0-9.eE+-]+), THR_MDL_FAC ([0-9.eE+-]+)")
    for ev in data.events:
        m = pat.search(ev.text)
        if m:
            return float(m.group(1)), float(m.group(2))
    return None


def thrust_model_from_log(data: FlightData, params: UamParams, *, hover: float | None = None,
                          thr_mdl_fac: float | None = None,
                          setup: FlightSetup | None = None) -> tuple[ThrustModel | None, str]:
    """PX4's thrust model of the flight: the flags, else the one the flight itself used
    (``records.reader.flight_setup``: the meta's hover thrust - which is ``--hover-thrust``
    when the pilot gave it, not the vehicle's MPC_THR_HOVER, also in the log - else the
    log's MPC_THR_HOVER parameter; THR_MDL_FAC likewise), else fitted to the log's own
    (thrust_n, thrust_norm) pairs when they fit exactly, else the app's 'thrust model:'
    event. ``setup``: ``flight_setup(data)`` if already read."""
    mass_kg, g = params.total_mass_kg, params.gravity_m_s2

    def model(h, f):
        return ThrustModel(hover_thrust_norm=float(h), thr_mdl_fac=float(f), mass_kg=mass_kg,
                           gravity_m_s2=g)

    fs = setup if setup is not None else flight_setup(data)
    h = hover if hover is not None else fs.hover_thrust_norm
    f = thr_mdl_fac if thr_mdl_fac is not None else fs.thr_mdl_fac
    if isinstance(h, (int, float)) and math.isfinite(h):
        if hover is not None:
            src = "flags"
        elif fs.hover_thrust_source == "MPC_THR_HOVER" and "hover_thrust_norm" not in data.meta:
            src = "the log's MPC_THR_HOVER"
        else:
            src = f"the flight's own hover thrust {h:g} ({fs.hover_thrust_source})"
        fac = float(f) if isinstance(f, (int, float)) and math.isfinite(f) else 0.0
        return model(h, fac), f"{src}, THR_MDL_FAC {fac:g}"
    fit = _fit_thrust_model(data, mass_kg, g, thr_mdl_fac)
    if fit is not None:
        return model(*fit), (f"fitted exactly to the log's thrust_n/thrust_norm (hover "
                             f"{fit[0]:.5f}, THR_MDL_FAC {fit[1]:.4f})")
    ev = _event_thrust_model(data)
    if ev is not None:
        fac = thr_mdl_fac if thr_mdl_fac is not None else ev[1]
        return model(ev[0], fac), (f"the log's 'thrust model' event (hover {ev[0]:g}, "
                                   f"THR_MDL_FAC {fac:g}, rounded)")
    return None, "none: the log has no MPC_THR_HOVER and no usable thrust pairs"


def _fit_thrust_model(data: FlightData, mass_kg: float, g: float,
                      thr_mdl_fac: float | None) -> tuple[float, float] | None:
    """thrust_n = T_max (f u^2 + (1 - f) u) = a u^2 + b u, least squares in (a, b) over the
    samples not at a clip (0, 1, or a repeated extreme); accepted only when it fits to 1e-6."""
    if len(data) < 3:
        return None
    u, T = data["thrust_norm"], data["thrust_n"]
    ok = np.isfinite(u) & np.isfinite(T) & (u > 1e-6) & (u < 1.0 - 1e-6)
    for ext in (np.min, np.max):  # a limit the app clipped to shows as a repeated value
        if ok.sum() >= 3:
            v = ext(u[ok])
            if np.sum(u[ok] == v) > 2:
                ok &= u != v
    if ok.sum() < 3 or np.ptp(u[ok]) < 1e-6:
        return None
    A = np.column_stack([u[ok] ** 2, u[ok]])
    (a, b), *_ = np.linalg.lstsq(A, T[ok], rcond=None)
    t_max = a + b
    if not t_max > 0.0:
        return None
    resid = np.max(np.abs(A @ (a, b) - T[ok]))
    if resid > 1e-6 * t_max:
        return None
    fac = float(thr_mdl_fac) if thr_mdl_fac is not None else a / t_max
    if -1e-6 < fac < 0.0:  # a linear curve, fitted with rounding noise
        fac = 0.0
    if not 0.0 <= fac <= 1.0:
        return None
    r = mass_kg * g / t_max  # rel(hover) = m g / T_max; solve f u^2 + (1 - f) u = r
    hov = r if fac < 1e-9 else (-(1 - fac) + math.sqrt((1 - fac) ** 2 + 4 * fac * r)) / (2 * fac)
    return (hov, fac) if 0.05 <= hov <= 0.95 else None


@dataclass
class ReplaySetup:
    """Everything a replay needs, with where each piece came from.

    ``thrust_norm_limits``: the clip the app applies to the normalised thrust it sends;
    ``nominal_period_s``: the loop period (dt is clamped to DT_CLAMP_PERIODS of it)."""

    config: ControllerConfig
    params: UamParams
    thrust: ThrustModel | None
    thrust_norm_limits: tuple[float, float] = (0.0, 1.0)
    nominal_period_s: float = math.nan
    sources: dict = field(default_factory=dict)
    attitude_lead_s: float = 0.0     # the app's lead of the sent attitude (meta or mission)


def setup_from_log(data: FlightData, name: str, *, gains_file=None, variant=None,
                   vehicle_file=None, hover=None, thr_mdl_fac=None) -> ReplaySetup:
    """Controller, vehicle and thrust model for replaying ``data`` with law ``name``.

    The flight's own setup (``records.reader.flight_setup``: controller config, vehicle
    model, thrust model, thrust clip, attitude lead, loop rate, all in the log since log
    version 3) comes first, so a replay is exact without the mission file; the mission file
    the log names is only a fallback for older logs. The flags override."""
    fs = flight_setup(data)
    params, vsrc = log_vehicle(data, vehicle_file)
    thrust, tsrc = thrust_model_from_log(data, params, hover=hover, thr_mdl_fac=thr_mdl_fac,
                                         setup=fs)
    mission = _log_mission(data) if fs.missing else None   # only what the log lacks
    cfg, csrc = controller_from_log(data, name, gains_file=gains_file, variant=variant,
                                    mission=mission, thrust=thrust)
    limits = (0.0, 1.0)
    if fs.thrust_norm_limits is not None:
        limits = fs.thrust_norm_limits
    elif mission is not None:
        limits = (mission.safety.thrust_min_norm, mission.safety.thrust_max_norm)
    lead = fs.attitude_lead_s
    if lead is None or lead < 0.0:
        lead = mission.controller.attitude_lead_s if mission is not None else 0.0
    rate = fs.loop_rate_hz
    period = 1.0 / rate if rate is not None and rate > 0 else math.nan
    meta = data.meta
    lacks = []
    if "controller_config" not in meta:
        lacks.append("controller_config")
    if "vehicle_params" not in meta:
        lacks.append("vehicle_params")
    if fs.hover_thrust_norm is None:
        lacks.append("MPC_THR_HOVER")
    if fs.thr_mdl_fac is None:
        lacks.append("THR_MDL_FAC")
    if "loop_rate_hz" not in meta:
        lacks.append("loop_rate_hz")
    return ReplaySetup(cfg, params, thrust, limits, period,
                       {"controller": csrc, "vehicle": vsrc, "thrust_model": tsrc,
                        "mission": mission.source_file if mission is not None else None,
                        "log_lacks": lacks}, float(lead))


# ---------------------------------------------------------------------------- inputs
def _finite_runs(t: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    idx = np.flatnonzero(np.isfinite(y) & np.isfinite(t))
    if idx.size == 0:
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)


def _derivative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """dy/dt by central differences (np.gradient, 2nd order) over each run of finite
    samples; a run of one sample has derivative 0."""
    out = np.full_like(y, np.nan, dtype=float)
    for run in _finite_runs(t, y):
        if run.size == 1:
            out[run] = 0.0
        elif run.size == 2:
            out[run] = (y[run[1]] - y[run[0]]) / (t[run[1]] - t[run[0]])
        else:
            out[run] = np.gradient(y[run], t[run], edge_order=2)
    return out


def _second_derivative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d2y/dt2 by the three-point stencil (2nd order on a uniform grid) over each run of
    finite samples, extrapolated linearly to the run's ends; runs under 3 samples give 0."""
    out = np.full_like(y, np.nan, dtype=float)
    for run in _finite_runs(t, y):
        if run.size < 3:
            out[run] = 0.0
            continue
        tt, yy = t[run], y[run]
        h1, h2 = tt[1:-1] - tt[:-2], tt[2:] - tt[1:-1]
        mid = 2.0 * (yy[:-2] / (h1 * (h1 + h2)) - yy[1:-1] / (h1 * h2)
                     + yy[2:] / (h2 * (h1 + h2)))
        if mid.size == 1:
            out[run] = mid[0]
            continue
        out[run[1:-1]] = mid
        out[run[0]] = 2.0 * mid[0] - mid[1]
        out[run[-1]] = 2.0 * mid[-1] - mid[-2]
    return out


@dataclass
class RecordedInputs:
    """The controller's inputs at every record, z-up (arrays of N rows)."""

    t_s: np.ndarray
    dt_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    euler_rad: np.ndarray
    omega_b_rad_s: np.ndarray
    arm_rad: np.ndarray
    arm_rate_rad_s: np.ndarray
    ref_pos_m: np.ndarray
    ref_vel_m_s: np.ndarray
    ref_acc_m_s2: np.ndarray
    ref_yaw_rad: np.ndarray
    ref_yaw_rate_rad_s: np.ndarray
    ref_arm_rad: np.ndarray
    ref_arm_rate_rad_s: np.ndarray
    ref_arm_acc_rad_s2: np.ndarray


def _states_from_log(data: FlightData, t: np.ndarray, ref_arm: np.ndarray,
                     ref_arm_rate: np.ndarray) -> dict[str, np.ndarray]:
    """The controller's state at every record, built as the flight built it: a
    :class:`~uam_offboard.link.TelemetrySnapshot` of the record's NED/FRD values (the
    position sample's age from ``pos_age_ms``; arm telemetry fresh where it was logged)
    through the flight's own :func:`~uam_offboard.flight.setpoint.state_from_telemetry`
    (the prediction by the sample's age, the frame changes, the arm's fallback to the
    reference). Home is the local origin: the log's positions and references are both
    local NED. A log without the quaternion gives it from its Euler angles."""
    n = t.size
    cols = {k: np.asarray(data[k], dtype=float) for k in
            ("pos_ned_m", "vel_ned_m_s", "q_ned", "omega_frd_rad_s", "arm_rad",
             "arm_rate_rad_s", "euler_ned_rad")}
    age = (np.asarray(data["pos_age_ms"], dtype=float) * 1e-3 if "pos_age_ms" in data
           else np.full(n, math.nan))     # log v1: no age, no prediction (as flown)
    out = {k: np.full((n, m), np.nan) for k, m in (("pos_m", 3), ("vel_m_s", 3),
                                                    ("euler_rad", 3), ("omega_b_rad_s", 3),
                                                    ("arm_rad", 2), ("arm_rate_rad_s", 2))}
    snap, st, home = TelemetrySnapshot(), VehicleState(), np.zeros(3)
    for i in range(n):
        snap.t_s = float(t[i])
        snap.pos_ned_m[:] = cols["pos_ned_m"][i]
        snap.vel_ned_m_s[:] = cols["vel_ned_m_s"][i]
        q = cols["q_ned"][i]
        if not (np.all(np.isfinite(q)) and float(q @ q) > 0.0):
            e = cols["euler_ned_rad"][i]
            q = euler_zyx_to_quat(*e) if np.all(np.isfinite(e)) else q
        snap.q_ned[:] = q
        snap.omega_frd_rad_s[:] = cols["omega_frd_rad_s"][i]
        snap.arm_rad[:] = cols["arm_rad"][i]
        snap.arm_rate_rad_s[:] = cols["arm_rate_rad_s"][i]
        snap.age_arm_s = 0.0 if np.all(np.isfinite(snap.arm_rad)) else math.inf
        snap.age_posvel_s = float(age[i])
        state_from_telemetry(snap, home, st, ref_arm[i], ref_arm_rate[i])
        for k, a in out.items():
            a[i] = getattr(st, k)
    return out


def recorded_inputs(data: FlightData, *, dt_source: str = "t_s",
                    nominal_period_s: float = math.nan) -> RecordedInputs:
    """States and references of the log in the controller's frames. The states come
    through the flight's own telemetry -> state step (:func:`_states_from_log`).

    ``dt_source``: ``t_s`` - the mission time since the previous record (the app runs the
    law on every tick once it has a reference; the first record uses its ``period_ms``) or
    ``period`` - the ``period_ms`` column. Either is clamped to DT_CLAMP_PERIODS nominal
    periods when ``nominal_period_s`` is known, as the app clamps it.
    """
    t = np.asarray(data.t_s, dtype=float)
    n = t.size
    period = np.asarray(data["period_ms"], dtype=float) * 1e-3
    if dt_source == "t_s":
        dt = np.empty(n)
        dt[1:] = np.diff(t)
        if n:
            med = float(np.median(np.diff(t))) if n > 1 else math.nan
            dt[0] = period[0] if math.isfinite(period[0]) and period[0] > 0 else med
    elif dt_source == "period":
        dt = period.copy()
    else:
        raise ValueError(f"dt_source {dt_source!r}: expected 't_s' or 'period'")
    if math.isfinite(nominal_period_s) and nominal_period_s > 0:
        dt = clamp_dt(dt, nominal_period_s)      # the flight's own clamp
    ref_yaw = -np.asarray(data["ref_yaw_ned_rad"], dtype=float)  # yaw_zup = -yaw_ned
    yaw_unwrapped = ref_yaw.copy()
    fin = np.isfinite(ref_yaw)
    yaw_unwrapped[fin] = np.unwrap(ref_yaw[fin])
    ref_arm = np.asarray(data["ref_arm_rad"], dtype=float)
    arm_rate = np.column_stack([_derivative(t, ref_arm[:, j]) for j in range(2)])
    arm_acc = np.column_stack([_second_derivative(t, ref_arm[:, j]) for j in range(2)])
    states = _states_from_log(data, t, ref_arm, arm_rate)
    return RecordedInputs(
        t_s=t, dt_s=dt, **states,
        ref_pos_m=ned_to_zup(data["ref_pos_ned_m"]), ref_vel_m_s=ned_to_zup(data["ref_vel_ned_m_s"]),
        ref_acc_m_s2=ned_to_zup(data["ref_acc_ned_m_s2"]), ref_yaw_rad=ref_yaw,
        ref_yaw_rate_rad_s=_derivative(t, yaw_unwrapped),
        ref_arm_rad=ref_arm, ref_arm_rate_rad_s=arm_rate, ref_arm_acc_rad_s2=arm_acc)


# ---------------------------------------------------------------------------- replay
def quat_angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    """Angle of the rotation between two attitude quaternions [deg] (sign-invariant)."""
    d = quat_mul(quat_conj(q1), q2)
    v = math.sqrt(d[1] ** 2 + d[2] ** 2 + d[3] ** 2)
    return math.degrees(2.0 * math.atan2(v, abs(d[0])))


def _wrap_deg(x: np.ndarray) -> np.ndarray:
    return (x + 180.0) % 360.0 - 180.0


@dataclass
class ReplayResult:
    """Per-tick recorded and replayed commands and their differences, and the summary."""

    t_s: np.ndarray
    compared: np.ndarray          # bool (N,): both valid and finite
    angle_deg: np.ndarray         # rotation between the attitude setpoints
    d_euler_deg: np.ndarray       # (N, 3) replayed - recorded roll, pitch, yaw (z-up)
    euler_d_rec_deg: np.ndarray   # (N, 3) z-up
    euler_d_new_deg: np.ndarray
    thrust_rec_n: np.ndarray
    thrust_new_n: np.ndarray
    thrust_norm_rec: np.ndarray
    thrust_norm_new: np.ndarray
    summary: dict
    setup: ReplaySetup


def _stats(x: np.ndarray, t: np.ndarray) -> dict:
    ok = np.isfinite(x)
    if not ok.any():
        return {"rms": math.nan, "max": math.nan, "p99": math.nan, "t_of_max_s": math.nan}
    a = np.abs(x[ok])
    k = int(np.argmax(a))
    return {"rms": float(np.sqrt(np.mean(a * a))), "max": float(a[k]),
            "p99": float(np.percentile(a, 99)), "t_of_max_s": float(t[ok][k])}


def preload_schedule(data: FlightData) -> dict[int, np.ndarray]:
    """{record index: preload} from the app's hand-over events (``EVENT_PRELOAD [fx, fy,
    fz] ...``), each taking effect from the next record, as a reset does."""
    n = len(data)
    ts = np.asarray(data["timestamp_us"], dtype=np.int64) if n else np.zeros(0, np.int64)
    out = {}
    for ev in data.events:
        if not ev.text.startswith(EVENT_PRELOAD):
            continue
        rest = ev.text[len(EVENT_PRELOAD):].strip()
        try:
            vals = json.loads(rest[:rest.index("]") + 1])
            f = np.array(vals, dtype=float).reshape(3)
        except (ValueError, TypeError):
            continue
        k = int(np.searchsorted(ts, ev.timestamp_us, side="right"))
        if k < n and np.all(np.isfinite(f)):
            out[k] = f
    return out


def run_schedule(data: FlightData) -> tuple[np.ndarray, np.ndarray, str]:
    """(reset before record i, adapt at record i, how adapt was found) for a replay.

    Events "controller reset", "adaptation on", "adaptation off" (logged when the change is
    made, stamped with the last record's time) take effect from the next record. Without
    adaptation events, adaptation is taken to be on while the OFFBOARD flag is set (how the
    app runs an 'action' takeoff: adaptation starts when offboard engages), or always.
    """
    n = len(data)
    ts = np.asarray(data["timestamp_us"], dtype=np.int64) if n else np.zeros(0, np.int64)
    reset = np.zeros(n, dtype=bool)
    adapt = np.ones(n, dtype=bool)
    switches = []
    for ev in data.events:
        k = int(np.searchsorted(ts, ev.timestamp_us, side="right"))  # first record after it
        if k >= n:
            continue
        text = ev.text.lower()
        if text.startswith(EVENT_RESET):
            reset[k] = True
        elif text.startswith(EVENT_ADAPT_ON):
            switches.append((k, True))
        elif text.startswith(EVENT_ADAPT_OFF):
            switches.append((k, False))
    if switches:
        switches.sort(key=lambda s: s[0])
        adapt[:] = not switches[0][1]  # before the first switch: the opposite
        for k, on in switches:
            adapt[k:] = on
        how = "adaptation events"
    else:
        off = (np.asarray(data["flags"], dtype=np.int64) & int(Flag.OFFBOARD)) != 0
        if off.any():
            adapt = off
            how = "OFFBOARD flag (no adaptation events)"
        else:
            how = "always on (no adaptation events, no OFFBOARD flag)"
    return reset, adapt, how


def replay(data: FlightData, setup: ReplaySetup, *, dt_source: str = "t_s") -> ReplayResult:
    """Run ``setup.config`` over the log tick by tick (position loop and attitude
    extraction: ``attitude_loop=False``, as the flying app runs it) and compare."""
    inp = recorded_inputs(data, dt_source=dt_source, nominal_period_s=setup.nominal_period_s)
    n = inp.t_s.size
    ctl = UamController(setup.config, setup.params, attitude_loop=False)
    q_new = np.full((n, 4), np.nan)
    thrust_new = np.full(n, np.nan)
    stepped = controller_ran(data)
    reset, adapt, adapt_how = run_schedule(data)
    preload = preload_schedule(data)
    replay_invalid = 0
    for i in range(n):
        if reset[i]:
            ctl.reset()
        if i in preload:
            ctl.preload_disturbance(preload[i])
        if not stepped[i]:
            continue
        st = VehicleState(t_s=inp.t_s[i], pos_m=inp.pos_m[i], vel_m_s=inp.vel_m_s[i],
                          euler_rad=inp.euler_rad[i], omega_b_rad_s=inp.omega_b_rad_s[i],
                          arm_rad=inp.arm_rad[i], arm_rate_rad_s=inp.arm_rate_rad_s[i])
        ref = Reference(pos_m=inp.ref_pos_m[i], vel_m_s=inp.ref_vel_m_s[i],
                        acc_m_s2=inp.ref_acc_m_s2[i], yaw_rad=float(inp.ref_yaw_rad[i]),
                        yaw_rate_rad_s=float(inp.ref_yaw_rate_rad_s[i]),
                        arm_rad=inp.ref_arm_rad[i], arm_rate_rad_s=inp.ref_arm_rate_rad_s[i],
                        arm_acc_rad_s2=inp.ref_arm_acc_rad_s2[i])
        out = ctl.step(float(inp.t_s[i]), st, ref, float(inp.dt_s[i]), adapt=bool(adapt[i]))
        if not out.valid:
            replay_invalid += 1
            continue
        _, q_new[i] = attitude_setpoint_ned(ctl, out, setup.attitude_lead_s,
                                            setup.config.max_tilt_deg)  # the flight's path
        thrust_new[i] = out.thrust_n
    q_rec = np.asarray(data["q_d_ned"], dtype=float) if n else np.zeros((0, 4))
    thrust_rec = np.asarray(data["thrust_n"], dtype=float) if n else np.zeros(0)
    norm_rec = np.asarray(data["thrust_norm"], dtype=float) if n else np.zeros(0)
    sent = np.asarray(data["ctrl_valid"]) == 1
    compared = (stepped & sent & np.all(np.isfinite(q_new), axis=1)
                & np.all(np.isfinite(q_rec), axis=1) & np.isfinite(thrust_rec))
    angle = np.full(n, np.nan)
    eul_rec = np.full((n, 3), np.nan)
    eul_new = np.full((n, 3), np.nan)
    for i in np.flatnonzero(compared):
        angle[i] = quat_angle_deg(q_rec[i], q_new[i])
        eul_rec[i] = quat_to_euler_zyx(quat_ned_to_zup(q_rec[i]))
        eul_new[i] = quat_to_euler_zyx(quat_ned_to_zup(q_new[i]))
    eul_rec, eul_new = np.degrees(eul_rec), np.degrees(eul_new)
    d_eul = _wrap_deg(eul_new - eul_rec)
    if setup.thrust is not None:
        lo, hi = setup.thrust_norm_limits  # the app clips what it sends to these
        norm_new = np.array([thrust_setpoint_norm(setup.thrust, v, lo, hi) if v == v
                             else math.nan for v in thrust_new])
    else:
        norm_new = np.full(n, np.nan)
    d_thrust = np.where(compared, thrust_new - thrust_rec, np.nan)
    d_norm = np.where(compared, norm_new - norm_rec, np.nan)
    t = inp.t_s
    s_ang = _stats(np.where(compared, angle, np.nan), t)
    s_thr = _stats(d_thrust, t)
    s_nrm = _stats(d_norm, t)
    within = (int(compared.sum()) > 0 and s_ang["max"] <= TOLERANCE["angle_max_deg"]
              and s_thr["max"] <= TOLERANCE["thrust_max_n"]
              and not (s_nrm["max"] > TOLERANCE["thrust_norm_max"]))
    summary = {
        "log": str(data.path), "format": data.format, "log_complete": bool(data.complete),
        "controller": setup.config.name, "variant": setup.config.variant,
        "sources": setup.sources, "dt_source": dt_source, "adaptation": adapt_how,
        "resets": int(reset.sum()), "preloads": len(preload),
        "records": n, "ticks_stepped": int(stepped.sum()), "ticks_compared": int(compared.sum()),
        "replay_invalid_ticks": replay_invalid,
        "attitude_angle_deg": s_ang,
        "euler_deg": {a: _stats(np.where(compared, d_eul[:, j], np.nan), t)
                      for j, a in enumerate(("roll", "pitch", "yaw"))},
        "thrust_n": s_thr, "thrust_norm": s_nrm,
        "tolerance": dict(TOLERANCE), "within_tolerance": bool(within),
    }
    return ReplayResult(t_s=t, compared=compared, angle_deg=angle, d_euler_deg=d_eul,
                        euler_d_rec_deg=eul_rec, euler_d_new_deg=eul_new,
                        thrust_rec_n=thrust_rec, thrust_new_n=thrust_new,
                        thrust_norm_rec=norm_rec, thrust_norm_new=norm_new,
                        summary=summary, setup=setup)


# ---------------------------------------------------------------------------- outputs
def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    return o


def summary_text(res: ReplayResult) -> str:
    """The replay's verdict and figures as short markdown."""
    s = res.summary
    a, tn, tr = s["attitude_angle_deg"], s["thrust_n"], s["thrust_norm"]
    tol = s["tolerance"]
    verdict = ("REPRODUCES the recorded commands (within tolerance)" if s["within_tolerance"]
               else "DIFFERS from the recorded commands (beyond tolerance)")

    def f(v, fmt="{:.3g}"):
        return "-" if v is None or not math.isfinite(v) else fmt.format(v)

    lines = [
        f"# Replay: {s['controller']} ({s['variant']}) on {Path(s['log']).name}", "",
        f"**{verdict}.**", "",
        f"Log: `{s['log']}` ({s['format']}, {'complete' if s['log_complete'] else 'TRUNCATED'}), "
        f"{s['records']} records, the law ran on {s['ticks_stepped']}, "
        f"{s['ticks_compared']} compared (sent commands; {s['replay_invalid_ticks']} invalid "
        f"in the replay).", "",
        f"- controller: {s['sources']['controller']}",
        f"- vehicle: {s['sources']['vehicle']}",
        f"- thrust model: {s['sources']['thrust_model']}",
        f"- time step: {s['dt_source']}; adaptation: {s['adaptation']}; resets: "
        f"{s['resets']}", "",
        "| command difference (replayed - recorded) | RMS | p99 | max | at t (s) | tolerance (max) |",
        "|---|---|---|---|---|---|",
        f"| attitude setpoint angle (deg) | {f(a['rms'])} | {f(a['p99'])} | {f(a['max'])} | "
        f"{f(a['t_of_max_s'], '{:.2f}')} | {tol['angle_max_deg']} |",
        f"| thrust (N) | {f(tn['rms'])} | {f(tn['p99'])} | {f(tn['max'])} | "
        f"{f(tn['t_of_max_s'], '{:.2f}')} | {tol['thrust_max_n']} |",
        f"| normalised thrust | {f(tr['rms'])} | {f(tr['p99'])} | {f(tr['max'])} | "
        f"{f(tr['t_of_max_s'], '{:.2f}')} | {tol['thrust_norm_max']} |",
    ]
    for ax, st in s["euler_deg"].items():
        lines.append(f"| {ax} setpoint (deg) | {f(st['rms'])} | {f(st['p99'])} | "
                     f"{f(st['max'])} | {f(st['t_of_max_s'], '{:.2f}')} | |")
    if s["sources"].get("log_lacks"):
        lines += ["", "The log does not record: " + ", ".join(s["sources"]["log_lacks"])
                  + " (see docs/report_replay.md)."]
    return "\n".join(lines) + "\n"


def write_replay(res: ReplayResult, out_dir: str | os.PathLike | None = None,
                 json_path: str | os.PathLike | None = None) -> dict[str, Path]:
    """``replay.md``, ``replay.csv`` (per tick) and two PNGs into ``out_dir``; the summary
    as JSON to ``json_path``. Returns {name: path}."""
    files: dict[str, Path] = {}
    if json_path is not None:
        jp = Path(json_path)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps(_jsonable(res.summary), indent=1) + "\n", encoding="utf-8")
        files["json"] = jp
    if out_dir is None:
        return files
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "replay.md"
    md.write_text(summary_text(res) + "\n![attitude](replay_attitude.png)\n\n"
                  "![thrust](replay_thrust.png)\n", encoding="utf-8")
    files["markdown"] = md
    cp = out / "replay.csv"
    with open(cp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "compared", "angle_deg", "d_roll_deg", "d_pitch_deg", "d_yaw_deg",
                    "thrust_rec_n", "thrust_new_n", "thrust_norm_rec", "thrust_norm_new"])
        for i in range(res.t_s.size):
            w.writerow([repr(float(res.t_s[i])), int(res.compared[i]),
                        *(repr(float(v)) for v in (res.angle_deg[i], *res.d_euler_deg[i],
                                                   res.thrust_rec_n[i], res.thrust_new_n[i],
                                                   res.thrust_norm_rec[i],
                                                   res.thrust_norm_new[i]))])
    files["csv"] = cp
    files.update(_figures(res, out))
    return files


def _figures(res: ReplayResult, out: Path) -> dict[str, Path]:

    plt = pyplot()
    t = res.t_s
    name = f"{res.summary['controller']} ({res.summary['variant']})"
    fig, axs = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for j, a in enumerate(("roll", "pitch", "yaw")):
        axs[j].plot(t, res.euler_d_rec_deg[:, j], color="k", lw=1.0, label="recorded")
        axs[j].plot(t, res.euler_d_new_deg[:, j], color="tab:red", lw=0.8, ls="--",
                    label=f"replayed {name}")
        axs[j].set_ylabel(f"{a}_d (deg)")
        axs[j].grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[3].semilogy(t, np.maximum(res.angle_deg, 1e-9), color="tab:purple", lw=0.8)
    axs[3].axhline(TOLERANCE["angle_max_deg"], color="k", ls=":", lw=0.8, label="tolerance")
    axs[3].set_ylabel("angle between (deg)")
    axs[3].legend(fontsize=8, loc="upper right")
    axs[3].grid(alpha=0.3)
    axs[3].set_xlabel("t (s)")
    fig.suptitle("Replay: attitude setpoint, recorded vs replayed (z-up ZYX)")
    p1 = save_figure(fig, out / "replay_attitude.png", plt)
    fig, axs = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    axs[0].plot(t, res.thrust_rec_n, color="k", lw=1.0, label="recorded")
    axs[0].plot(t, res.thrust_new_n, color="tab:red", lw=0.8, ls="--", label=f"replayed {name}")
    axs[0].set_ylabel("thrust (N)")
    axs[0].legend(fontsize=8, loc="upper right")
    axs[1].plot(t, res.thrust_new_n - res.thrust_rec_n, color="tab:purple", lw=0.8)
    axs[1].set_ylabel("replayed - recorded (N)")
    axs[1].set_xlabel("t (s)")
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.suptitle("Replay: collective thrust")
    p2 = save_figure(fig, out / "replay_thrust.png", plt)
    return {"attitude": p1, "thrust": p2}


def replay_log(path: str | os.PathLike, name: str, **kw) -> ReplayResult:
    """Convenience: read ``path`` and replay it with law ``name`` (``setup_from_log``
    keywords, plus ``dt_source``)."""
    dt_source = kw.pop("dt_source", "t_s")
    data = read_flight_log(path)
    return replay(data, setup_from_log(data, name, **kw), dt_source=dt_source)
