"""Offline replay: re-run a controller on a recorded flight's states and references and
compare its commands with the ones the flight sent - a regression tool for tuning.

For every record whose controller output was valid (``ctrl_valid`` = 1) the recorded NED/FRD
state and reference are converted to the controller's z-up ``VehicleState`` / ``Reference``
(with :mod:`uam_offboard.frames` only) and passed to ``UamController.step`` with the recorded
time step; the new attitude setpoint (quaternion) and thrust are compared with the recorded
``q_d_ned``, ``thrust_n`` and ``thrust_norm``. Records the flight skipped (invalid output:
the controller froze, see control/controller.py) are skipped here too, so the controller's
internal state (RBF weights, command filter, integrators) evolves as in the flight.

What the log does not hold is reconstructed: the reference's arm joint rates and
accelerations (and yaw rate) are differentiated from ``ref_arm_rad`` (``ref_yaw_ned_rad``) by
central differences (three-point stencils), exact for a fixed arm and O(dt^2) for a smooth
arm trajectory.
The tolerance this gives and its test: docs/report_replay.md.
"""

from __future__ import annotations

import csv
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
from uam_offboard.frames import (
    euler_ned_to_zup,
    frd_to_flu,
    ned_to_zup,
    quat_ned_to_zup,
    quat_zup_to_ned,
)
from uam_offboard.model.params import UamParams, load_vehicle_file
from uam_offboard.records.reader import FlightData, read_flight_log
from uam_offboard.rotations import quat_conj, quat_mul, quat_to_euler_zyx

__all__ = ["ReplaySetup", "ReplayResult", "setup_from_log", "replay", "log_vehicle",
           "thrust_model_from_log", "recorded_inputs", "write_replay", "TOLERANCE",
           "quat_angle_deg"]

# Same controller and gains as the flight: the replayed commands match the recorded ones
# within these bounds when the reference's arm rates are continuous (tested in
# tests/unit/test_records_replay.py on a 100 Hz flight with a swinging arm, CSV and ULog:
# measured max 4e-4 deg, 9e-5 N, 1.3e-6 normalised, about 25x below the bounds). The residual
# is the O(dt^2) differentiation of the reference's arm angles (and float32 in a ULog).
TOLERANCE = {
    "angle_max_deg": 0.01,       # attitude setpoint: largest rotation angle between them
    "thrust_max_n": 0.005,       # collective thrust [N]
    "thrust_norm_max": 1e-4,     # normalised thrust (0..1)
}

# Where a flight's settings are looked up in its log (``S.meta.json`` "meta" / "params").
META_KEYS = {
    "controller": "meta['controller']: the law's name, or {name, variant, gains}",
    "controller_gains": "meta['controller_gains']: the gains mapping as in the mission",
    "controller_variant": "meta['controller_variant']: full | underactuated",
    "vehicle_params": "meta['vehicle_params']: UamParams fields (body_mass_kg, ...)",
    "vehicle_file": "meta['vehicle_file']: path of the vehicle YAML",
    "mission_file": "meta['mission_file']: path of the mission YAML (its controller gains)",
    "MPC_THR_HOVER": "params['MPC_THR_HOVER']: hover thrust used by the thrust model",
    "THR_MDL_FAC": "params['THR_MDL_FAC']: PX4 thrust curve factor",
}


# ---------------------------------------------------------------------------- the log's setup
def log_vehicle(data: FlightData, vehicle_file: str | os.PathLike | None = None
                ) -> tuple[UamParams, str]:
    """Vehicle parameters of a flight: ``vehicle_file`` if given, else the log's
    ``vehicle_params`` or ``vehicle_file`` meta, else the paper's Table 1 (said so)."""
    if vehicle_file is not None:
        return load_vehicle_file(vehicle_file)[0], f"file {vehicle_file}"
    vp = data.meta.get("vehicle_params")
    if isinstance(vp, Mapping):
        from uam_offboard.config import from_mapping

        return (from_mapping(UamParams, dict(vp), file=f"{data.path} meta",
                             prefix="vehicle_params"), "log meta vehicle_params")
    vf = data.meta.get("vehicle_file")
    if isinstance(vf, str) and Path(vf).is_file():
        return load_vehicle_file(vf)[0], f"log meta vehicle_file {vf}"
    return UamParams.paper(), "assumed: paper Table 1 (the log names no vehicle)"


