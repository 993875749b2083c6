"""`uam-offboard replay` on a log made without the app (see test_records_report.fly_log):
the same controller and gains reproduce the recorded commands within the stated tolerance,
from the CSV and from the ULog; other gains or another law are reported as different."""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest
from test_records_report import DROPOUT_TICKS, HOVER, SWING, THR_FAC, fly_log

from uam_offboard.cli import main
from uam_offboard.control import default_config
from uam_offboard.errors import ConfigError
from uam_offboard.model.params import UamParams
from uam_offboard.records.reader import read_flight_log
from uam_offboard.records.replay import (
    TOLERANCE,
    controller_ran,
    quat_angle_deg,
    recorded_inputs,
    replay,
    setup_from_log,
    write_replay,
)
from uam_offboard.rotations import euler_zyx_to_quat


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return fly_log(tmp_path_factory.mktemp("flight") / "f")


@pytest.fixture(scope="module")
def csv_data(flight):
    return read_flight_log(f"{flight['stem']}.csv")


@pytest.fixture(scope="module")
def same(csv_data):
    return replay(csv_data, setup_from_log(csv_data, "cngftsm"))


def test_quaternion_angle_is_the_rotation_between_attitudes():
    q1 = euler_zyx_to_quat(0.1, -0.2, 0.3)
    q2 = euler_zyx_to_quat(0.1, -0.2, 0.3 + np.radians(2.0))  # 2 deg more yaw
    assert quat_angle_deg(q1, q2) == pytest.approx(2.0, rel=1e-9)
    assert quat_angle_deg(q1, -q1) == pytest.approx(0.0, abs=1e-6)  # q and -q: one attitude


def test_setup_comes_from_the_logs_meta_and_params(same):
    src = same.setup.sources
    assert src["controller"] == "cngftsm underactuated, gains recorded in the log"
    assert src["vehicle"] == "log meta vehicle_params"
    assert src["thrust_model"] == "the log's MPC_THR_HOVER, THR_MDL_FAC 0.3"
    assert same.setup.thrust.hover_thrust_norm == HOVER
    assert same.setup.thrust.thr_mdl_fac == THR_FAC
    assert same.setup.nominal_period_s == pytest.approx(0.01)
    assert src["log_lacks"] == ["controller_config"]
    assert same.summary["adaptation"] == "adaptation events" and same.summary["resets"] == 1


def test_same_controller_reproduces_the_recorded_commands_within_tolerance(flight, same):
    s = same.summary
    n = len(flight["t"])
    assert s["records"] == n
    assert s["ticks_stepped"] == n - len(DROPOUT_TICKS)  # the dropout is skipped as flown
    assert s["ticks_compared"] == s["ticks_stepped"] and s["replay_invalid_ticks"] == 0
    assert s["within_tolerance"]
    assert s["attitude_angle_deg"]["max"] <= TOLERANCE["angle_max_deg"]
    assert s["thrust_n"]["max"] <= TOLERANCE["thrust_max_n"]
    assert s["thrust_norm"]["max"] <= TOLERANCE["thrust_norm_max"]
    # much closer than the tolerance where the arm's reference rates are exact (the arm's
    # rates come from differentiating its angles: O(dt^2))
    assert s["attitude_angle_deg"]["rms"] < 0.1 * TOLERANCE["angle_max_deg"]
    np.testing.assert_allclose(same.thrust_new_n[same.compared], flight["thrust"][same.compared],
                               atol=TOLERANCE["thrust_max_n"])


def test_the_flights_resets_and_adaptation_switches_matter(csv_data, same):
    blind = copy.copy(csv_data)
    blind.events = []  # no "controller reset", no "adaptation on": adapt always, never reset
    res = replay(blind, setup_from_log(blind, "cngftsm"))
    assert res.summary["adaptation"].startswith("OFFBOARD flag") and res.summary["resets"] == 0
    assert not res.summary["within_tolerance"]
    assert res.summary["attitude_angle_deg"]["max"] > 10 * TOLERANCE["angle_max_deg"]


