"""read_flight_log: finding the file, refusing what is not a flight log, naming why."""

from __future__ import annotations

import numpy as np
import pytest

from uam_offboard.records.csvlog import CsvWriter
from uam_offboard.records.flightlog import FlightLog, FlightRecord
from uam_offboard.records.reader import read_flight_log
from uam_offboard.records.ulog import UlogWriter


def _log(stem, formats=("csv", "ulog"), n=3):
    with FlightLog.open(stem, formats=formats, start_time_us=10) as log:
        rec = FlightRecord()
        for k in range(n):
            rec.t_s, rec.timestamp_us, rec.thrust_n = k * 0.01, 10 + 10_000 * k, 10.0 + k
            log.record(rec)


def test_a_stem_prefers_the_exact_csv_then_the_ulog(tmp_path):
    _log(tmp_path / "both")
    _log(tmp_path / "only", formats=("ulog",))
    assert read_flight_log(tmp_path / "both").format == "csv"
    assert read_flight_log(tmp_path / "only").format == "ulog"
    assert read_flight_log(tmp_path / "only.ulg")["thrust_n"].tolist() == [10.0, 11.0, 12.0]
    with pytest.raises(FileNotFoundError, match=r"no flight log .*none \(looked for none\.csv "
                                                r"and none\.ulg\)"):
        read_flight_log(tmp_path / "none")


def test_groups_columns_and_keys(tmp_path):
    _log(tmp_path / "g")
    d = read_flight_log(tmp_path / "g.csv")
    assert d["tau_p_zup_n"].shape == (3, 3) and np.isnan(d["tau_p_zup_n"]).all()
    assert d.t_s.tolist() == [0.0, 0.01, 0.02]
    assert "pos_ned_m" in d and "pos_ned_x_m" in d and "nope" not in d
    assert d.records.keys()[:3] == ["t_s", "timestamp_us", "pos_ned_m"]
    with pytest.raises(KeyError, match=r"no column or group 'pos_m' in the flight log; groups: "
                                       r"t_s, timestamp_us, pos_ned_m"):
        d["pos_m"]


def test_a_sidecar_is_not_a_flight_log(tmp_path):
    _log(tmp_path / "s")
    with pytest.raises(ValueError, match=r"s\.events\.csv: this is a sidecar of a flight log"):
        read_flight_log(tmp_path / "s.events.csv")


def test_a_foreign_csv_is_refused_with_the_missing_columns(tmp_path):
    p = tmp_path / "other.csv"
    with CsvWriter(p, ["t_s", "x"]) as w:
        w.write_row([0.0, 1.0])
    with pytest.raises(ValueError, match=r"other\.csv: not a uam-offboard flight log: missing "
                                         r"columns \['timestamp_us', 'pos_ned_x_m'"):
        read_flight_log(p)


def test_a_foreign_ulog_is_refused(tmp_path):
    p = tmp_path / "px4.ulg"
    with UlogWriter(p) as w:
        w.write(w.add_topic("vehicle_attitude", [("float[4]", "q")]), 1, [1.0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"px4\.ulg: not a uam-offboard flight log"):
        read_flight_log(p)
    q = tmp_path / "junk.ulg"
    q.write_bytes(b"not a ulog at all, just text\n")
    with pytest.raises(ValueError, match=r"junk\.ulg: not a ULog file"):
        read_flight_log(q)


def test_a_log_with_no_ticks_reads_as_empty(tmp_path):
    _log(tmp_path / "e", n=0)
    for ext in ("csv", "ulg"):
        d = read_flight_log(tmp_path / f"e.{ext}")
        assert len(d) == 0 and d.complete
        assert d["pos_ned_m"].shape == (0, 3)


def test_a_bad_meta_sidecar_is_named(tmp_path):
    _log(tmp_path / "m", formats=("csv",))
    (tmp_path / "m.meta.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"m\.meta\.json: not valid JSON"):
        read_flight_log(tmp_path / "m.csv")
