"""FlightLog: the per-tick log of the flying app, in CSV and ULog, read back by pyulog and by
our reader under the same names."""

from __future__ import annotations

import json
import os
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from uam_offboard.records.flightlog import (
    FLIGHT_SCHEMA,
    TRUTH_SCHEMA,
    ULOG_TOPICS,
    Flag,
    FlightLog,
    FlightRecord,
    Phase,
    TruthRecord,
    _DiskThread,
)
from uam_offboard.records.reader import read_flight_log

DOCS = Path(__file__).resolve().parents[2] / "docs" / "records.md"
UNITS = ("_s", "_us", "_m", "_m_s", "_m_s2", "_rad", "_rad_s", "_rad_s2", "_n", "_nm", "_ms")
UNITLESS = re.compile(r"^(q_ned_[wxyz]|q_d_ned_[wxyz]|thrust_norm|ctrl_valid|overruns|phase|"
                      r"flags|nav_state|arming_state)$")
T0_US = 1_000_000


def _fill(rng: np.random.Generator, k: int, rec: FlightRecord) -> None:
    rec.values[:] = rng.standard_normal(len(FLIGHT_SCHEMA))
    rec.t_s = k * 0.004
    rec.timestamp_us = T0_US + 4000 * k
    rec.overruns = k // 10
    rec.phase = Phase.TRACKING if k > 5 else Phase.TAKEOFF
    rec.flags = Flag.ARMED | Flag.OFFBOARD
    rec.ctrl_valid = k % 2
    rec.nav_state = 14 if k > 5 else 17
    rec.arming_state = 2