def test_inputs_are_the_runs_in_z_up_with_the_arm_rates_differentiated(flight, csv_data):
    inp = recorded_inputs(csv_data)
    np.testing.assert_allclose(inp.pos_m, flight["pos"], atol=1e-15)
    np.testing.assert_allclose(inp.ref_pos_m, flight["ref"], atol=1e-15)
    assert np.all(inp.ref_yaw_rad == pytest.approx(0.3))
    # dt: the time since the previous record (the app runs the law every tick, refused or
    # not), clamped to 0.25..4 loop periods as the app clamps it
    np.testing.assert_allclose(inp.dt_s, 0.01, rtol=1e-9)
    t_jump = csv_data.t_s.copy()
    t_jump[300:] += 1.0  # a one-second stall of the loop
    jumped = copy.copy(csv_data)
    jumped.records = copy.copy(csv_data.records)
    jumped.records.columns = dict(csv_data.records.columns, t_s=t_jump)
    dt = recorded_inputs(jumped, nominal_period_s=0.01).dt_s
    assert dt[300] == pytest.approx(0.04) and dt[301] == pytest.approx(0.01)
    assert recorded_inputs(jumped).dt_s[300] == pytest.approx(1.01)  # no nominal: no clamp
    assert controller_ran(csv_data).sum() == len(flight["t"]) - len(DROPOUT_TICKS)
    # the reference's arm rates and accelerations, differentiated: phi1 = A sin(w t)
    t = inp.t_s
    a, w = SWING.amp1_rad, SWING.omega1_rad_s
    np.testing.assert_allclose(inp.ref_arm_rate_rad_s[:, 0], a * w * np.cos(w * t), atol=2e-5)
    np.testing.assert_allclose(inp.ref_arm_acc_rad_s2[:, 0], -a * w * w * np.sin(w * t),
                               atol=1e-4)


def test_ulog_float32_values_replay_within_the_same_tolerance(flight):
    data = read_flight_log(f"{flight['stem']}.ulg")
    res = replay(data, setup_from_log(data, "cngftsm"))
    assert res.summary["format"] == "ulog"
    assert res.summary["within_tolerance"], res.summary["attitude_angle_deg"]


def test_other_gains_or_another_law_are_reported_as_different(csv_data, same, tmp_path):
    gains = tmp_path / "gains.yaml"
    gains.write_text("gains:\n  position:\n    alpha: [20.0, 20.0, 20.0]\n")
    stiffer = replay(csv_data, setup_from_log(csv_data, "cngftsm", gains_file=gains))
    assert stiffer.setup.sources["controller"].endswith(f"gains of {gains}")
    assert not stiffer.summary["within_tolerance"]
    assert stiffer.summary["attitude_angle_deg"]["max"] > 20 * TOLERANCE["angle_max_deg"]
    sm = replay(csv_data, setup_from_log(csv_data, "sm"))
    assert not sm.summary["within_tolerance"]
    assert sm.summary["thrust_n"]["rms"] > 10 * same.summary["thrust_n"]["rms"]