def _load_gains_file(path: str | os.PathLike) -> tuple[dict, str, dict, str | None]:
    """(gains mapping, key prefix, line map, the file's controller name) of a mission file
    (``controller: {name, gains}``) or a gains file (``gains: {...}``)."""
    from uam_offboard.config import load_yaml

    data, lines = load_yaml(path)
    if isinstance(data, Mapping) and isinstance(data.get("controller"), Mapping):
        c = data["controller"]
        gains = c.get("gains") or {}
        if not isinstance(gains, Mapping):
            raise ConfigError(str(path), "controller.gains", "expected a mapping", gains,
                              lines.get("controller.gains"))
        return dict(gains), "controller.gains", lines, c.get("name")
    if isinstance(data, Mapping) and "gains" in data:
        gains = data["gains"] or {}
        if not isinstance(gains, Mapping) or set(data) != {"gains"}:
            raise ConfigError(str(path), None, "expected a mission file (with controller: "
                              "{name, gains}) or a gains file holding only 'gains:'",
                              has_got=False)
        return dict(gains), "gains", lines, None
    raise ConfigError(str(path), None, "expected a mission file (controller: {name, gains}) "
                      "or a gains file (gains: {...})", has_got=False)


def _flight_controller(data: FlightData) -> tuple[str | None, str | None, Mapping | None]:
    """(name, variant, gains) the log says the flight used (None where it says nothing)."""
    c = data.meta.get("controller")
    name = variant = gains = None
    if isinstance(c, str):
        name = c
    elif isinstance(c, Mapping):
        name, variant, gains = c.get("name"), c.get("variant"), c.get("gains")
    g = data.meta.get("controller_gains")
    if isinstance(g, Mapping):
        gains = g
    v = data.meta.get("controller_variant")
    if isinstance(v, str):
        variant = v
    return name, variant, gains


def controller_from_log(data: FlightData, name: str, *, gains_file=None,
                        variant: str | None = None) -> tuple[ControllerConfig, str]:
    """The controller ``name`` with the gains of ``gains_file`` (mission or gains YAML), else
    those the log records, else the defaults. Returns (config, where the gains came from)."""
    flight_name, flight_variant, flight_gains = _flight_controller(data)
    variant = variant or flight_variant or "underactuated"
    if variant not in VARIANTS:
        raise ConfigError(str(data.path), "controller_variant", f"expected one of "
                          f"{list(VARIANTS)}", variant)
    if gains_file is not None:
        gains, prefix, lines, _ = _load_gains_file(gains_file)
        cfg = gains_from_mapping(name, gains, file=str(gains_file), prefix=prefix,
                                 lines=lines, variant=variant)
        return cfg, f"{name} {variant}, gains of {gains_file}"
    if flight_gains is not None:
        cfg = gains_from_mapping(name, dict(flight_gains), file=f"{data.path} meta",
                                 variant=variant)
        return cfg, f"{name} {variant}, gains recorded in the log"
    mf = data.meta.get("mission_file")
    if isinstance(mf, str) and Path(mf).is_file():
        gains, prefix, lines, _ = _load_gains_file(mf)
        cfg = gains_from_mapping(name, gains, file=mf, prefix=prefix, lines=lines,
                                 variant=variant)
        return cfg, f"{name} {variant}, gains of the log's mission file {mf}"
    return (gains_from_mapping(name, None, variant=variant),
            f"{name} {variant}, default gains (the log records none)")