def _poll(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


# ---------------------------------------------------------------------------- schema
def test_every_float_column_names_its_unit():
    for c in FLIGHT_SCHEMA.columns + TRUTH_SCHEMA.columns:
        assert c.endswith(UNITS) or UNITLESS.match(c), c


def test_every_column_is_carried_by_a_ulog_topic():
    carried = {"flight": set(), "truth": set()}
    for topic in ULOG_TOPICS:
        schema = FLIGHT_SCHEMA if topic.schema == "flight" else TRUTH_SCHEMA
        _, sources = topic.expand(schema)
        carried[topic.schema] |= {s.lstrip("-") for s in sources if s.lstrip("-") in
                                  schema.index}
    # timestamp_us is every topic's ULog timestamp field
    assert carried["flight"] | {"timestamp_us"} == set(FLIGHT_SCHEMA.columns)
    assert carried["truth"] | {"timestamp_us"} == set(TRUTH_SCHEMA.columns)


def test_the_docs_list_every_column_and_topic():
    text = DOCS.read_text()
    for name in FLIGHT_SCHEMA.columns + TRUTH_SCHEMA.columns:
        assert f"`{name}`" in text, name
    for topic in ULOG_TOPICS:
        assert f"`{topic.name}`" in text, topic.name


def test_a_record_reads_views_and_assigns_copies():
    rec = FlightRecord()
    assert np.isnan(rec.thrust_norm) and rec.overruns == 0.0  # NaN = not set; ints start at 0
    p = np.array([1.0, 2.0, -1.8])
    rec.pos_ned_m = p
    p[0] = 99.0
    assert rec.pos_ned_m.tolist() == [1.0, 2.0, -1.8]
    rec.pos_ned_m[2] = -2.0  # a view into the flat row
    assert rec.values[FLIGHT_SCHEMA.index["pos_ned_z_m"]] == -2.0
    rec.thrust_norm = 0.5
    assert rec.as_dict()["thrust_norm"] == 0.5
    with pytest.raises(KeyError, match=r"unknown field 'pos_m'; known: t_s, timestamp_us"):
        rec.update({"pos_m": [0, 0, 0]})
    with pytest.raises(ValueError):
        rec.q_ned = [1.0, 0.0]  # wrong length


# ---------------------------------------------------------------------------- round trip
def test_csv_and_ulog_round_trip_under_the_same_names(tmp_path):
    rng = np.random.default_rng(11)
    rows = []
    meta = {"mission": "polygon_1m8", "rate_hz": 250, "gains": np.array([1.0, 2.5]),
            "note": "x" * 70_000}
    params = {"UAM_K1": 2.5, "UAM_RATE": 250}
    with FlightLog.open(tmp_path / "f", meta=meta, params=params, start_time_us=T0_US) as log:
        rec = log.new_record()
        for k in range(300):
            _fill(rng, k, rec)
            rows.append(rec.values.copy())
            log.record(rec)
            if k == 100:
                log.event('phase TRACKING, "polygon"\nstart', "notice")
        log.event("failsafe: geofence", "warning", t_s=9.5, timestamp_us=T0_US + 9_500_000)
    rows = np.array(rows)
    csv_d = read_flight_log(tmp_path / "f.csv")
    ulg_d = read_flight_log(tmp_path / "f.ulg")
    for d in (csv_d, ulg_d):
        assert len(d) == 300 and d.complete
        assert d.meta["mission"] == "polygon_1m8" and d.meta["gains"] == [1.0, 2.5]
        assert d.meta["note"] == "x" * 70_000
        assert d.params == params
        assert [(e.level, e.text, e.timestamp_us) for e in d.events] == [
            ("notice", 'phase TRACKING, "polygon" start', T0_US + 400_000),
            ("warning", "failsafe: geofence", T0_US + 9_500_000)]
        assert d.events[0].t_s == pytest.approx(0.4, abs=1e-12)
        assert d.events[1].t_s == pytest.approx(9.5, abs=1e-9)
        for j, c in enumerate(FLIGHT_SCHEMA.columns):
            want = rows[:, j]
            if j in FLIGHT_SCHEMA.int_index:
                assert d[c].dtype == np.int64 and np.array_equal(d[c], want.astype(np.int64)), c
            elif d is csv_d or c == "t_s":  # CSV exact; t_s is a double in ULog
                assert np.array_equal(d[c], want), c
            else:  # ULog: PX4's float
                assert np.array_equal(d[c], want.astype(np.float32).astype(float)), c
    assert csv_d["pos_ned_m"].shape == (300, 3) and ulg_d["q_ned"].shape == (300, 4)
    assert ulg_d["thrust_norm"].shape == (300,)
    assert len(csv_d.truth) == 0 and len(ulg_d.truth) == 0


def test_the_ulog_uses_px4_topic_and_field_names(tmp_path):
    rec = FlightRecord(t_s=0.0, timestamp_us=T0_US, pos_ned_m=[1, 2, -3], vel_ned_m_s=[4, 5, 6],
                       q_ned=[0.5, 0.5, 0.5, 0.5], omega_frd_rad_s=[0.1, 0.2, 0.3],
                       q_d_ned=[1, 0, 0, 0], thrust_norm=0.625, euler_d_ned_rad=[0.1, -0.2, 3],
                       ref_pos_ned_m=[7, 8, -9], ref_acc_ned_m_s2=[0, 0, 1.5],
                       ref_yaw_ned_rad=0.25, tau_p_zup_n=[0, 0, 14.5], arm_rad=[0.5, -0.5])
    with FlightLog.open(tmp_path / "p", formats=("ulog",)) as log:
        log.record(rec)
    u = ULog(str(tmp_path / "p.ulg"))
    assert u.msg_info_dict["sys_name"] == "uam-offboard"
    d = {x.name: x.data for x in u.data_list}
    lp = d["vehicle_local_position"]
    assert [float(lp[f][0]) for f in ("x", "y", "z", "vx", "vy", "vz")] == [1, 2, -3, 4, 5, 6]
    assert [float(d["vehicle_attitude"][f"q[{i}]"][0]) for i in range(4)] == [0.5] * 4
    sp = d["vehicle_attitude_setpoint"]
    # PX4: normalised thrust in FRD, a multicopter pushes along -z
    assert [float(sp[f"thrust_body[{i}]"][0]) for i in range(3)] == [0.0, 0.0, -0.625]
    assert float(sp["q_d[0]"][0]) == 1.0 and float(sp["yaw_body"][0]) == 3.0
    lsp = d["vehicle_local_position_setpoint"]
    assert float(lsp["z"][0]) == -9 and float(lsp["acceleration[2]"][0]) == 1.5
    assert float(lsp["yaw"][0]) == 0.25
    assert float(d["vehicle_angular_velocity"]["xyz[2]"][0]) == np.float32(0.3)
    assert float(d["uam_controller"]["tau_p[2]"][0]) == 14.5
    assert float(d["uam_arm"]["q[1]"][0]) == -0.5
    assert set(d) == {t.name for t in ULOG_TOPICS if t.schema == "flight"}
    for x in d.values():
        assert x["timestamp"].tolist() == [T0_US]


def test_truth_goes_to_its_own_topic_and_sidecar(tmp_path):
    with FlightLog.open(tmp_path / "s") as log:
        tr = TruthRecord()
        for k in range(5):
            tr.t_s, tr.timestamp_us = k * 0.01, T0_US + 10_000 * k
            tr.dist_p_zup_n = [5.0, 5.0, 5.0 + k]
            tr.arm_phi_zup_nm = [0.0, 0.25 * k, 0.0]
            log.truth(tr)
        log.truth({"t_s": 0.05, "timestamp_us": T0_US + 50_000, "dist_phi_zup_nm": [0.5, 0, 0]})
    assert (tmp_path / "s.truth.csv").exists()
    for ext in ("csv", "ulg"):
        t = read_flight_log(tmp_path / f"s.{ext}").truth
        assert len(t) == 6
        assert t["dist_p_zup_z_n"][:5].tolist() == [5, 6, 7, 8, 9]
        assert t["arm_phi_zup_nm"][:5, 1].tolist() == [0, 0.25, 0.5, 0.75, 1.0]
        assert t["dist_phi_zup_roll_nm"][5] == 0.5 and np.isnan(t["dist_p_zup_x_n"][5])
        assert t["timestamp_us"].tolist() == [T0_US + 10_000 * k for k in range(6)]


@pytest.mark.parametrize("formats, files", [
    (("csv",), {"o.csv", "o.events.csv", "o.meta.json"}),
    (("ulog",), {"o.ulg"}),
])
def test_one_format_alone(tmp_path, formats, files):
    with FlightLog.open(tmp_path / "o", formats=formats) as log:
        log.record({"t_s": 0.0, "timestamp_us": 1, "thrust_norm": 0.5})
    assert {p.name for p in tmp_path.iterdir()} == files
    d = read_flight_log(tmp_path / "o")
    assert d.format == formats[0] and d["thrust_norm"].tolist() == [0.5]


# ---------------------------------------------------------------------------- crash safety
def test_data_reaches_the_disk_while_the_log_is_open(tmp_path):
    """Within one flush interval of record time, without flush() or close()."""
    log = FlightLog.open(tmp_path / "live", flush_interval_s=0.25, start_time_us=T0_US)
    rec, rng = FlightRecord(), np.random.default_rng(0)
    for k in range(150):  # 0.6 s of records at 250 Hz -> at least two hand-offs
        _fill(rng, k, rec)
        log.record(rec)
    try:
        # the last hand-off was at or after record time 0.5 s (k = 125)
        for ext in ("csv", "ulg"):
            assert _poll(lambda ext=ext: len(read_flight_log(tmp_path / f"live.{ext}")) >= 126)
            d = read_flight_log(tmp_path / f"live.{ext}")
            assert not d.complete
            assert d["timestamp_us"].tolist() == [T0_US + 4000 * k for k in range(len(d))]
        log.event("geofence breach", "warning")  # warnings are handed off at once
        assert _poll(lambda: any(e.text == "geofence breach"
                                 for e in read_flight_log(tmp_path / "live.csv").events))
    finally:
        log.close()
    assert read_flight_log(tmp_path / "live.csv").complete
    assert len(read_flight_log(tmp_path / "live.ulg")) == 150


def test_a_ulog_cut_mid_tick_reads_the_complete_ticks(tmp_path):
    rng = np.random.default_rng(5)
    with FlightLog.open(tmp_path / "c", formats=("ulog",)) as log:
        rec = FlightRecord()
        for k in range(40):
            _fill(rng, k, rec)
            log.record(rec)
    raw = (tmp_path / "c.ulg").read_bytes()
    full = read_flight_log(tmp_path / "c.ulg")
    for cut in range(len(raw) - 2_000, len(raw), 37):
        p = tmp_path / f"cut{cut}.ulg"
        p.write_bytes(raw[:cut])
        ULog(str(p))  # pyulog opens it
        d = read_flight_log(p)
        assert 20 <= len(d) <= 40 and not d.complete
        for c in ("timestamp_us", "pos_ned_x_m", "q_ned_w", "overruns", "f_hat_att_zup_yaw_rad_s2"):
            assert np.array_equal(d[c], full[c][: len(d)], equal_nan=True), c


def test_events_from_another_thread_interleave_safely(tmp_path):
    """The watchdog thread may log while the loop thread records."""
    log = FlightLog.open(tmp_path / "t", flush_interval_s=0.01)
    stop = threading.Event()

    def watchdog():
        for i in range(300):
            log.event(f"watchdog {i}", "warning" if i % 10 == 0 else "info")
        stop.set()

    th = threading.Thread(target=watchdog)
    th.start()
    rec, k = FlightRecord(), 0
    while not stop.is_set() or k < 2000:
        rec.t_s, rec.timestamp_us, rec.overruns = k * 0.004, T0_US + 4000 * k, k
        log.record(rec)
        k += 1
    th.join()
    log.close()
    for ext in ("csv", "ulg"):
        d = read_flight_log(tmp_path / f"t.{ext}")
        assert d["overruns"].tolist() == list(range(k))
        assert [e.text for e in d.events] == [f"watchdog {i}" for i in range(300)]


def test_disk_errors_are_kept_for_close():
    disk = _DiskThread(fsync=False)
    fd = os.open("/dev/full", os.O_WRONLY)
    try:
        disk.start()
        disk.submit(fd, b"x" * 100)
        disk.stop()
    finally:
        os.close(fd)
    assert isinstance(disk.error, OSError) and "No space left" in str(disk.error)


# ---------------------------------------------------------------------------- edges
def test_existing_files_are_never_overwritten(tmp_path):
    with FlightLog.open(tmp_path / "a") as log:
        log.record({"t_s": 0.0, "timestamp_us": 1})
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FileExistsError):
        FlightLog.open(tmp_path / "a")
    with pytest.raises(FileExistsError):
        FlightLog.open(tmp_path / "a", formats=("ulog",))
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_a_directory_gets_a_new_stem_each_time(tmp_path):
    a = FlightLog.open(tmp_path)
    b = FlightLog.open(tmp_path)
    a.close()
    b.close()
    assert a.stem != b.stem and a.stem.parent == tmp_path
    assert re.match(r"^flight-\d{8}-\d{6}(-\d+)?$", b.stem.name)
    assert json.loads(a.paths["meta"].read_text())["closed"] is True