def test_a_mission_file_gives_its_gains_and_bad_gains_name_file_and_key(csv_data, tmp_path):
    res = setup_from_log(csv_data, "cngftsm", gains_file="missions/polygon_1m8.yaml")
    assert "gains of missions/polygon_1m8.yaml" in res.sources["controller"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("gains:\n  position:\n    alpah: [1, 1, 1]\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:3: gains.position.alpah: unknown key"):
        setup_from_log(csv_data, "cngftsm", gains_file=bad)


def test_a_recorded_config_and_no_thrust_params_fitted_from_the_log(tmp_path):
    cfg = dataclasses.asdict(default_config("cngftsm", "underactuated"))
    meta = {"controller_config": cfg, "vehicle_params": dataclasses.asdict(UamParams.paper()),
            "loop_rate_hz": 100}
    flight = fly_log(tmp_path / "np", formats=("csv",), meta=meta, params={}, seconds=1.5)
    data = read_flight_log(tmp_path / "np.csv")
    setup = setup_from_log(data, "cngftsm")
    assert setup.sources["controller"] == ("cngftsm underactuated, the configuration "
                                           "recorded in the log; envelope recorded in the log")
    assert setup.config == default_config("cngftsm", "underactuated")
    assert setup.sources["thrust_model"].startswith("fitted exactly")
    assert setup.thrust.hover_thrust_norm == pytest.approx(HOVER, rel=1e-6)
    assert setup.thrust.thr_mdl_fac == pytest.approx(THR_FAC, abs=1e-6)
    assert setup.sources["log_lacks"] == ["MPC_THR_HOVER", "THR_MDL_FAC"]
    assert replay(data, setup).summary["within_tolerance"]
    assert len(flight["t"]) == 150


def test_the_flights_own_thrust_setup_wins_over_the_vehicles_parameter(tmp_path):
    """A flight flown with --hover-thrust: the log holds the vehicle's MPC_THR_HOVER (read,
    not used) and, in its meta, the hover thrust the flight used (records.reader
    .flight_setup). Replay takes the flight's, and the thrust clip, lead and rate from the
    log, with the mission file gone."""
    cfg = dataclasses.asdict(default_config("cngftsm", "underactuated"))
    meta = {"controller_config": cfg, "vehicle_params": dataclasses.asdict(UamParams.paper()),
            "loop_rate_hz": 100, "attitude_lead_s": 0.0,
            "mission_file": str(tmp_path / "gone.yaml"),
            "hover_thrust_norm": HOVER, "thr_mdl_fac": THR_FAC,
            "preflight": {"hover_thrust_source": "--hover-thrust"},
            "mission_safety": {"thrust_min_norm": 0.02, "thrust_max_norm": 0.98,
                               "max_tilt_deg": 35.0}}
    fly_log(tmp_path / "ht", formats=("csv",), meta=meta,
            params={"MPC_THR_HOVER": 0.6, "THR_MDL_FAC": 0.0}, seconds=1.5)
    data = read_flight_log(tmp_path / "ht.csv")
    setup = setup_from_log(data, "cngftsm")
    assert setup.thrust.hover_thrust_norm == HOVER and setup.thrust.thr_mdl_fac == THR_FAC
    assert setup.sources["thrust_model"] == (f"the flight's own hover thrust {HOVER:g} "
                                             f"(--hover-thrust), THR_MDL_FAC {THR_FAC:g}")
    assert setup.thrust_norm_limits == (0.02, 0.98) and setup.sources["mission"] is None
    assert setup.sources["log_lacks"] == []
    assert replay(data, setup).summary["within_tolerance"]
    # the vehicle's parameter would not reproduce the sent thrust
    wrong = setup_from_log(data, "cngftsm", hover=0.6, thr_mdl_fac=0.0)
    assert not replay(data, wrong).summary["within_tolerance"]


def test_outputs_and_cli(flight, same, tmp_path, capsys):
    files = write_replay(same, tmp_path / "out", tmp_path / "s.json")
    assert {p.name for p in files.values()} == {"replay.md", "replay.csv", "replay_attitude.png",
                                               "replay_thrust.png", "s.json"}
    rows = (tmp_path / "out" / "replay.csv").read_text().splitlines()
    assert len(rows) == 1 + len(flight["t"])
    js = json.loads((tmp_path / "s.json").read_text())
    assert js["within_tolerance"] is True and js["ticks_compared"] == same.summary["ticks_compared"]
    stem = str(flight["stem"])
    assert main(["replay", stem, "--controller", "cngftsm", "--check",
                 "--json", str(tmp_path / "c.json")]) == 0
    assert "REPRODUCES" in capsys.readouterr().out
    assert main(["replay", stem, "--controller", "ngftsm", "--check"]) == 1
    assert "DIFFERS" in capsys.readouterr().out
    assert main(["replay", stem, "--controller", "ngftsm"]) == 0  # no --check: a report only
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "none.csv"), "--controller", "sm"]) == 2
    assert "none.csv" in capsys.readouterr().err


