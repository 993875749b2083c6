"""`uam-offboard report` on realistic logs made without the app: the plant (underactuated,
swinging arm) flown by CNGFTSM with its attitude loop, one FlightLog record per 10 ms tick,
a step at the start of TRACKING, a constant injected disturbance (logged as truth), a
telemetry dropout and three late ticks. The report's numbers are checked against the same
figures computed here from the run's own arrays."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from uam_offboard.cli import main
from uam_offboard.control import Reference, UamController, VehicleState, default_config
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.frames import euler_zup_to_ned, flu_to_frd, quat_zup_to_ned, zup_to_ned
from uam_offboard.model.params import UamParams
from uam_offboard.model.plant import Plant, SwingProfile
from uam_offboard.records import Flag, FlightLog, FlightRecord, Phase, TruthRecord
from uam_offboard.records.reader import read_flight_log
from uam_offboard.records.report import convergence, flight_metrics, write_report
from uam_offboard.rotations import euler_rates_matrix_Q, euler_zyx_to_quat

DT_S = 0.01                                  # control and log period [s]
T_TRACK_S, T_HOLD_S, T_END_S = 1.0, 7.0, 8.0  # phases: TAKEOFF, TRACKING, HOLD
T_DIST_S = 2.0                               # the injected disturbance starts here
DIST_F_N = np.array([3.0, -2.0, 1.0])        # injected force on p, z-up [N]
DIST_T_NM = np.array([0.1, -0.1, 0.05])      # injected generalised torque on Phi [N m]
DROPOUT_TICKS = range(400, 404)              # telemetry stale: the controller is not run
LATE_TICKS = (150, 350, 650)                 # these ticks run 6 ms late
ADAPT_ON_TICK = 50                           # the RBF adapts from here on
RESET_TICK = 120                             # the controller is reset here
HOVER, THR_FAC = 0.45, 0.3                   # the log's thrust model (MPC_THR_HOVER, THR_MDL_FAC)
# a smooth swing (no clipping) so that the reference's arm rates follow from its angles
SWING = SwingProfile(amp1_rad=0.6, omega1_rad_s=1.0, clip1_rad=1.2, amp2_rad=0.4,
                     omega2_rad_s=0.7, clip2_rad=1.2)


def _reference(t: float, plant: Plant) -> Reference:
    """Hover at (0, 0, 1) m, then from T_TRACK_S a circle of 0.5 m radius that starts with a
    0.2 m step in x (the tracking phase's transient), then hold where the circle ended; the
    arm's reference is its swing."""
    arm, arm_rate, arm_acc = plant.arm_profile(t)
    if t < T_TRACK_S:
        p, v, a = np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3)
    else:
        w, tt = 0.8, min(t, T_HOLD_S) - T_TRACK_S
        p = np.array([0.2 + 0.5 * math.sin(w * tt), 0.5 - 0.5 * math.cos(w * tt), 1.0])
        v = np.array([0.5 * w * math.cos(w * tt), 0.5 * w * math.sin(w * tt), 0.0])
        a = np.array([-0.5 * w * w * math.sin(w * tt), 0.5 * w * w * math.cos(w * tt), 0.0])
        if t >= T_HOLD_S - 1e-9:
            v, a = np.zeros(3), np.zeros(3)
    return Reference(pos_m=p, vel_m_s=v, acc_m_s2=a, yaw_rad=0.3, arm_rad=arm,
                     arm_rate_rad_s=arm_rate, arm_acc_rad_s2=arm_acc)


