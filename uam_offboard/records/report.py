"""Post-flight report of one flight log: PNG plots, a markdown (and HTML) summary, metrics.

``write_report(log, out_dir)`` reads a log (CSV or ULog, complete or cut by a crash) with
:func:`~uam_offboard.records.reader.read_flight_log`, computes :func:`flight_metrics` and
writes ``report.md``, ``report.html``, ``metrics.json`` and one PNG per topic into
``out_dir``. Definitions of every metric: docs/report_replay.md (and the docstrings below).

Frames: every plot and every per-axis metric is in the paper's z-up frames (world NWU:
x north, y west, z up, as in the mission files; roll, pitch, yaw of body FLU), converted
from the log's NED/FRD with :mod:`uam_offboard.frames` only. The controller internals and
the simulator's truth are logged z-up already.
"""

from __future__ import annotations

import html
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uam_offboard.flight.vocabulary import Flag, Phase
from uam_offboard.frames import ned_to_zup, quat_ned_to_zup
from uam_offboard.records.log_facts import controller_ran, log_vehicle, pyplot, save_figure
from uam_offboard.records.reader import FlightData, read_flight_log
from uam_offboard.rotations import quat_to_euler_zyx

__all__ = ["write_report", "flight_metrics", "FlightReport", "tracking_mask", "log_status",
           "truth_on_records", "euler_zup_rad", "controller_ran", "convergence", "AXES"]

AXES = ("x", "y", "z")             # z-up world: x north, y west, z up
ATT = ("roll", "pitch", "yaw")
SETTLE_FRACTION = 0.05             # convergence band: 5 % of the peak deviation ...
BAND_FLOOR_M = 1e-3                # ... at least 1 mm ...
TAIL_FRACTION = 0.2                # ... or the p5-p95 spread of the last 20 % (steady state)
QUIET_FLAGS = (Flag.ARMED, Flag.OFFBOARD)  # states, not failsafes


# ---------------------------------------------------------------------------- helpers
def _nan_stats(x: np.ndarray) -> dict:
    """mean |x|, max |x|, RMS of the finite samples (NaN when there are none)."""
    a = np.abs(x[np.isfinite(x)])
    if a.size == 0:
        return {"mean_abs": math.nan, "max_abs": math.nan, "rms": math.nan}
    return {"mean_abs": float(a.mean()), "max_abs": float(a.max()),
            "rms": float(np.sqrt(np.mean(a * a)))}


