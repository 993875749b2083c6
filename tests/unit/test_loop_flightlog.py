"""FlightLog.record keeps the row; the disk thread packs its ULog messages (issue 14 item 6:
the loop thread's per-tick record). The ULog file is byte for byte what packing every row at
record time wrote, with truth samples, logged texts, sync marks and full blocks between the
rows; a row with a non-finite integer column is refused and nothing of it is kept."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from uam_offboard.records import flightlog as FL
from uam_offboard.records.flightlog import (
    FLIGHT_SCHEMA,
    TRUTH_SCHEMA,
    Flag,
    FlightLog,
    Phase,
    TruthRecord,
)
from uam_offboard.records.reader import read_flight_log

T0_US = 2_000_000


class _PackAtRecord(FlightLog):
    """The previous record path: every row's messages packed into the writer at once."""

    def _record(self, rec):
        vals = rec.values.tolist()
        for i in self._int_idx:
            vals[i] = int(vals[i])
        ts = vals[self._ts_idx]
        if self._csv is not None:
            self._csv.write_values(rec.values)
        if self._ulog is not None:
            self._plan.write(self._ulog, ts, vals)
        self.records += 1
        self._last_t = (vals[0], ts)
        if ts >= self._next_flush_us:
            self._flush()
            self._next_flush_us = ts + self._interval_us


def _fly(cls, stem, *, rows: int, formats=("csv", "ulog")) -> None:
    rng = np.random.default_rng(14)
    with cls.open(stem, formats=formats, start_time_us=T0_US, flush_interval_s=0.3,
                  meta={"mission": "m"}) as log:
        rec, truth = log.new_record(), TruthRecord()
        for k in range(rows):
            rec.values[:] = rng.standard_normal(len(FLIGHT_SCHEMA))
            rec.t_s, rec.timestamp_us = k * 0.004, T0_US + 4000 * k
            rec.overruns, rec.phase = k // 7, Phase.TRACKING if k > 9 else Phase.TAKEOFF
            rec.flags, rec.ctrl_valid = Flag.ARMED | Flag.OFFBOARD, k % 2
            rec.nav_state, rec.arming_state = 14, 2
            rec.pos_age_ms = 2.5 if k % 3 else math.nan      # both "@sample_us" branches
            log.record(rec)
            if k % 25 == 3:                                  # the truth at 10 Hz
                truth.values[:] = rng.standard_normal(len(TRUTH_SCHEMA))
                truth.t_s, truth.timestamp_us = k * 0.004, T0_US + 4000 * k + 7
                log.truth(truth)
            if k in (40, 41, 300, 777):                      # texts; a warning flushes
                log.event(f"event {k}", "warning" if k == 300 else "info")


@pytest.mark.parametrize("formats", [("csv", "ulog"), ("ulog",)])
def test_the_ulog_is_byte_for_byte_what_packing_at_record_time_wrote(tmp_path, formats):
    """1,200 rows (two full 512-row blocks, flushes every 0.3 s of record time), truth
    samples, texts and a warning's flush between them."""
    _fly(_PackAtRecord, tmp_path / "before", rows=1200, formats=formats)
    _fly(FlightLog, tmp_path / "after", rows=1200, formats=formats)
    before = (tmp_path / "before.ulg").read_bytes()
    assert (tmp_path / "after.ulg").read_bytes() == before
    d = read_flight_log(tmp_path / "after.ulg")
    assert len(d) == 1200 and d.complete
    assert np.all(np.diff(d["timestamp_us"]) == 4000)
    if "csv" in formats:
        assert (tmp_path / "after.csv").read_bytes() == (tmp_path / "before.csv").read_bytes()


def test_the_rows_ulog_messages_are_packed_on_the_disk_thread(tmp_path, monkeypatch):
    names = []           # the threads that packed rows (a block at once, or row by row)
    pack, pack_block = FL._Plan.pack, FL._Plan.pack_block
    monkeypatch.setattr(FL._Plan, "pack", lambda self, ts, vals: (
        names.append(threading.current_thread().name), pack(self, ts, vals))[1])
    monkeypatch.setattr(FL._Plan, "pack_block", lambda self, block: (
        names.append(threading.current_thread().name), pack_block(self, block))[1])
    with FlightLog.open(tmp_path / "p", formats=("ulog",), start_time_us=T0_US,
                        flush_interval_s=0.1) as log:
        rec = log.new_record()
        for k in range(100):
            rec.t_s, rec.timestamp_us, rec.phase = k * 0.004, T0_US + 4000 * k, Phase.TRACKING
            rec.nav_state, rec.arming_state = 14, 2
            log.record(rec)
            assert threading.current_thread().name not in names
    assert names and set(names) == {"uam-flightlog-io"}
    assert len(read_flight_log(tmp_path / "p.ulg")) == 100


def test_a_non_finite_integer_column_is_refused_and_nothing_of_the_row_is_kept(tmp_path):
    with FlightLog.open(tmp_path / "n", start_time_us=T0_US) as log:
        rec = log.new_record()
        rec.t_s, rec.timestamp_us, rec.nav_state, rec.arming_state = 0.0, T0_US, 14, 2
        log.record(rec)
        rec.values[FLIGHT_SCHEMA.index["phase"]] = math.nan
        rec.values[FLIGHT_SCHEMA.index["flags"]] = math.inf
        with pytest.raises(ValueError, match=r"integer columns \['phase', 'flags'\]"):
            log.record(rec)
        assert log.records == 1
        rec.phase, rec.flags, rec.timestamp_us = Phase.TRACKING, 0, T0_US + 4000
        log.record(rec)
    for suffix in ("csv", "ulg"):
        d = read_flight_log(tmp_path / f"n.{suffix}")
        assert list(d["timestamp_us"]) == [T0_US, T0_US + 4000], suffix