def thrust_model_from_log(data: FlightData, params: UamParams, *, hover: float | None = None,
                          thr_mdl_fac: float | None = None) -> tuple[ThrustModel | None, str]:
    """PX4's thrust model of the flight: the flags, else the log's MPC_THR_HOVER and
    THR_MDL_FAC, else fitted to the log's own (thrust_n, thrust_norm) pairs."""
    mass_kg, g = params.total_mass_kg, params.gravity_m_s2
    p = data.params
    h = hover if hover is not None else p.get("MPC_THR_HOVER")
    f = thr_mdl_fac if thr_mdl_fac is not None else p.get("THR_MDL_FAC")
    if h is not None:
        src = "flags" if hover is not None else "log params MPC_THR_HOVER"
        return (ThrustModel(hover_thrust_norm=float(h), thr_mdl_fac=float(f or 0.0),
                            mass_kg=mass_kg, gravity_m_s2=g),
                f"{src}, THR_MDL_FAC {'given' if f is not None else 'assumed 0'}")
    # thrust_n = T_max (f u^2 + (1 - f) u) = a u^2 + b u: linear least squares in (a, b)
    u = data["thrust_norm"] if len(data) else np.zeros(0)
    T = data["thrust_n"] if len(data) else np.zeros(0)
    ok = np.isfinite(u) & np.isfinite(T) & (u > 1e-3) & (u < 1.0 - 1e-3)
    if ok.sum() >= 3 and np.ptp(u[ok]) > 1e-6:
        A = np.column_stack([u[ok] ** 2, u[ok]])
        (a, b), *_ = np.linalg.lstsq(A, T[ok], rcond=None)
        t_max = a + b
        fac = float(thr_mdl_fac) if thr_mdl_fac is not None else a / t_max
        if -1e-6 < fac < 0.0:  # a linear curve fitted with rounding noise
            fac = 0.0
        if t_max > 0 and 0.0 <= fac <= 1.0:
            r = mass_kg * g / t_max  # rel(hover) = m g / T_max; solve f u^2 + (1-f) u = r
            hov = r if fac < 1e-9 else ((-(1 - fac) + math.sqrt((1 - fac) ** 2 + 4 * fac * r))
                                        / (2 * fac))
            if 0.05 <= hov <= 0.95:
                return (ThrustModel(hover_thrust_norm=hov, thr_mdl_fac=fac, mass_kg=mass_kg,
                                    gravity_m_s2=g),
                        f"fitted to the log's thrust_n/thrust_norm (hover {hov:.4f}, "
                        f"THR_MDL_FAC {fac:.3f}); the log has no MPC_THR_HOVER")
    return None, "none: the log has no MPC_THR_HOVER and no usable thrust pairs"


@dataclass
class ReplaySetup:
    """Everything a replay needs, with where each piece came from."""

    config: ControllerConfig
    params: UamParams
    thrust: ThrustModel | None
    sources: dict = field(default_factory=dict)


def setup_from_log(data: FlightData, name: str, *, gains_file=None, variant=None,
                   vehicle_file=None, hover=None, thr_mdl_fac=None) -> ReplaySetup:
    """Controller, vehicle and thrust model for replaying ``data`` with law ``name``."""
    cfg, csrc = controller_from_log(data, name, gains_file=gains_file, variant=variant)
    params, vsrc = log_vehicle(data, vehicle_file)
    thrust, tsrc = thrust_model_from_log(data, params, hover=hover,
                                         thr_mdl_fac=thr_mdl_fac)
    missing = [k for k in ("controller", "controller_gains", "vehicle_params")
               if k not in data.meta]
    missing += [k for k in ("MPC_THR_HOVER", "THR_MDL_FAC") if k not in data.params]
    return ReplaySetup(cfg, params, thrust, {"controller": csrc, "vehicle": vsrc,
                                             "thrust_model": tsrc,
                                             "log_lacks": missing})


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


def _euler_from_quats(q_ned: np.ndarray, fallback_euler_ned: np.ndarray) -> np.ndarray:
    out = np.full((q_ned.shape[0], 3), np.nan)
    for i, q in enumerate(q_ned):
        if np.all(np.isfinite(q)) and np.dot(q, q) > 0.0:
            out[i] = quat_to_euler_zyx(quat_ned_to_zup(q))
        elif np.all(np.isfinite(fallback_euler_ned[i])):
            out[i] = euler_ned_to_zup(*fallback_euler_ned[i])
    return out