def fly_log(stem, *, formats=("csv", "ulog"), meta: dict | None = None,
            params: dict | None = None, seconds: float = T_END_S) -> dict:
    """Fly the plant with CNGFTSM and log every tick as the app would; return the run's own
    arrays (z-up) for checking the tools."""
    params_model = UamParams.paper()
    plant = Plant(params_model, actuation="underactuated", arm="swing", swing=SWING)
    ctl = UamController(default_config("cngftsm", "underactuated"), params_model,
                        attitude_loop=True)
    thrust_model = ThrustModel(hover_thrust_norm=HOVER, thr_mdl_fac=THR_FAC,
                               mass_kg=params_model.total_mass_kg)
    if meta is None:
        meta = {"mission": "test_circle", "controller": "cngftsm",
                "controller_variant": "underactuated", "gains": {},
                "vehicle_params": dataclasses.asdict(params_model), "loop_rate_hz": 100}
    if params is None:
        params = {"MPC_THR_HOVER": HOVER, "THR_MDL_FAC": THR_FAC}
    rng = np.random.default_rng(7)
    n = int(round(seconds / DT_S))
    t0_us = 5_000_000
    ts_us = t0_us + np.arange(n) * 10_000 + rng.integers(0, 300, n)  # tick start times
    for k in LATE_TICKS:
        if k < n:
            ts_us[k] += 6000
    x = plant.initial_state(pos_m=(0.1, -0.1, 0.9))
    u = np.zeros(6)
    tau_ext = np.zeros(8)
    run = {k: [] for k in ("t", "pos", "ref", "phase", "valid", "thrust", "f_hat", "dist")}
    rec, tru = FlightRecord(), TruthRecord()
    overruns = 0
    t_prev = None
    with FlightLog.open(stem, formats=formats, meta=meta, params=params,
                        start_time_us=t0_us) as log:
        for k in range(n):
            t = k * DT_S
            phase = (Phase.TAKEOFF if t < T_TRACK_S else
                     Phase.TRACKING if t < T_HOLD_S - 1e-9 else Phase.HOLD)
            ref = _reference(t, plant)
            if k == 0 or phase != run["phase"][-1]:
                log.event(f"phase {phase.name}", "notice", t_s=t, timestamp_us=int(ts_us[k]))
            omega_b = euler_rates_matrix_Q(x[3], x[4]) @ x[11:14]
            stale = k in DROPOUT_TICKS
            if k == DROPOUT_TICKS[0]:
                log.event("telemetry stale: holding the last command", "warning", t_s=t,
                          timestamp_us=int(ts_us[k]))
            # how the app runs the law: no adaptation until airborne, a reset at a hand-over;
            # each change is logged when made (stamped with the last record's time)
            if k == ADAPT_ON_TICK:
                log.event("adaptation on")
            if k == RESET_TICK:
                ctl.reset()
                log.event("controller reset")
            st = VehicleState(t_s=t, pos_m=x[0:3], vel_m_s=x[8:11], euler_rad=x[3:6],
                              omega_b_rad_s=omega_b, arm_rad=x[6:8], arm_rate_rad_s=x[14:16])
            dt = DT_S if t_prev is None else t - t_prev
            t_prev = t
            # stale telemetry: the law refuses it (and freezes), the last command is held
            out = ctl.step(t, st, ref, dt, adapt=k >= ADAPT_ON_TICK,
                           state_age_s=0.5 if stale else 0.0, max_state_age_s=0.3)
            valid = out.valid
            if valid:
                u[0], u[1:4] = out.thrust_n, out.torque_b_nm
            period_ms = 10.0 if k == 0 else (ts_us[k] - ts_us[k - 1]) * 1e-3
            if period_ms > 15.0:
                overruns += 1
            # ---- the record, in MAVLink's frames like the app's
            rec.t_s, rec.timestamp_us = t, int(ts_us[k])
            rec.pos_ned_m = zup_to_ned(x[0:3])
            rec.vel_ned_m_s = zup_to_ned(x[8:11])
            rec.q_ned = quat_zup_to_ned(euler_zyx_to_quat(*x[3:6]))
            rec.euler_ned_rad = euler_zup_to_ned(*x[3:6])
            rec.omega_frd_rad_s = flu_to_frd(omega_b)
            rec.arm_rad, rec.arm_rate_rad_s = x[6:8], x[14:16]
            rec.ref_pos_ned_m = zup_to_ned(ref.pos_m)
            rec.ref_vel_ned_m_s = zup_to_ned(ref.vel_m_s)
            rec.ref_acc_ned_m_s2 = zup_to_ned(ref.acc_m_s2)
            rec.ref_yaw_ned_rad = euler_zup_to_ned(0.0, 0.0, ref.yaw_rad)[2]
            rec.ref_arm_rad = ref.arm_rad
            if valid:
                rec.q_d_ned = quat_zup_to_ned(out.quat_d)
                rec.euler_d_ned_rad = euler_zup_to_ned(*out.euler_d_rad)
                rec.thrust_n = out.thrust_n
                rec.thrust_norm = thrust_model.thrust_norm(out.thrust_n)
                rec.tau_p_zup_n = out.tau_p_n
                rec.s_pos_zup_m_s, rec.s_att_zup_rad_s = out.s_pos, out.s_att
                rec.f_hat_pos_zup_m_s2 = out.f_hat_pos
                rec.f_hat_att_zup_rad_s2 = out.f_hat_att
            else:
                for key in ("q_d_ned", "euler_d_ned_rad", "tau_p_zup_n", "s_pos_zup_m_s",
                            "s_att_zup_rad_s", "f_hat_pos_zup_m_s2", "f_hat_att_zup_rad_s2"):
                    setattr(rec, key, np.nan)
                rec.thrust_n = rec.thrust_norm = np.nan
            rec.ctrl_valid = int(valid)
            rec.lateness_ms = (ts_us[k] - t0_us - k * 10_000) * 1e-3
            rec.compute_ms = 0.3 + 0.1 * rng.random()
            rec.period_ms = period_ms
            rec.overruns = overruns
            rec.phase = phase
            rec.flags = (Flag.ARMED | Flag.OFFBOARD
                         | (Flag.TELEMETRY_STALE | Flag.CONTROL_INVALID if stale else 0))
            log.record(rec)
            # ---- the truth of what the plant gets over this tick
            tau_ext[0:3] = DIST_F_N if t >= T_DIST_S else 0.0
            tau_ext[3:6] = DIST_T_NM if t >= T_DIST_S else 0.0
            arm_acc = plant.arm_profile(t)[2]
            arm_react = plant.arm_coupling(x, arm_acc)
            tru.t_s, tru.timestamp_us = t, int(ts_us[k])
            tru.dist_p_zup_n, tru.dist_phi_zup_nm = tau_ext[0:3], tau_ext[3:6]
            tru.arm_p_zup_n, tru.arm_phi_zup_nm = arm_react[0:3], arm_react[3:6]
            log.truth(tru)
            run["t"].append(t)
            run["pos"].append(x[0:3].copy())
            run["ref"].append(ref.pos_m.copy())
            run["phase"].append(phase)
            run["valid"].append(valid)
            run["thrust"].append(out.thrust_n if valid else np.nan)
            run["f_hat"].append(out.f_hat_pos.copy() if valid else np.full(3, np.nan))
            run["dist"].append(tau_ext[0:3].copy())
            for j in range(10):  # the plant at 1 kHz, the command held over the tick
                x = plant.step(t + j * 1e-3, x, u, tau_ext)
    out = {k: np.array(v) for k, v in run.items()}
    out["timestamps_us"] = ts_us
    out["stem"] = log.stem
    out["overruns"] = overruns
    out["mass_kg"] = params_model.total_mass_kg
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    return fly_log(d / "f")