def test_meta_that_is_not_json_fails_at_open_and_leaves_no_file(tmp_path):
    with pytest.raises(TypeError, match=r"flight log meta: object .* is not JSON-serialisable"):
        FlightLog.open(tmp_path / "m", meta={"bad": object()})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs, exc, message", [
    ({"formats": ("csv", "hdf5")}, ValueError, r"formats .*expected a non-empty subset"),
    ({"formats": ()}, ValueError, r"expected a non-empty subset"),
    ({"flush_interval_s": 2.0}, ValueError, r"flush_interval_s 2.0: expected 0 < x <= 1 s"),
    ({"params": {"K": "1"}}, TypeError, r"flight log param 'K': expected int or float"),
])
def test_bad_open_arguments_are_named(tmp_path, kwargs, exc, message):
    with pytest.raises(exc, match=message):
        FlightLog.open(tmp_path / "x", **kwargs)


def test_a_missing_directory_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"directory .*nope does not exist"):
        FlightLog.open(tmp_path / "nope" / "f")


def test_misuse_of_the_hot_path_is_named(tmp_path):
    log = FlightLog.open(tmp_path / "u")
    rec = FlightRecord(t_s=0.0, timestamp_us=5)
    rec.values[FLIGHT_SCHEMA.index["overruns"]] = np.nan
    with pytest.raises(ValueError, match=r"integer columns \['overruns'\] are not finite"):
        log.record(rec)
    with pytest.raises(KeyError, match=r"unknown field 'speed'"):
        log.record({"speed": 1.0})
    with pytest.raises(ValueError, match=r"event level 'loud'"):
        log.event("x", "loud")
    log.close()
    log.close()  # idempotent
    with pytest.raises(RuntimeError, match=r"record\(\) after close"):
        log.record(FlightRecord())
    assert len(read_flight_log(tmp_path / "u.csv")) == 0  # the refused records left nothing