def test_replay_builds_each_state_as_the_flight_core_built_it(tmp_path):
    """Issue 14 item 3: replay's state at every record is the flight core's own state of
    that tick - one telemetry -> state step (flight.setpoint.state_from_telemetry), not a
    second route from the log's arrays. The flight core ticks on telemetry with a position
    age (the forward prediction), a tilted, turning attitude, body rates and an arm stream
    that drops out for a stretch (the fallback to the commanded joints); its states are
    captured, the ticks logged through the app's record filler and read back."""
    from pathlib import Path
    from types import SimpleNamespace as NS

    from uam_offboard.app.tick_io import fill_record
    from uam_offboard.flight import Flight
    from uam_offboard.flight.sequencer import Step, TrackRef
    from uam_offboard.link.telemetry import TelemetrySnapshot
    from uam_offboard.mission import load_mission
    from uam_offboard.records import FlightLog, FlightRecord

    m = load_mission(Path(__file__).resolve().parents[2] / "missions" / "polygon_1m8.yaml")
    f = Flight(m, UamParams.paper(), period_s=0.004, t0_s=0.0)
    s = TelemetrySnapshot(pos_ned_m=np.zeros(3), vel_ned_m_s=np.zeros(3))
    f.preflight_done(0.0, s, hover_thrust_norm=0.5, thr_mdl_fac=0.0)
    mach = f.machine
    mach.step_, mach.streaming, mach.engaged, mach.adapt = Step.TRACKING, True, True, True
    mach._armed_seen = mach._expect_armed = True
    mach._allowed = frozenset({"OFFBOARD"})
    mach.t_track_s, mach.reference = 0.0, TrackRef(m, 0.0)
    s.armed, s.flight_mode = True, "OFFBOARD"
    s.age_attitude_s = s.age_rates_s = s.age_any_s = 0.002
    rec, tick = FlightRecord(), NS(lateness_s=0.0, period_s=0.004)
    want = {k: [] for k in ("pos_m", "vel_m_s", "euler_rad", "omega_b_rad_s", "arm_rad",
                            "arm_rate_rad_s")}
    log = FlightLog.open(tmp_path / "core", formats=("csv",), start_time_us=0)
    for k in range(400):
        t = 0.004 * (k + 1)
        s.t_s, s.posvel_rx_s = t, t - 0.003
        s.pos_ned_m[:] = (0.2 * np.sin(t), 0.1 * t, -1.5 - 0.05 * np.cos(3 * t))
        s.vel_ned_m_s[:] = (0.2 * np.cos(t), 0.1, 0.15 * np.sin(3 * t))
        s.age_posvel_s = 0.001 + 0.004 * (k % 5) / 5 if k % 50 else (0.2 if k % 100 else 0.0)
        s.posvel_seq += 1
        s.q_ned[:] = euler_zyx_to_quat(0.2 * np.sin(2 * t), -0.15 * np.cos(t), 2.5 + 0.5 * t)
        s.attitude_seq += 1
        s.omega_frd_rad_s[:] = (0.3 * np.cos(2 * t), 0.1, -0.5)
        if 150 <= k < 220:               # the arm stream drops out: the commanded joints
            s.arm_rad[:] = s.arm_rate_rad_s[:] = np.nan
            s.age_arm_s = np.inf
        else:
            s.arm_rad[:] = (0.1 * np.sin(t), -0.05)
            s.arm_rate_rad_s[:] = (0.1 * np.cos(t), 0.0)
            s.age_arm_s = 0.004
        out = f.tick(t, s)
        assert out.ref is not None and not mach.done
        fill_record(rec, t_s=t, now_s=t, snap=s, tick=tick, out=out, home_ned_m=f.home_ned_m,
                    overruns=0, euler_zup_rad=f.state.euler_rad)
        log.record(rec)
        for key, rows in want.items():
            rows.append(np.array(getattr(f.state, key), dtype=float))
    log.close()
    inp = recorded_inputs(read_flight_log(tmp_path / "core.csv"))
    for key, rows in want.items():
        np.testing.assert_allclose(getattr(inp, key), np.array(rows), rtol=0, atol=1e-15,
                                   err_msg=key)
    assert np.all(inp.arm_rad[150:220] == 0.0)   # the mission's fixed joints, as flown