@pytest.fixture(scope="module")
def report(flight, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return write_report(f"{flight['stem']}.csv", out)


def _tracking(flight):
    return flight["phase"] == Phase.TRACKING


def test_report_writes_every_plot_and_a_summary_that_says_complete_csv(report):
    names = {p.name for p in report.figures.values()}
    assert names == {"position_error.png", "path_3d.png", "attitude.png", "thrust.png",
                     "sliding.png", "rbf_vs_truth.png", "loop_timing.png"}
    for p in report.figures.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000, p
    md = report.markdown.read_text()
    assert "**COMPLETE**" in md and "(CSV)" in md
    for name in names:
        assert f"]({name})" in md
    html = report.html.read_text()
    assert "<table>" in html and "position_error.png" in html
    assert json.loads(report.metrics_json.read_text())["log"]["complete"] is True


def test_tracking_metrics_equal_those_of_the_run_itself(flight, report):
    tr = report.metrics["tracking"]
    track = _tracking(flight)
    e = flight["ref"][track] - flight["pos"][track]  # z-up, p_d - p
    assert tr["ticks"] == track.sum()
    assert tr["t_start_s"] == pytest.approx(T_TRACK_S) and tr["t_end_s"] < T_HOLD_S
    for j, a in enumerate("xyz"):
        pa = tr["per_axis"][a]
        assert pa["mean_abs_error_m"] == pytest.approx(np.mean(np.abs(e[:, j])), rel=1e-9)
        assert pa["max_abs_error_m"] == pytest.approx(np.max(np.abs(e[:, j])), rel=1e-9)
        assert pa["rms_error_m"] == pytest.approx(np.sqrt(np.mean(e[:, j] ** 2)), rel=1e-9)
    # the 0.2 m step at the start of tracking is in x: x settles last, after a transient
    assert tr["per_axis"]["x"]["max_abs_error_m"] == pytest.approx(0.2, abs=0.01)
    conv = {a: tr["per_axis"][a]["convergence_time_s"] for a in "xyz"}
    assert tr["convergence_time_s"] == pytest.approx(np.mean(list(conv.values())))
    assert 0.3 < conv["x"] < T_DIST_S - T_TRACK_S  # the step, settled before the disturbance
    assert conv["z"] > T_DIST_S - T_TRACK_S         # the disturbance's onset disturbs z
    for a in "xyz":
        assert tr["per_axis"][a]["mean_abs_error_after_convergence_m"] < 1e-3


def test_handover_convergence_from_engagement_to_tracking(flight, report):
    ho = report.metrics["handover"]
    assert ho["t_engaged_s"] == 0.0 and ho["t_end_s"] == pytest.approx(T_TRACK_S - DT_S)
    hand = flight["t"] < T_TRACK_S
    t = flight["t"][hand]
    e = (flight["ref"] - flight["pos"])[hand]
    per = [convergence(t, e[:, j])["time_s"] for j in range(3)]
    assert ho["convergence_time_s"] == pytest.approx(np.mean(per))
    assert 0.0 < ho["convergence_time_s"] < T_TRACK_S  # from a 0.17 m offset at t = 0
    assert "Hand-over: from offboard engagement" in report.markdown.read_text()


def test_convergence_time_is_where_the_error_enters_its_band_for_good(flight):
    track = _tracking(flight)
    t = flight["t"][track]
    e = (flight["ref"] - flight["pos"])[track, 0]
    c = convergence(t, e)
    dev = np.abs(e - c["steady_m"])
    inside = t >= t[0] + c["time_s"] - 1e-9
    assert np.all(dev[inside] <= c["band_m"])
    assert dev[np.flatnonzero(inside)[0] - 1] > c["band_m"]  # just before: outside
    assert c["band_m"] >= 1e-3


def test_loop_metrics_from_the_timestamps(flight, report):
    lp = report.metrics["loop"]
    ts = flight["timestamps_us"]
    n = ts.size
    assert lp["rate_hz"] == pytest.approx((n - 1) / ((ts[-1] - ts[0]) * 1e-6), rel=1e-12)
    assert lp["nominal_rate_hz"] == 100 and lp["nominal_source"] == "meta loop_rate_hz"
    period = np.concatenate([[10.0], np.diff(ts) * 1e-3])
    assert lp["jitter_p99_ms"] == pytest.approx(np.percentile(np.abs(period - 10.0), 99))
    assert lp["period_max_ms"] == pytest.approx(period.max()) and lp["period_max_ms"] > 15.0
    assert lp["overruns"] == flight["overruns"] == len(LATE_TICKS)
    assert 0.3 <= lp["compute_p50_ms"] <= 0.4


def test_phases_failsafes_and_events(report):
    m = report.metrics
    phases = [(p["phase"], round(p["t_start_s"], 2)) for p in m["phases"]]
    assert phases == [("TAKEOFF", 0.0), ("TRACKING", 1.0), ("HOLD", 7.0)]
    fs = {f["flag"]: f for f in m["flags"] if f["failsafe"]}
    assert set(fs) == {"TELEMETRY_STALE", "CONTROL_INVALID"}
    assert fs["TELEMETRY_STALE"]["first_t_s"] == pytest.approx(DROPOUT_TICKS[0] * DT_S)
    assert fs["TELEMETRY_STALE"]["ticks"] == len(DROPOUT_TICKS)
    assert fs["TELEMETRY_STALE"]["spans"] == 1
    n = m["log"]["records"]
    assert m["controller"] == {"ran_ticks": n - len(DROPOUT_TICKS),
                               "sent_ticks": n - len(DROPOUT_TICKS),
                               "invalid_ticks": len(DROPOUT_TICKS)}
    assert m["warnings"] == 1
    assert [e["text"] for e in m["events"]] == [
        "phase TAKEOFF", "adaptation on", "phase TRACKING", "controller reset",
        "telemetry stale: holding the last command", "phase HOLD"]
    md = report.markdown.read_text()
    assert "TELEMETRY_STALE" in md and "telemetry stale: holding the last command" in md


def test_rbf_estimate_times_total_mass_matches_the_injected_force(flight, report):
    d = report.metrics["disturbance"]
    assert d["has_truth"] and d["has_estimate"] and d["aligned_on"] == "timestamp_us"
    assert d["mass_kg"] == pytest.approx(flight["mass_kg"])
    track = _tracking(flight) & flight["valid"]  # ticks with an estimate
    assert d["ticks"] == track.sum()
    for j, a in enumerate("xyz"):
        v = d["per_axis"][a]
        truth = flight["dist"][track, j]
        assert v["mean_truth_n"] == pytest.approx(truth.mean(), rel=1e-6)
        # the controller flies the COM, where the arm's reaction is internal: the estimate
        # follows the injected force (after its ~0.5 s learning transient at T_DIST_S)
        rms_truth = np.sqrt(np.mean(truth ** 2))
        assert v["rms_est_minus_external_after_convergence_n"] < 0.1 * rms_truth, a
        # over the whole window the step and the onset transients count
        assert v["rms_est_minus_external_n"] > v["rms_est_minus_external_after_convergence_n"]
    # and at the end of tracking it has learned it to 2 %
    fh = flight["f_hat"][track][-1] * flight["mass_kg"]
    np.testing.assert_allclose(fh, DIST_F_N, rtol=0.02)


def test_ulog_report_matches_the_csv_report(flight, report, tmp_path):
    ul = write_report(f"{flight['stem']}.ulg", tmp_path, html_page=False)
    assert ul.html is None and "(ULog)" in ul.markdown.read_text()
    a, b = report.metrics["tracking"], ul.metrics["tracking"]
    for ax in "xyz":
        for k in ("mean_abs_error_m", "max_abs_error_m"):
            assert b["per_axis"][ax][k] == pytest.approx(a["per_axis"][ax][k], abs=2e-6)
    assert ul.metrics["loop"]["overruns"] == len(LATE_TICKS)
    assert ul.metrics["disturbance"]["has_truth"]


def _cut(src, dst, fraction):
    raw = src.read_bytes()
    dst.write_bytes(raw[: int(len(raw) * fraction)])


def test_truncated_logs_still_report_and_say_so(flight, tmp_path):
    stem = flight["stem"]
    cut = tmp_path / "cut"
    for suffix in (".events.csv", ".truth.csv"):
        shutil.copy(f"{stem}{suffix}", f"{cut}{suffix}")
    meta = json.loads(stem.with_name(stem.name + ".meta.json").read_text())
    meta["closed"] = False  # as a killed app leaves it
    (tmp_path / "cut.meta.json").write_text(json.dumps(meta))
    _cut(stem.with_name(stem.name + ".csv"), tmp_path / "cut.csv", 0.55)  # mid-line
    _cut(stem.with_name(stem.name + ".ulg"), tmp_path / "cutu.ulg", 0.55)
    for path in (tmp_path / "cut.csv", tmp_path / "cutu.ulg"):
        data = read_flight_log(path)
        assert not data.complete and 0 < len(data) < len(flight["t"])
        rep = write_report(data, tmp_path / f"rep_{path.suffix[1:]}", html_page=False)
        md = rep.markdown.read_text()
        assert "**TRUNCATED**" in md and "never closed" in md
        assert rep.metrics["log"]["t_last_s"] == pytest.approx(data.t_s[-1])
        assert "position_error" in rep.figures and rep.metrics["tracking"]["ticks"] > 0
        track = _tracking(flight)[: len(data)]
        e = (flight["ref"] - flight["pos"])[: len(data)][track]
        assert rep.metrics["tracking"]["per_axis"]["y"]["max_abs_error_m"] == pytest.approx(
            np.max(np.abs(e[:, 1])), abs=2e-6)


def test_a_log_without_records_reports_without_plots(tmp_path):
    with FlightLog.open(tmp_path / "empty", meta={"mission": "none"}):
        pass
    rep = write_report(tmp_path / "empty.csv", tmp_path / "out")
    assert rep.figures == {}
    assert "holds no records" in rep.markdown.read_text()
    assert flight_metrics(read_flight_log(tmp_path / "empty.ulg"))["log"]["records"] == 0


def test_cli_report_and_its_errors(flight, tmp_path, capsys):
    assert main(["report", str(flight["stem"]), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "complete (closed normally)" in out and "overruns" in out
    assert (tmp_path / "r" / "report.md").exists()
    assert main(["report", str(tmp_path / "nothing.csv")]) == 2
    assert "nothing.csv" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["report", str(bad)]) == 2
    assert "not a uam-offboard flight log" in capsys.readouterr().err