def _pct(x: np.ndarray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else math.nan


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    return o


def euler_zup_rad(q_ned: np.ndarray) -> np.ndarray:
    """(N, 4) attitude quaternions NED <- FRD -> (N, 3) z-up roll, pitch, yaw (ZYX) [rad];
    NaN rows stay NaN."""
    out = np.full((q_ned.shape[0], 3), np.nan)
    for i, q in enumerate(q_ned):
        if np.all(np.isfinite(q)) and np.dot(q, q) > 0.0:
            out[i] = quat_to_euler_zyx(quat_ned_to_zup(q))
    return out


def log_status(data: FlightData) -> dict:
    """Whether the log is whole, and if not, why: ``{"complete", "closed", "text"}``."""
    closed = bool(data.info.get("closed") if data.format == "csv"
                  else data.info.get("uam_log_closed"))
    t_end = float(data.t_s[-1]) if len(data) else math.nan
    if data.complete:
        text = "complete (closed normally)"
    elif not closed:
        text = ("TRUNCATED: the log was never closed (the app was killed, crashed or lost "
                f"power); it reads up to its last complete record, t = {t_end:.3f} s")
    else:
        text = ("TRUNCATED: closed, but the file is cut or damaged; it reads up to its last "
                f"complete record, t = {t_end:.3f} s")
    return {"complete": bool(data.complete), "closed": closed, "text": text}


def tracking_mask(data: FlightData) -> tuple[np.ndarray, str]:
    """Rows over which the tracking metrics are computed, and a sentence saying which.

    The ``phase`` column's TRACKING rows (the mission proper); a log without any falls back
    to every row with a finite reference and state.
    """
    n = len(data)
    if n == 0:
        return np.zeros(0, dtype=bool), "no records"
    ok = (np.all(np.isfinite(data["ref_pos_ned_m"]), axis=1)
          & np.all(np.isfinite(data["pos_ned_m"]), axis=1))
    track = (data["phase"] == int(Phase.TRACKING)) & ok
    if track.any():
        t = data.t_s[track]
        return track, (f"phase TRACKING: t = {t[0]:.2f} .. {t[-1]:.2f} s, "
                       f"{int(track.sum())} ticks")
    return ok, "no TRACKING phase in the log: every tick with a reference"


def _live(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """x where mask, NaN elsewhere (for plots: no stale setpoint outside the flown phases)."""
    out = np.array(x, dtype=float, copy=True)
    out[~mask] = np.nan
    return out


def _runs(values: np.ndarray) -> list[tuple[int, int, int]]:
    """(value, first index, last index) of each run of equal values."""
    if values.size == 0:
        return []
    cut = np.flatnonzero(np.diff(values) != 0) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut - 1, [values.size - 1]])
    return [(int(values[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def _vehicle(data: FlightData):
    """(UamParams, where they came from): the log's vehicle, read as replay reads it."""
    return log_vehicle(data)


# ---------------------------------------------------------------------------- truth
def truth_on_records(data: FlightData) -> dict[str, np.ndarray] | None:
    """The simulator's truth rows interpolated (linearly) at the records' times.

    Aligned on ``timestamp_us`` (the one monotonic clock of the log) when the truth's
    timestamps overlap the records', else on the mission time ``t_s``. Values outside the
    truth's time span are NaN. Returns None when the log holds no truth.
    """
    tr = data.truth
    if len(tr) < 2 or len(data) == 0:
        return None
    ts_r = data["timestamp_us"].astype(float)
    ts_t = tr["timestamp_us"].astype(float)
    overlap = (np.all(np.isfinite(ts_t)) and np.all(np.diff(ts_t) > 0)
               and ts_t[0] <= ts_r[-1] and ts_t[-1] >= ts_r[0])
    if overlap:
        x, xp = ts_r, ts_t
    else:
        x, xp = data.t_s, tr["t_s"]
        if not np.all(np.diff(xp) > 0):
            return None
    out = {}
    for key in ("dist_p_zup_n", "dist_phi_zup_nm", "arm_p_zup_n", "arm_phi_zup_nm"):
        v = tr[key]
        out[key] = np.column_stack([np.interp(x, xp, v[:, j], left=np.nan, right=np.nan)
                                    for j in range(v.shape[1])])
    out["aligned_on"] = np.array(["timestamp_us" if overlap else "t_s"])
    return out


def _attitude_inertia(data: FlightData, params) -> np.ndarray:
    """M22(q) (N, 3, 3): the attitude block of M (Eq. 11) at every record, for mapping the
    attitude RBF estimate (an angular acceleration) to a generalised torque (Eq. 38)."""
    from uam_offboard.model.dynamics import UamModel

    model = UamModel(params)
    pos = ned_to_zup(data["pos_ned_m"])
    eul = euler_zup_rad(data["q_ned"])
    arm = data["arm_rad"]
    out = np.full((len(data), 3, 3), np.nan)
    for i in range(len(data)):
        q = np.concatenate([pos[i], eul[i], arm[i]])
        if np.all(np.isfinite(q)):
            out[i] = model.mass_gravity(q)[0][3:6, 3:6]
    return out


# ---------------------------------------------------------------------------- metrics
def convergence(t: np.ndarray, e: np.ndarray) -> dict:
    """Convergence of one error signal over the tracking window (t ascending).

    Steady state e_ss = median of the last 20 % of the window; band = max(5 % of the peak
    |e - e_ss|, 1 mm, p95 - p5 of that tail); convergence time = time from the window's start
    to the first sample after which |e - e_ss| stays within the band (0 when it always is).
    """
    ok = np.isfinite(e)
    t, e = t[ok], e[ok]
    if e.size < 5:
        return {"time_s": math.nan, "steady_m": math.nan, "band_m": math.nan}
    tail = e[int(e.size * (1.0 - TAIL_FRACTION)):]
    e_ss = float(np.median(tail))
    dev = np.abs(e - e_ss)
    band = max(SETTLE_FRACTION * float(dev.max()), BAND_FLOOR_M,
               float(np.percentile(tail, 95) - np.percentile(tail, 5)))
    out = np.flatnonzero(dev > band)
    if out.size == 0:
        tc = 0.0
    elif out[-1] + 1 < e.size:
        tc = float(t[out[-1] + 1] - t[0])
    else:
        tc = float(t[-1] - t[0])
    return {"time_s": tc, "steady_m": e_ss, "band_m": band}


def _tracking_convergence(data: FlightData, mask: np.ndarray) -> float:
    """Largest per-axis convergence time of the position error over ``mask``."""
    e = ned_to_zup(data["ref_pos_ned_m"] - data["pos_ned_m"])[mask]
    tw = data.t_s[mask]
    c = [convergence(tw, e[:, j])["time_s"] for j in range(3)]
    return float(np.nanmax(c)) if np.any(np.isfinite(c)) else math.nan  # every axis settled


def flight_metrics(data: FlightData) -> dict:
    """Every figure of the summary, as a JSON-able dict (definitions: docs/report_replay.md)."""
    n = len(data)
    status = log_status(data)
    m: dict = {
        "log": {"path": str(data.path), "format": data.format, "records": n,
                "complete": status["complete"], "closed": status["closed"],
                "status": status["text"],
                "t_first_s": float(data.t_s[0]) if n else math.nan,
                "t_last_s": float(data.t_s[-1]) if n else math.nan,
                "meta": data.meta, "params": data.params},
    }
    if n == 0:
        m["tracking"] = {"window": "no records"}
        m["loop"] = {}
        m["phases"], m["flags"] = [], []
        m["events"] = [_event_dict(e) for e in data.events]
        return m
    t = data.t_s
    # ---------------------------------------------------------------- tracking error
    mask, window = tracking_mask(data)
    e = ned_to_zup(data["ref_pos_ned_m"] - data["pos_ned_m"])  # e = p_d - p (Eq. 16), z-up
    tr: dict = {"window": window, "ticks": int(mask.sum())}
    if mask.any():
        tw = t[mask]
        ew = e[mask]
        tr["t_start_s"], tr["t_end_s"] = float(tw[0]), float(tw[-1])
        per_axis = {}
        convs = []
        for j, a in enumerate(AXES):
            st = _nan_stats(ew[:, j])
            c = convergence(tw, ew[:, j])
            convs.append(c["time_s"])
            per_axis[a] = {"mean_abs_error_m": st["mean_abs"], "max_abs_error_m": st["max_abs"],
                           "rms_error_m": st["rms"], "convergence_time_s": c["time_s"],
                           "convergence_band_m": c["band_m"],
                           "steady_error_m": c["steady_m"]}
        for j, a in enumerate(AXES):
            tc = convs[j] if math.isfinite(convs[j]) else 0.0
            per_axis[a]["mean_abs_error_after_convergence_m"] = \
                _nan_stats(ew[tw >= tw[0] + tc, j])["mean_abs"]
        norm = np.linalg.norm(ew, axis=1)
        tr.update(per_axis=per_axis,
                  convergence_time_s=float(np.mean(convs)),  # mean over axes (as the study)
                  mean_error_norm_m=float(np.nanmean(norm)),
                  max_error_norm_m=float(np.nanmax(norm)))
    m["tracking"] = tr
    m["handover"] = _handover(data, e)
    # ---------------------------------------------------------------- loop timing
    m["loop"] = _loop_metrics(data)
    # ---------------------------------------------------------------- phases, flags, events
    # a phase lasts until the next one starts (the last one: until the last record)
    m["phases"] = [{"phase": Phase(v).name if v in Phase._value2member_map_ else str(v),
                    "t_start_s": float(t[i0]), "t_end_s": float(t[min(i1 + 1, n - 1)]),
                    "duration_s": float(t[min(i1 + 1, n - 1)] - t[i0]), "ticks": i1 - i0 + 1}
                   for v, i0, i1 in _runs(data["phase"].astype(np.int64))]
    flags = data["flags"].astype(np.int64)
    m["flags"] = []
    for f in Flag:
        on = (flags & int(f)) != 0
        if on.any():
            first = int(np.argmax(on))
            m["flags"].append({"flag": f.name, "failsafe": f not in QUIET_FLAGS,
                               "first_t_s": float(t[first]), "ticks": int(on.sum()),
                               "spans": sum(1 for v, _, _ in _runs(on.astype(np.int64)) if v)})
    sent = data["ctrl_valid"].astype(np.int64) == 1
    invalid = (flags & int(Flag.CONTROL_INVALID)) != 0
    m["controller"] = {"ran_ticks": int(controller_ran(data).sum()),
                       "sent_ticks": int(sent.sum()), "invalid_ticks": int(invalid.sum())}
    m["events"] = [_event_dict(ev) for ev in data.events]
    m["warnings"] = sum(1 for ev in data.events
                        if ev.level in ("emergency", "alert", "critical", "error", "warning"))
    # ---------------------------------------------------------------- RBF vs truth
    m["disturbance"] = _disturbance_metrics(data, mask)
    return m


def _handover(data: FlightData, e: np.ndarray) -> dict:
    """Convergence after the controller takes over: from the first record with the OFFBOARD
    flag to the start of TRACKING (the approach and the settle hover), as the app's flight
    summary defines it; empty when the log has no such window."""
    t = data.t_s
    off = (data["flags"].astype(np.int64) & int(Flag.OFFBOARD)) != 0
    if not off.any():
        return {}
    i0 = int(np.argmax(off))
    track = np.flatnonzero(data["phase"] == int(Phase.TRACKING))
    i1 = int(track[0]) if track.size and track[0] > i0 else len(data)
    w = np.zeros(len(data), dtype=bool)
    w[i0:i1] = True
    w &= np.all(np.isfinite(e), axis=1)
    if w.sum() < 5:
        return {}
    tw = t[w]
    per = {a: convergence(tw, e[w, j])["time_s"] for j, a in enumerate(AXES)}
    return {"t_engaged_s": float(t[i0]), "t_end_s": float(tw[-1]),
            "convergence_time_s": float(np.mean(list(per.values()))),
            "convergence_time_axes_s": per}


def _event_dict(ev) -> dict:
    return {"t_s": ev.t_s, "level": ev.level, "text": ev.text}


def _loop_metrics(data: FlightData) -> dict:
    """Rate from the monotonic timestamps; period, jitter, lateness, compute time."""
    n = len(data)
    ts = data["timestamp_us"].astype(float)
    clock = "timestamp_us"
    if not (n > 1 and np.all(np.diff(ts) > 0)):
        ts, clock = data.t_s * 1e6, "t_s"
    span_s = (ts[-1] - ts[0]) * 1e-6 if n > 1 else math.nan
    rate = (n - 1) / span_s if n > 1 and span_s > 0 else math.nan
    period = data["period_ms"].astype(float)
    if not np.any(np.isfinite(period)):
        period = np.concatenate([[np.nan], np.diff(ts) * 1e-3])
    nominal = data.meta.get("loop_rate_hz")
    if isinstance(nominal, (int, float)) and nominal > 0:
        nominal_hz, nominal_src = float(nominal), "meta loop_rate_hz"
    else:
        med = _pct(period, 50)
        nominal_hz, nominal_src = (1e3 / med if med > 0 else math.nan), "median period"
    budget_ms = 1e3 / nominal_hz if nominal_hz > 0 else math.nan
    jitter = np.abs(period - budget_ms)
    compute = data["compute_ms"].astype(float)
    late = data["lateness_ms"].astype(float)
    overruns = data["overruns"].astype(np.int64)
    return {
        "clock": clock, "span_s": span_s, "rate_hz": rate, "nominal_rate_hz": nominal_hz,
        "nominal_source": nominal_src, "budget_ms": budget_ms,
        "period_p50_ms": _pct(period, 50), "period_p99_ms": _pct(period, 99),
        "period_max_ms": float(np.nanmax(period)) if np.any(np.isfinite(period)) else math.nan,
        "jitter_p99_ms": _pct(jitter, 99),
        "lateness_p50_ms": _pct(late, 50), "lateness_p99_ms": _pct(late, 99),
        "lateness_max_ms": float(np.nanmax(late)) if np.any(np.isfinite(late)) else math.nan,
        "compute_p50_ms": _pct(compute, 50), "compute_p99_ms": _pct(compute, 99),
        "compute_max_ms": float(np.nanmax(compute)) if np.any(np.isfinite(compute)) else math.nan,
        "compute_p99_budget_pct": 100.0 * _pct(compute, 99) / budget_ms,
        "overruns": int(overruns.max()) if overruns.size else 0,
        "overrun_pct": 100.0 * int(overruns.max()) / n if n else math.nan,
    }


def _disturbance_metrics(data: FlightData, mask: np.ndarray) -> dict:
    """m_total F_hat_p (Eq. 37: M11 = m_total I) against the injected force; the attitude
    estimate M22 F_hat_Phi (Eq. 38, read with M22) against the injected torque."""
    fh = data["f_hat_pos_zup_m_s2"]
    out: dict = {"has_estimate": bool(np.any(np.isfinite(fh)) and np.any(fh != 0.0))}
    params, msrc = _vehicle(data)
    mass = params.total_mass_kg
    out["mass_kg"], out["mass_source"] = mass, msrc
    out["weight_n"] = mass * params.gravity_m_s2
    truth = truth_on_records(data)
    out["has_truth"] = truth is not None
    if truth is None or not out["has_estimate"]:
        return out
    out["aligned_on"] = str(truth["aligned_on"][0])
    est = mass * fh
    ext = truth["dist_p_zup_n"]
    ext_arm = ext + truth["arm_p_zup_n"]
    w = mask & np.all(np.isfinite(ext), axis=1) & np.all(np.isfinite(est), axis=1)
    out["ticks"] = int(w.sum())
    # after the tracking window's convergence time: the estimate has learned, transients
    # (steps, the disturbance's own onset) are over
    t = data.t_s
    t_conv = 0.0
    if w.any():
        conv = _tracking_convergence(data, mask)
        t_conv = conv if math.isfinite(conv) else 0.0
    late = w & (t >= (t[w][0] if w.any() else 0.0) + t_conv)
    out["convergence_time_s"] = t_conv
    out["per_axis"] = {
        a: {"mean_truth_n": float(np.mean(ext[w, j])) if w.any() else math.nan,
            "rms_est_minus_external_n": _nan_stats(est[w, j] - ext[w, j])["rms"],
            "rms_est_minus_external_after_convergence_n":
                _nan_stats(est[late, j] - ext[late, j])["rms"],
            "rms_est_minus_external_plus_arm_after_convergence_n":
                _nan_stats(est[late, j] - ext_arm[late, j])["rms"]}
        for j, a in enumerate(AXES)}
    return out


# ---------------------------------------------------------------------------- figures
_PHASE_COLORS = {Phase.TAKEOFF: "tab:blue", Phase.TO_START: "tab:cyan",
                 Phase.TRACKING: "tab:green", Phase.HOLD: "tab:orange",
                 Phase.LANDING: "tab:purple", Phase.PILOT: "tab:red"}


def _shade_phases(ax, data: FlightData, legend: bool = False) -> None:
    t = data.t_s
    seen = set()
    for v, i0, i1 in _runs(data["phase"].astype(np.int64)):
        ph = Phase(v) if v in Phase._value2member_map_ else None
        if ph not in _PHASE_COLORS:
            continue
        label = ph.name if legend and ph not in seen else None
        seen.add(ph)
        ax.axvspan(t[i0], t[i1], color=_PHASE_COLORS[ph], alpha=0.08, lw=0, label=label)


def write_figures(data: FlightData, out: Path, metrics: dict) -> dict[str, Path]:
    """One PNG per topic; returns {topic: path}. Topics without data are skipped."""
    plt = pyplot()
    files: dict[str, Path] = {}
    if len(data) < 2:
        return files
    t = data.t_s
    live = controller_ran(data)                        # the law ran: its reference is live
    sent = np.asarray(data["ctrl_valid"]) == 1         # its setpoint was sent
    pos = ned_to_zup(data["pos_ned_m"])
    ref = _live(ned_to_zup(data["ref_pos_ned_m"]), live)
    e = ref - pos
    mask = tracking_mask(data)[0]

    # position error per axis
    fig, axs = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for j, a in enumerate(AXES):
        axs[j].plot(t, e[:, j] * 1e3, lw=0.9, color="tab:red")
        axs[j].set_ylabel(f"e_{a} (mm)")
        axs[j].axhline(0.0, color="k", lw=0.5)
        pa = metrics["tracking"].get("per_axis", {}).get(a)
        if pa:
            axs[j].set_title(f"{a}: mean |e| {pa['mean_abs_error_m'] * 1e3:.1f} mm, "
                             f"max {pa['max_abs_error_m'] * 1e3:.1f} mm (tracking)",
                             fontsize=9, loc="left")
        if mask.any():
            axs[j].set_ylim(*_robust_ylim(e[mask, j] * 1e3))
    axs[3].plot(t, np.linalg.norm(e, axis=1) * 1e3, lw=0.9, color="k")
    axs[3].set_ylabel("|e| (mm)")
    if mask.any():
        axs[3].set_ylim(0.0, _robust_ylim(np.linalg.norm(e[mask], axis=1) * 1e3)[1])
    for ax in axs:
        _shade_phases(ax, data, legend=ax is axs[0])
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="upper right", ncol=5)
    axs[-1].set_xlabel("t (s)")
    fig.suptitle("Position error e = p_d - p (z-up: x north, y west, z up); shaded: phases")
    files["position_error"] = save_figure(fig, out / "position_error.png", plt)

    # desired vs actual 3-D path
    fig = plt.figure(figsize=(11, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot(*ref.T, color="tab:blue", lw=1.0, label="desired")
    ax3.plot(*pos.T, color="tab:red", lw=0.8, label="actual")
    ax3.set_xlabel("x north (m)")
    ax3.set_ylabel("y west (m)")
    ax3.set_zlabel("z up (m)")
    ax3.legend(fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(ref[:, 1], ref[:, 0], color="tab:blue", lw=1.0, label="desired")
    ax2.plot(pos[:, 1], pos[:, 0], color="tab:red", lw=0.8, label="actual")
    ax2.set_xlabel("y west (m)")
    ax2.set_ylabel("x north (m)")
    ax2.invert_xaxis()  # west to the left: a map seen from above
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.grid(alpha=0.3)
    ax2.set_title("seen from above", fontsize=9)
    fig.suptitle("Desired vs actual path")
    files["path_3d"] = save_figure(fig, out / "path_3d.png", plt)

    # attitude, actual vs setpoint
    eul = np.degrees(euler_zup_rad(data["q_ned"]))
    eul_d = _live(np.degrees(euler_zup_rad(data["q_d_ned"])), sent)
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for j, a in enumerate(ATT):
        axs[j].plot(t, eul_d[:, j], lw=1.0, color="tab:blue", label="setpoint")
        axs[j].plot(t, eul[:, j], lw=0.8, color="tab:red", label="actual")
        axs[j].set_ylabel(f"{a} (deg)")
        _shade_phases(axs[j], data)
        axs[j].grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[-1].set_xlabel("t (s)")
    fig.suptitle("Attitude: actual vs setpoint (z-up, ZYX Euler of body FLU)")
    files["attitude"] = save_figure(fig, out / "attitude.png", plt)

    # thrust
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, _live(data["thrust_n"], live), color="tab:red", lw=0.9,
            label="thrust (N)")
    ax.set_ylabel("collective thrust (N)")
    ax.set_xlabel("t (s)")
    weight = metrics.get("disturbance", {}).get("weight_n", math.nan)
    if math.isfinite(weight):
        ax.axhline(weight, color="k", lw=0.6, ls="--", label="m_total g")
    ax2 = ax.twinx()
    ax2.plot(t, data["thrust_norm"], color="tab:blue", lw=0.7, alpha=0.7,
             label="normalised (sent)")
    ax2.set_ylabel("normalised thrust (0..1)")
    _shade_phases(ax, data)
    ax.grid(alpha=0.3)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="upper right")
    fig.suptitle("Thrust command")
    files["thrust"] = save_figure(fig, out / "thrust.png", plt)

    # sliding variables
    s_pos = _live(data["s_pos_zup_m_s"], live)
    s_att = _live(data["s_att_zup_rad_s"], live)
    has_att = bool(np.any(np.isfinite(s_att)) and np.nanmax(np.abs(s_att)) > 0.0)
    fig, axs = plt.subplots(2 if has_att else 1, 1, figsize=(9, 6 if has_att else 3.5),
                            sharex=True, squeeze=False)
    for j, a in enumerate(AXES):
        axs[0, 0].plot(t, s_pos[:, j], lw=0.8, label=f"s_{a}")
    axs[0, 0].set_ylabel("s position (m/s)")
    if mask.any():
        axs[0, 0].set_ylim(*_robust_ylim(s_pos[mask].ravel()))
    if has_att:
        for j, a in enumerate(ATT):
            axs[1, 0].plot(t, s_att[:, j], lw=0.8, label=f"s_{a}")
        axs[1, 0].set_ylabel("s attitude (rad/s)")
    for ax in axs[:, 0]:
        ax.legend(fontsize=8, ncol=3, loc="upper right")
        _shade_phases(ax, data)
        ax.grid(alpha=0.3)
    axs[-1, 0].set_xlabel("t (s)")
    fig.suptitle("Sliding variables (Eq. 17, 24; z-up)")
    files["sliding"] = save_figure(fig, out / "sliding.png", plt)

    # RBF estimate vs truth
    dist = metrics.get("disturbance", {})
    if dist.get("has_estimate"):
        files["rbf_vs_truth"] = _rbf_figure(data, dist, out, plt)

    # loop timing
    lp = metrics["loop"]
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axs[0].plot(t, data["period_ms"], lw=0.6, color="tab:blue")
    if math.isfinite(lp["budget_ms"]):
        axs[0].axhline(lp["budget_ms"], color="k", lw=0.6, ls="--")
    axs[0].set_ylabel("period (ms)")
    axs[0].set_title(f"rate {lp['rate_hz']:.1f} Hz (nominal {lp['nominal_rate_hz']:.1f}), "
                     f"p99 jitter {lp['jitter_p99_ms']:.2f} ms", fontsize=9, loc="left")
    axs[1].plot(t, data["lateness_ms"], lw=0.6, color="tab:orange", label="lateness")
    axs[1].plot(t, data["compute_ms"], lw=0.6, color="tab:green", label="compute")
    axs[1].set_ylabel("ms")
    axs[1].legend(fontsize=8, loc="upper right")
    axs[2].step(t, data["overruns"], where="post", color="tab:red", lw=0.9)
    axs[2].set_ylabel("overruns (cumulative)")
    axs[2].set_xlabel("t (s)")
    for ax in axs:
        _shade_phases(ax, data)
        ax.grid(alpha=0.3)
    fig.suptitle("Control loop timing")
    files["loop_timing"] = save_figure(fig, out / "loop_timing.png", plt)
    return files


def _rbf_figure(data: FlightData, dist: dict, out: Path, plt) -> Path:
    t = data.t_s
    mass = dist["mass_kg"]
    live = controller_ran(data)
    est = mass * _live(data["f_hat_pos_zup_m_s2"], live)
    truth = truth_on_records(data) if dist.get("has_truth") else None
    fh_att = _live(data["f_hat_att_zup_rad_s2"], live)
    has_att = bool(np.any(np.isfinite(fh_att)) and np.nanmax(np.abs(fh_att)) > 0.0)
    rows = 2 if has_att else 1
    fig, axs = plt.subplots(rows, 3, figsize=(12, 3.6 * rows), sharex=True, squeeze=False)
    for j, a in enumerate(AXES):
        ax = axs[0, j]
        ax.plot(t, est[:, j], color="tab:red", lw=0.9, label="m_total F_hat (RBF)")
        if truth is not None:
            ax.plot(t, truth["dist_p_zup_n"][:, j], color="k", lw=0.9, label="injected (truth)")
            ax.plot(t, truth["dist_p_zup_n"][:, j] + truth["arm_p_zup_n"][:, j],
                    color="tab:gray", lw=0.7, ls="--", label="injected + arm reaction")
        ax.set_title(f"force {a} (N)", fontsize=9)
        ax.grid(alpha=0.3)
        _shade_phases(ax, data)
    axs[0, 0].legend(fontsize=7, loc="best")
    if has_att:
        M22 = _attitude_inertia(data, _vehicle(data)[0])
        tau = np.einsum("nij,nj->ni", M22, fh_att)
        for j, a in enumerate(ATT):
            ax = axs[1, j]
            ax.plot(t, tau[:, j], color="tab:red", lw=0.9, label="M22 F_hat_Phi (RBF)")
            if truth is not None:
                ax.plot(t, truth["dist_phi_zup_nm"][:, j], color="k", lw=0.9,
                        label="injected (truth)")
                ax.plot(t, truth["dist_phi_zup_nm"][:, j] + truth["arm_phi_zup_nm"][:, j],
                        color="tab:gray", lw=0.7, ls="--", label="injected + arm reaction")
            ax.set_title(f"torque {a} (N m, generalised)", fontsize=9)
            ax.grid(alpha=0.3)
            _shade_phases(ax, data)
        axs[1, 0].legend(fontsize=7, loc="best")
    for ax in axs[-1]:
        ax.set_xlabel("t (s)")
    note = "" if truth is not None else " - no truth in this log"
    fig.suptitle(f"RBF lumped-disturbance estimate vs truth (z-up; Eq. 37-38){note}")
    return save_figure(fig, out / "rbf_vs_truth.png", plt)


def _robust_ylim(x: np.ndarray) -> tuple[float, float]:
    """Limits that show the bulk (p0.5..p99.5, padded) rather than one spike."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return -1.0, 1.0
    lo, hi = np.percentile(x, [0.5, 99.5])
    pad = max(0.1 * (hi - lo), 1e-6)
    return float(lo - pad), float(hi + pad)


# ---------------------------------------------------------------------------- summary
@dataclass
class _Doc:
    """Blocks rendered both as markdown and as HTML."""

    blocks: list = field(default_factory=list)

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def table(self, head: list[str], rows: list[list[str]]):
        self.blocks.append(("table", head, rows))

    def img(self, alt: str, src: str):
        self.blocks.append(("img", alt, src))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |")
                out.append("|" + "|".join("---" for _ in b[1]) + "|")
                out += ["| " + " | ".join(r) + " |" for r in b[2]]
            else:
                out.append(f"![{b[1]}]({b[2]})")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        e = html.escape
        out = ["<!doctype html><html><head><meta charset='utf-8'>",
               f"<title>{e(title)}</title><style>body{{font-family:sans-serif;max-width:"
               "1000px;margin:auto}table{border-collapse:collapse}td,th{border:1px solid "
               "#ccc;padding:2px 8px;text-align:right}img{max-width:100%}</style></head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{e(b[1]).replace('**', '')}</p>")
            elif b[0] == "table":
                out.append("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in b[1]) + "</tr>")
                out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in b[2]]
                out.append("</table>")
            else:
                out.append(f"<p><img alt='{e(b[1])}' src='{e(b[2])}'></p>")
        out.append("</body></html>")
        return "\n".join(out)


def _f(v, fmt: str = "{:.3g}", scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v * scale)


def _summary(data: FlightData, m: dict, figs: dict[str, Path]) -> _Doc:
    d = _Doc()
    lg = m["log"]
    d.h(1, f"Flight report: {data.path.name}")
    status = "COMPLETE" if lg["complete"] else "TRUNCATED"
    d.p(f"**{status}** - {lg['status']}.")
    d.p(f"Log `{data.path}` ({'ULog' if data.format == 'ulog' else 'CSV'}), "
        f"{lg['records']} records, t = {_f(lg['t_first_s'], '{:.2f}')} .. "
        f"{_f(lg['t_last_s'], '{:.2f}')} s.")
    meta = {k: v for k, v in data.meta.items() if isinstance(v, (str, int, float, bool))}
    if meta:
        d.p("Meta: " + ", ".join(f"{k} = {v}" for k, v in meta.items()) + ".")
    if lg["records"] == 0:
        d.p("The log holds no records: nothing to plot.")
        _events_section(d, m)
        return d
    tr = m["tracking"]
    d.h(2, "Tracking")
    d.p(f"Window: {tr['window']}. Error e = p_d - p in the mission frame (x north, y west, "
        f"z up).")
    if "per_axis" in tr:
        d.p(f"**Mean |e| {tr['mean_error_norm_m'] * 1e3:.1f} mm, max "
            f"{tr['max_error_norm_m'] * 1e3:.1f} mm** (3-D norm); within the window the error "
            f"settles {_f(tr['convergence_time_s'], '{:.2f}')} s after its start (mean over "
            "axes).")
        ho = m.get("handover") or {}
        if ho:
            d.p(f"Hand-over: from offboard engagement (t = {ho['t_engaged_s']:.2f} s) the "
                f"error converged in {_f(ho['convergence_time_s'], '{:.2f}')} s (mean over "
                "axes; " + ", ".join(f"{a} {_f(v, '{:.2f}')}" for a, v in
                                     ho["convergence_time_axes_s"].items()) + " s).")
        rows = []
        for a, pa in tr["per_axis"].items():
            rows.append([a, _f(pa["mean_abs_error_m"], "{:.2f}", 1e3),
                         _f(pa["max_abs_error_m"], "{:.2f}", 1e3),
                         _f(pa["rms_error_m"], "{:.2f}", 1e3),
                         _f(pa["convergence_time_s"], "{:.2f}"),
                         _f(pa["mean_abs_error_after_convergence_m"], "{:.2f}", 1e3)])
        d.table(["axis", "mean abs (mm)", "max abs (mm)", "RMS (mm)", "convergence (s)",
                 "mean abs after convergence (mm)"], rows)
    lp = m["loop"]
    d.h(2, "Control loop")
    d.table(["rate (Hz)", "nominal (Hz)", "period p50 / p99 / max (ms)", "jitter p99 (ms)",
             "lateness p99 / max (ms)", "compute p50 / p99 / max (ms)", "overruns"],
            [[_f(lp["rate_hz"], "{:.1f}"), _f(lp["nominal_rate_hz"], "{:.1f}"),
              " / ".join(_f(lp[k], "{:.2f}") for k in ("period_p50_ms", "period_p99_ms",
                                                       "period_max_ms")),
              _f(lp["jitter_p99_ms"], "{:.2f}"),
              " / ".join(_f(lp[k], "{:.2f}") for k in ("lateness_p99_ms", "lateness_max_ms")),
              " / ".join(_f(lp[k], "{:.2f}") for k in ("compute_p50_ms", "compute_p99_ms",
                                                       "compute_max_ms")),
              f"{lp['overruns']} ({_f(lp['overrun_pct'], '{:.2f}')} %)"]])
    d.h(2, "Phases")
    d.table(["phase", "from (s)", "to (s)", "duration (s)"],
            [[p["phase"], _f(p["t_start_s"], "{:.2f}"), _f(p["t_end_s"], "{:.2f}"),
              _f(p["duration_s"], "{:.2f}")] for p in m["phases"]])
    _events_section(d, m)
    dist = m.get("disturbance", {})
    d.h(2, "Disturbance estimate vs truth")
    if not dist.get("has_estimate"):
        d.p("No RBF estimate in this log (controller without RBF).")
    elif not dist.get("has_truth"):
        d.p(f"No truth in this log (not a simulated flight, or the simulator's truth was not "
            f"recorded). Estimate shown as m_total F_hat with m_total = {dist['mass_kg']:.3f} kg "
            f"({dist['mass_source']}).")
    else:
        d.p(f"m_total F_hat_p (Eq. 37, m_total = {dist['mass_kg']:.3f} kg, {dist['mass_source']}) "
            f"against the injected force over the tracking window ({dist['ticks']} ticks; "
            f"truth aligned on {dist['aligned_on']}), and after its convergence time "
            f"({dist['convergence_time_s']:.2f} s). Controlling the COM (the underactuated "
            f"default), the arm's reaction is internal and the estimate should follow the "
            f"injected force; controlling the body point, injected + arm.")
        d.table(["axis", "mean injected (N)", "RMS est - injected (N)",
                 "after convergence (N)", "est - (injected + arm), after (N)"],
                [[a, _f(v["mean_truth_n"], "{:.3f}"),
                  _f(v["rms_est_minus_external_n"], "{:.3f}"),
                  _f(v["rms_est_minus_external_after_convergence_n"], "{:.3f}"),
                  _f(v["rms_est_minus_external_plus_arm_after_convergence_n"], "{:.3f}")]
                 for a, v in dist["per_axis"].items()])
    if figs:
        d.h(2, "Figures")
        for name, path in figs.items():
            d.img(name, path.name)
    return d


def _events_section(d: _Doc, m: dict) -> None:
    d.h(2, "Failsafes and events")
    fs = [f for f in m.get("flags", []) if f["failsafe"]]
    if fs:
        d.table(["flag", "first at (s)", "ticks set", "times set"],
                [[f["flag"], _f(f["first_t_s"], "{:.2f}"), str(f["ticks"]), str(f["spans"])]
                 for f in fs])
    else:
        d.p("No failsafe flag was ever set.")
    ctl = m.get("controller")
    if ctl:
        d.p(f"The control law ran on {ctl['ran_ticks']} ticks and its command was sent on "
            f"{ctl['sent_ticks']}; on {ctl['invalid_ticks']} ticks it gave no valid command "
            "(CONTROL_INVALID).")
    evs = m.get("events", [])
    if evs:
        d.table(["t (s)", "level", "text"],
                [[_f(e["t_s"], "{:.2f}"), e["level"], e["text"]] for e in evs[:200]])
        if len(evs) > 200:
            d.p(f"... and {len(evs) - 200} more events (see the log).")
    else:
        d.p("No events logged.")


# ---------------------------------------------------------------------------- entry point
@dataclass
class FlightReport:
    """What :func:`write_report` wrote."""

    out_dir: Path
    markdown: Path
    html: Path | None
    metrics_json: Path
    figures: dict[str, Path]
    metrics: dict


def default_out_dir(log_path: Path) -> Path:
    """``S-report`` beside the log ``S.csv`` / ``S.ulg``."""
    stem = log_path.name.split(".")[0]
    return log_path.with_name(stem + "-report")


def write_report(log: str | os.PathLike | FlightData, out_dir: str | os.PathLike | None = None,
                 *, html_page: bool = True) -> FlightReport:
    """Read ``log`` (path or :class:`FlightData`), write figures, summary and metrics."""
    data = log if isinstance(log, FlightData) else read_flight_log(log)
    out = Path(out_dir) if out_dir is not None else default_out_dir(Path(data.path))
    out.mkdir(parents=True, exist_ok=True)
    metrics = flight_metrics(data)
    figs = write_figures(data, out, metrics)
    doc = _summary(data, metrics, figs)
    md = out / "report.md"
    md.write_text(doc.markdown(), encoding="utf-8")
    page = None
    if html_page:
        page = out / "report.html"
        page.write_text(doc.html(f"Flight report: {data.path.name}"), encoding="utf-8")
    mj = out / "metrics.json"
    mj.write_text(json.dumps(_jsonable(metrics), indent=1) + "\n", encoding="utf-8")
    return FlightReport(out_dir=out, markdown=md, html=page, metrics_json=mj, figures=figs,
                        metrics=metrics)