# ---------------------------------------------------------------------------- PX4 tools (issue 12.6)
PX4_LOCAL_POSITION_FIELDS = (   # PX4 msg/VehicleLocalPosition.msg (v1.15/v1.16), in order
    "timestamp timestamp_sample xy_valid z_valid v_xy_valid v_z_valid x y z delta_xy[0] "
    "delta_xy[1] xy_reset_counter delta_z z_reset_counter vx vy vz z_deriv delta_vxy[0] "
    "delta_vxy[1] vxy_reset_counter delta_vz vz_reset_counter ax ay az heading heading_var "
    "unaided_heading delta_heading heading_reset_counter heading_good_for_control tilt_var "
    "xy_global z_global ref_timestamp ref_lat ref_lon ref_alt dist_bottom dist_bottom_var "
    "dist_bottom_valid dist_bottom_sensor_bitfield eph epv evh evv dead_reckoning vxy_max "
    "vz_max hagl_min hagl_max").split()


def test_px4_vehicle_status_local_position_infos_and_params(tmp_path):
    rec = FlightRecord(t_s=0.0, timestamp_us=T0_US, pos_ned_m=[1, 2, -3], vel_ned_m_s=[4, 5, 6],
                       euler_ned_rad=[0.0, 0.0, 1.25], pos_age_ms=7.0, nav_state=14,
                       arming_state=2)
    with FlightLog.open(tmp_path / "p", formats=("ulog",), params={"COM_OBL_RC_ACT": 4,
                                                                   "MPC_THR_HOVER": 0.42},
                        info={"ver_hw": "PX4_SITL"}) as log:
        log.record(rec)
        rec.update({"timestamp_us": T0_US + 4000, "pos_ned_m": [np.nan] * 3, "nav_state": 4,
                    "arming_state": 1, "pos_age_ms": np.nan})
        log.record(rec)
    u = ULog(str(tmp_path / "p.ulg"))
    for d in u.data_list:   # PlotJuggler and Flight Review key every topic on it
        assert d.field_data[0].field_name == "timestamp" and \
            d.field_data[0].type_str == "uint64_t", d.name
    lp = u.get_dataset("vehicle_local_position")
    assert [f.field_name for f in lp.field_data] == PX4_LOCAL_POSITION_FIELDS
    assert lp.data["timestamp_sample"].tolist() == [T0_US - 7000, T0_US + 4000]
    assert lp.data["xy_valid"].tolist() == [1, 0] and lp.data["v_xy_valid"].tolist() == [1, 1]
    assert lp.data["z_deriv"].tolist() == [6.0, 6.0]
    assert float(lp.data["heading"][0]) == 1.25 and np.isnan(lp.data["eph"][0])
    vs = u.get_dataset("vehicle_status")
    assert vs.list_value_changes("nav_state") == [(T0_US, 14), (T0_US + 4000, 4)]
    assert vs.data["arming_state"].tolist() == [2, 1]    # ARMING_STATE_ARMED, _DISARMED
    assert vs.data["is_vtol"].tolist() == [0, 0] and vs.data["vehicle_type"].tolist() == [1, 1]
    info = u.msg_info_dict
    assert info["ver_hw"] == "PX4_SITL" and info["sys_name"] == "uam-offboard"
    assert isinstance(info["time_ref_utc"], int) and info["ver_sw_release"] & 0xFF == 0xFF
    assert u.initial_parameters == {"COM_OBL_RC_ACT": 4,
                                    "MPC_THR_HOVER": pytest.approx(0.42, rel=1e-6)}