def recorded_inputs(data: FlightData, *, dt_source: str = "t_s") -> RecordedInputs:
    """States and references of the log in the controller's frames.

    ``dt_source``: ``t_s`` - the mission time since the previous record whose controller
    output was valid (the interval the controller's integrators and RBF weights span; the
    first such record uses its ``period_ms``, else the median step), or ``period`` - the
    ``period_ms`` column as it is.
    """
    t = np.asarray(data.t_s, dtype=float)
    n = t.size
    if dt_source == "t_s":
        dt = np.full(n, np.nan)
        stepped = np.flatnonzero(np.asarray(data["ctrl_valid"]) == 1)
        if stepped.size:
            dt[stepped[1:]] = np.diff(t[stepped])
            p0 = float(data["period_ms"][stepped[0]]) * 1e-3
            med = float(np.median(np.diff(t))) if n > 1 else math.nan
            dt[stepped[0]] = p0 if math.isfinite(p0) and p0 > 0 else med
    elif dt_source == "period":
        dt = np.asarray(data["period_ms"], dtype=float) * 1e-3
    else:
        raise ValueError(f"dt_source {dt_source!r}: expected 't_s' or 'period'")
    ref_yaw = -np.asarray(data["ref_yaw_ned_rad"], dtype=float)  # yaw_zup = -yaw_ned
    yaw_unwrapped = ref_yaw.copy()
    fin = np.isfinite(ref_yaw)
    yaw_unwrapped[fin] = np.unwrap(ref_yaw[fin])
    ref_arm = np.asarray(data["ref_arm_rad"], dtype=float)
    arm_rate = np.column_stack([_derivative(t, ref_arm[:, j]) for j in range(2)])
    arm_acc = np.column_stack([_second_derivative(t, ref_arm[:, j]) for j in range(2)])
    return RecordedInputs(
        t_s=t, dt_s=dt,
        pos_m=ned_to_zup(data["pos_ned_m"]), vel_m_s=ned_to_zup(data["vel_ned_m_s"]),
        euler_rad=_euler_from_quats(data["q_ned"], data["euler_ned_rad"]),
        omega_b_rad_s=frd_to_flu(data["omega_frd_rad_s"]),
        arm_rad=np.asarray(data["arm_rad"], dtype=float),
        arm_rate_rad_s=np.asarray(data["arm_rate_rad_s"], dtype=float),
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


def replay(data: FlightData, setup: ReplaySetup, *, dt_source: str = "t_s") -> ReplayResult:
    """Run ``setup.config`` over the log tick by tick (position loop and attitude
    extraction: ``attitude_loop=False``, as the flying app runs it) and compare."""
    inp = recorded_inputs(data, dt_source=dt_source)
    n = inp.t_s.size
    ctl = UamController(setup.config, setup.params, attitude_loop=False)
    q_new = np.full((n, 4), np.nan)
    thrust_new = np.full(n, np.nan)
    stepped = np.asarray(data["ctrl_valid"]) == 1
    replay_invalid = 0
    for i in np.flatnonzero(stepped):
        st = VehicleState(t_s=inp.t_s[i], pos_m=inp.pos_m[i], vel_m_s=inp.vel_m_s[i],
                          euler_rad=inp.euler_rad[i], omega_b_rad_s=inp.omega_b_rad_s[i],
                          arm_rad=inp.arm_rad[i], arm_rate_rad_s=inp.arm_rate_rad_s[i])
        ref = Reference(pos_m=inp.ref_pos_m[i], vel_m_s=inp.ref_vel_m_s[i],
                        acc_m_s2=inp.ref_acc_m_s2[i], yaw_rad=float(inp.ref_yaw_rad[i]),
                        yaw_rate_rad_s=float(inp.ref_yaw_rate_rad_s[i]),
                        arm_rad=inp.ref_arm_rad[i], arm_rate_rad_s=inp.ref_arm_rate_rad_s[i],
                        arm_acc_rad_s2=inp.ref_arm_acc_rad_s2[i])
        out = ctl.step(float(inp.t_s[i]), st, ref, float(inp.dt_s[i]))
        if not out.valid:
            replay_invalid += 1
            continue
        q_new[i] = quat_zup_to_ned(out.quat_d)
        thrust_new[i] = out.thrust_n
    q_rec = np.asarray(data["q_d_ned"], dtype=float) if n else np.zeros((0, 4))
    thrust_rec = np.asarray(data["thrust_n"], dtype=float) if n else np.zeros(0)
    norm_rec = np.asarray(data["thrust_norm"], dtype=float) if n else np.zeros(0)
    compared = (stepped & np.all(np.isfinite(q_new), axis=1) & np.all(np.isfinite(q_rec), axis=1)
                & np.isfinite(thrust_rec))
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
        norm_new = np.array([setup.thrust.thrust_norm(v) for v in thrust_new])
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
        "sources": setup.sources, "dt_source": dt_source,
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
        f"{s['records']} records, {s['ticks_stepped']} with a valid recorded command, "
        f"{s['ticks_compared']} compared ({s['replay_invalid_ticks']} invalid in the replay).", "",
        f"- controller: {s['sources']['controller']}",
        f"- vehicle: {s['sources']['vehicle']}",
        f"- thrust model: {s['sources']['thrust_model']}",
        f"- time step: {s['dt_source']}", "",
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
    from uam_offboard.records.report import _plt, _save

    plt = _plt()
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
    p1 = _save(fig, out / "replay_attitude.png", plt)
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
    p2 = _save(fig, out / "replay_thrust.png", plt)
    return {"attitude": p1, "thrust": p2}


def replay_log(path: str | os.PathLike, name: str, **kw) -> ReplayResult:
    """Convenience: read ``path`` and replay it with law ``name`` (``setup_from_log``
    keywords, plus ``dt_source``)."""
    dt_source = kw.pop("dt_source", "t_s")
    data = read_flight_log(path)
    return replay(data, setup_from_log(data, name, **kw), dt_source=dt_source)