def test_a_version_2_csv_log_still_reads(tmp_path):
    with FlightLog.open(tmp_path / "old", formats=("csv",)) as log:
        log.record(FlightRecord(t_s=0.0, timestamp_us=T0_US, phase=1))
    path = tmp_path / "old.csv"
    lines = path.read_text().splitlines()
    cols = lines[0].split(",")
    keep = [i for i, c in enumerate(cols) if c not in ("nav_state", "arming_state")]
    path.write_text("\n".join(",".join(line.split(",")[i] for i in keep)
                              for line in lines) + "\n")
    d = read_flight_log(path)
    assert len(d) == 1 and d["nav_state"].tolist() == [0] and d["phase"].tolist() == [1]


def test_flight_setup_round_trips_what_replay_needs(tmp_path):
    from uam_offboard.app.preflight import PreflightPolicy, PreflightReport, assess_params
    from uam_offboard.control import default_config
    from uam_offboard.mission.schema import SafetySpec
    from uam_offboard.model.params import UamParams
    from uam_offboard.records.flightlog import flight_setup_meta
    from uam_offboard.records.reader import flight_setup

    cfg = default_config("smpid", "underactuated")
    vp = UamParams(body_mass_kg=2.1)
    values = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4, "MPC_THR_HOVER": 0.3,
              "THR_MDL_FAC": 0.25}
    pol = PreflightPolicy(hover_thrust_norm=0.35)
    rep = PreflightReport(values, {}, assess_params(values, pol), pol, values)
    meta = {"loop_rate_hz": 200.0, "attitude_lead_s": 0.05, "overrides": {"wind": 2},
            **flight_setup_meta(cfg, vp, SafetySpec(), rep)}
    with FlightLog.open(tmp_path / "f", meta=meta, params=rep.log_params()) as log:
        log.record(FlightRecord(t_s=0.0, timestamp_us=T0_US))
    for suffix in (".csv", ".ulg"):
        s = flight_setup(read_flight_log(tmp_path / f"f{suffix}"))
        assert s.missing == []
        assert s.controller_config == cfg and s.vehicle_params == vp
        assert s.hover_thrust_norm == 0.35 and s.hover_thrust_source == "--hover-thrust"
        assert s.thr_mdl_fac == 0.25
        assert s.thrust_norm_limits == (SafetySpec().thrust_min_norm,
                                        SafetySpec().thrust_max_norm)
        assert s.loop_rate_hz == 200.0 and s.attitude_lead_s == 0.05
        assert s.overrides == {"wind": 2} and s.vehicle_parameters["COM_OBL_RC_ACT"] == 4
    # the same, added after open (a driver that builds the controller after the log opens)
    with FlightLog.open(tmp_path / "late", meta={"loop_rate_hz": 200.0,
                                                 "attitude_lead_s": 0.05}) as log:
        log.record(FlightRecord(t_s=0.0, timestamp_us=T0_US))
        log.add_meta(flight_setup_meta(cfg, vp, SafetySpec(), rep))
        log.record(FlightRecord(t_s=0.004, timestamp_us=T0_US + 4000))
    for suffix in (".csv", ".ulg"):
        d = read_flight_log(tmp_path / f"late{suffix}")
        s = flight_setup(d)
        assert s.missing == [] and s.controller_config == cfg and s.vehicle_params == vp
        assert d.meta["loop_rate_hz"] == 200.0 and len(d) == 2
    bare = tmp_path / "bare"
    with FlightLog.open(bare) as log:
        log.record(FlightRecord(t_s=0.0, timestamp_us=T0_US))
    assert "controller_config" in flight_setup(read_flight_log(bare)).missing


# ---------------------------------------------------------------------------- faults (issue 11.6)
def _writer_failing_on(suffix_fd: dict, exc_errno: int = 5):
    """os.write, except on the fd registered in ``suffix_fd['fd']`` once armed."""
    def write(fd, view):
        if suffix_fd.get("armed") and fd == suffix_fd.get("fd"):
            raise OSError(exc_errno, os.strerror(exc_errno))
        return os.write(fd, view)
    return write


def test_a_write_error_sets_fault_at_once_and_the_log_goes_on(tmp_path):
    target: dict = {}
    log = FlightLog.open(tmp_path / "f", io_write=_writer_failing_on(target),
                         flush_interval_s=0.1)
    target["fd"] = next(f.fd for f in log._files if f.path.suffix == ".ulg")
    rec = log.new_record()
    rng = np.random.default_rng(1)
    for k in range(50):
        _fill(rng, k, rec)
        log.record(rec)
    log.flush()
    assert log._disk.barrier() and log.fault is None    # 50 ticks on disk, no fault
    target["armed"] = True
    k = 50
    while log.fault is None:            # the disk thread sets it; records never raise
        _fill(rng, k, rec)
        rec.timestamp_us = T0_US + 4000 * k
        log.record(rec)
        k += 1
        time.sleep(0.002)
        assert k < 5000, "no fault after 10 s of records"
    fault = log.fault
    assert "\n" not in fault and fault.startswith("write error on f.ulg:")
    assert "Input/output error (errno 5)" in fault
    for j in range(k, k + 50):
        _fill(rng, j, rec)
        log.record(rec)
    log.event("still logging", "warning")
    with pytest.raises(OSError):        # the documented default still raises ...
        log.close()
    d_csv = read_flight_log(tmp_path / "f.csv")
    assert len(d_csv) == k + 50 and d_csv.complete   # the CSV is whole
    assert d_csv.events[-1].text == "still logging"
    d_ulg = read_flight_log(tmp_path / "f.ulg")      # the ULog: readable, cut, incomplete
    assert 50 <= len(d_ulg) < k + 50 and not d_ulg.complete
    assert log.io_stats["lost_chunks"] >= 1


def test_close_without_raising_keeps_the_fault(tmp_path):
    target: dict = {"armed": True}
    log = FlightLog.open(tmp_path / "g", io_write=_writer_failing_on(target))
    target["fd"] = next(f.fd for f in log._files if f.path.suffix == ".csv")
    log.record(FlightRecord(t_s=0.0, timestamp_us=T0_US))
    log.close(raise_error=False)
    assert log.fault.startswith("write error on g.csv")


def test_the_io_queue_is_bounded_and_never_blocks_the_caller(tmp_path):
    gate = threading.Event()

    def stuck_write(fd, view):          # a disk that hangs (NFS, a dying SD card)
        gate.wait()
        return os.write(fd, view)

    # the header write at open waits for the disk: open first, then make the disk hang
    log = FlightLog.open(tmp_path / "q", io_queue_max_bytes=1 << 16, flush_interval_s=0.05,
                         fsync=False)
    log._disk._write = stuck_write
    rec = log.new_record()
    rng = np.random.default_rng(2)
    for k in range(2000):               # ~3 MB of CSV + ULog against a 64 KiB bound
        _fill(rng, k, rec)
        log.record(rec)
    st = log.io_stats
    assert st["pending_bytes"] <= 1 << 16 and st["dropped_chunks"] > 0
    assert log.fault.startswith("log I/O queue full")
    gate.set()
    log.close(raise_error=False)
    d = read_flight_log(tmp_path / "q.csv")     # whole lines only: readable, with a gap
    assert 0 < len(d) < 2000
    assert np.all(np.diff(d["timestamp_us"]) > 0)
    u = read_flight_log(tmp_path / "q.ulg")
    assert 0 < len(u) < 2000


def _tmpfs(path: Path, size: str) -> bool:
    import subprocess

    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def test_a_real_full_filesystem_mid_log(tmp_path):
    import subprocess

    mnt = tmp_path / "tiny"
    if not _tmpfs(mnt, "256k"):
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        log = FlightLog.open(mnt / "f", flush_interval_s=0.1)
        rec = log.new_record()
        rng = np.random.default_rng(3)
        k = 0
        while log.fault is None:
            _fill(rng, k, rec)
            log.record(rec)
            k += 1
            if k % 25 == 0:
                time.sleep(0.01)
            assert k < 20000, "the 256 KiB tmpfs never filled"
        assert "No space left on device (errno 28)" in log.fault
        log.close(raise_error=False)    # the meta rewrite fails too: kept, not raised
        assert log.fault is not None
        reads = [read_flight_log(mnt / f"f{sfx}") for sfx in (".csv", ".ulg")]
        assert all(len(d) > 0 for d in reads)            # both readable up to the fault
        assert any(len(d) < k or not d.complete for d in reads)   # the one that failed is cut
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_csv_rows_are_formatted_by_the_disk_thread_byte_for_byte_as_csvwriter(tmp_path,
                                                                              monkeypatch):
    """The control loop keeps the row; the disk thread formats it (issue 14 item 6). The
    file is exactly what CsvWriter writes from the same rows, and the ULog packing (which
    extends its row in place) does not leak into the CSV."""
    import io

    from uam_offboard.records import flightlog as FL
    from uam_offboard.records.csvlog import CsvWriter

    threads = []
    render = FL._RowChunk.render
    monkeypatch.setattr(FL._RowChunk, "render",
                        lambda self: (threads.append(threading.current_thread().name),
                                      render(self))[1])
    rng = np.random.default_rng(5)
    rows = []
    with FlightLog.open(tmp_path / "f", start_time_us=T0_US, flush_interval_s=0.1) as log:
        rec = log.new_record()
        for k in range(400):
            _fill(rng, k, rec)
            log.record(rec)
            v = rec.values.tolist()
            for i in FLIGHT_SCHEMA.int_index:
                v[i] = int(v[i])
            rows.append(v)
            if k == 210:
                assert log._csv._n, "rows wait unformatted for the flush"
        truth = TruthRecord()
        truth.values[:] = rng.standard_normal(len(TRUTH_SCHEMA))
        truth.timestamp_us = T0_US + 5
        log.truth(truth)
    buf = io.BytesIO()
    ref = CsvWriter(buf, FLIGHT_SCHEMA.columns)
    for v in rows:
        ref.write_row(v)
    ref.flush()
    assert (tmp_path / "f.csv").read_bytes() == buf.getvalue()
    assert threads and set(threads) == {"uam-flightlog-io"}
    assert len(read_flight_log(tmp_path / "f.csv").truth) == 1


def test_one_struct_packs_a_rows_ulog_messages_as_one_write_per_topic(tmp_path):
    """FlightLog packs a row's ULog messages of every topic with one struct
    (UlogWriter.packed_struct / write_packed): the bytes are those of one UlogWriter.write
    per topic."""
    rng = np.random.default_rng(9)
    with FlightLog.open(tmp_path / "f", formats=("ulog",), start_time_us=T0_US) as log:
        rec = log.new_record()
        for k in (3, 8):
            _fill(rng, k, rec)
            rec.pos_age_ms = 2.5 if k == 3 else float("nan")   # both "@sample_us" branches
            vals = rec.values.tolist()
            for i in FLIGHT_SCHEMA.int_index:
                vals[i] = int(vals[i])
            ts = vals[FLIGHT_SCHEMA.index["timestamp_us"]]
            plan, w = log._plan, log._ulog
            w.start_data()
            n0 = len(w._buf)
            plan.write(w, ts, vals)            # extends vals in place
            packed = bytes(w._buf[n0:])
            n1 = len(w._buf)
            for handle, getter in plan.items:
                w.write(handle, ts, getter(vals))
            assert bytes(w._buf[n1:]) == packed
            assert len(packed) == sum(h.payload_size + 5 for h, _ in plan.items)  # hdr, id


def _hostile_block(schema, rows: int, seed: int) -> np.ndarray:
    """Rows as a flight writes them, with every value a float field can carry (NaN of
    both signs, infinities, signed zeros, subnormals, float32's edge) in ~20 % of cells."""
    rng = np.random.default_rng(seed)
    n = len(schema)
    block = rng.standard_normal((rows, n)) * rng.choice([1e-3, 1.0, 1e3], size=(rows, n))
    special = np.array([np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-310, 3.4e38, -1e-45])
    mask = rng.random((rows, n)) < 0.2
    block[mask] = rng.choice(special, size=int(mask.sum()))
    ints = list(schema.int_index)
    block[:, ints] = rng.integers(0, 3, size=(rows, len(ints))) + 0.75 * rng.random(
        (rows, len(ints)))                          # int() truncates: 2.6 -> 2
    block[:, schema.index["timestamp_us"]] = T0_US + 4000.0 * np.arange(rows) + 0.5
    if "pos_age_ms" in schema.index:                # "@sample_us": both branches, and 0
        age = rng.random(rows) * 5.0
        age[:6] = [np.nan, -1.0, 0.0, -0.0, np.inf, 2.5]
        block[:, schema.index["pos_age_ms"]] = age
    return block


@pytest.mark.parametrize("which", ["flight", "truth"])
def test_a_block_of_ulog_rows_packs_to_the_bytes_of_packing_it_row_by_row(tmp_path, which):
    """The disk thread packs a block of rows a field at a time (_Plan.pack_block): the same
    bytes as _Plan.pack row by row, for every value a row can hold."""
    from uam_offboard.records import flightlog as FL

    schema = FLIGHT_SCHEMA if which == "flight" else TRUTH_SCHEMA
    with FlightLog.open(tmp_path / "f", formats=("ulog",), start_time_us=T0_US) as log:
        plan = log._plan if which == "flight" else log._truth_plan
        assert plan._vector is not None                   # the block path serves this plan
        for seed in range(3):
            block = _hostile_block(schema, 300, seed)
            rows = FL._UlogRows(plan, block, tuple(schema.int_index),
                                schema.index["timestamp_us"])
            by_block = plan.pack_block(block)
            keep, plan._vector = plan._vector, None         # the row-by-row path
            try:
                by_row = rows.render()
            finally:
                plan._vector = keep
            assert by_block is not None and len(by_block) == 300 * plan.row_bytes
            assert by_block == by_row


def test_a_block_the_struct_would_refuse_is_packed_row_by_row_and_refused(tmp_path):
    """Where struct.pack refuses a value (an integer column out of its field's range, a
    float beyond float32's, a non-finite integer), the block path steps aside (None) and
    the row path refuses it as before: the log's fault, not a silently wrapped number."""
    import struct

    from uam_offboard.records import flightlog as FL

    with FlightLog.open(tmp_path / "f", formats=("ulog",), start_time_us=T0_US) as log:
        plan = log._plan
        ts = FLIGHT_SCHEMA.index["timestamp_us"]
        fed = [(c, int(src)) for c, _, srcs, *_ in plan._vector[0] for src in srcs
               if src < len(FLIGHT_SCHEMA)]                 # (code, schema column)
        byte_col = next(src for c, src in fed if c == "B")
        float_col = next(src for c, src in fed if c == "f"
                         and src not in FLIGHT_SCHEMA.int_index)
        for col, value, error in ((byte_col, 300.0, struct.error),
                                  (float_col, 1e39, OverflowError),
                                  (byte_col, float("nan"), ValueError)):
            block = _hostile_block(FLIGHT_SCHEMA, 20, 7)
            block[11, col] = value
            assert plan.pack_block(block) is None
            with pytest.raises(error):
                FL._UlogRows(plan, block, tuple(FLIGHT_SCHEMA.int_index), ts).render()


def _interleaved_log(path, seed: int) -> None:
    """Rows with the sim's truth (every 25 rows), texts and a mid-flush-interval close."""
    rng = np.random.default_rng(seed)
    with FlightLog.open(path, formats=("ulog",), start_time_us=T0_US,
                        flush_interval_s=0.3) as log:
        rec = log.new_record()
        truth = TruthRecord()
        for k in range(700):                 # > one 512-row block, several flushes
            _fill(rng, k, rec)
            log.record(rec)
            if k % 25 == 7:
                truth.values[:] = rng.standard_normal(len(TRUTH_SCHEMA))
                truth.timestamp_us = rec.timestamp_us + 1
                log.truth(truth)
            if k % 90 == 3:
                log.event(f"text {k}", "info")


def test_bytes_written_between_rows_are_spliced_in_where_they_came(tmp_path, monkeypatch):
    """A truth sample or a text written while the ULog's block holds rows stays with the
    block at its row (_DeferredUlog inserts), so a flush's rows are packed as one block:
    the file is byte for byte the one cutting the block at every such write (as before)
    and packing row by row gives."""
    from uam_offboard.records import flightlog as FL

    _interleaved_log(tmp_path / "new", 4)

    def write_cutting(self, chunk):               # the block cut at every write
        self.cut()
        self._pieces.append(chunk)
        self._bytes += len(chunk)
        return len(chunk)

    monkeypatch.setattr(FL._DeferredUlog, "write", write_cutting)
    monkeypatch.setattr(FL._Plan, "pack_block", lambda self, block: None)
    _interleaved_log(tmp_path / "old", 4)
    new, old = (tmp_path / "new.ulg").read_bytes(), (tmp_path / "old.ulg").read_bytes()
    assert len(new) > 700 * 500 and new == old
    assert len(read_flight_log(tmp_path / "new.ulg").truth) == 28
