"""The numeric CSV log: exact round trip, a file cut mid-line, clear errors."""

from __future__ import annotations

import io

import numpy as np
import pytest

from uam_offboard.records.csvlog import CsvWriter, read_csv_log


def _write(path, columns, rows):
    with CsvWriter(path, columns) as w:
        for r in rows:
            w.write_row(r)


def test_header_row_then_exact_float64_values(tmp_path):
    rng = np.random.default_rng(3)
    data = rng.standard_normal((200, 5)) * np.array([1e-9, 1.0, 1e3, 1e12, 1.0])
    data[7, 1] = np.nan
    data[8, 2] = np.inf
    data[9, 3] = -0.0
    cols = ["t_s", "pos_ned_x_m", "vel_ned_x_m_s", "big", "thrust_norm"]
    p = tmp_path / "a.csv"
    _write(p, cols, data.tolist())
    assert p.read_text().splitlines()[0] == ",".join(cols)
    tab = read_csv_log(p)
    assert tab.columns == tuple(cols)
    assert not tab.truncated and tab.bad_lines == 0
    # bit-exact, NaN and the sign of zero included
    assert np.array_equal(tab.data.view(np.uint64), data.view(np.uint64))


def test_integers_are_written_as_integers(tmp_path):
    p = tmp_path / "i.csv"
    _write(p, ["timestamp_us", "x"], [[1_700_000_000_123_456, 0.5], [2**53, 1.0]])
    assert p.read_text().splitlines()[1:] == ["1700000000123456,0.5", "9007199254740992,1.0"]


def test_a_file_cut_mid_line_drops_only_the_partial_line(tmp_path):
    p = tmp_path / "c.csv"
    rows = [[k * 0.004, float(k), k / 7] for k in range(20)]
    _write(p, ["t_s", "k", "x"], rows)
    raw = p.read_bytes()
    last_nl = raw.rfind(b"\n", 0, len(raw) - 1)
    for cut in range(last_nl + 2, len(raw)):  # every cut inside the last line
        q = tmp_path / f"cut{cut}.csv"
        q.write_bytes(raw[:cut])
        tab = read_csv_log(q)
        assert tab.truncated
        assert tab.data.shape == (19, 3)
        assert np.array_equal(tab.data, np.array(rows[:19]))
    q = tmp_path / "whole.csv"
    q.write_bytes(raw)
    assert read_csv_log(q).data.shape == (20, 3) and not read_csv_log(q).truncated


def test_a_bad_line_is_skipped_and_counted(tmp_path):
    p = tmp_path / "b.csv"
    p.write_text("t_s,x\n0.0,1.0\n0.1,oops\n0.2\n0.3,4.0\n")
    tab = read_csv_log(p)
    assert tab.bad_lines == 2
    assert tab.data.tolist() == [[0.0, 1.0], [0.3, 4.0]]
    assert tab.column("x").tolist() == [1.0, 4.0]
    with pytest.raises(KeyError, match=r"no column 'y'"):
        tab.column("y")


def test_an_empty_log_has_zero_rows(tmp_path):
    p = tmp_path / "e.csv"
    _write(p, ["t_s", "x"], [])
    tab = read_csv_log(p)
    assert tab.data.shape == (0, 2) and not tab.truncated


def test_not_a_csv_log_is_named(tmp_path):
    p = tmp_path / "n.csv"
    p.write_bytes(b"t_s,x")  # no complete header line
    with pytest.raises(ValueError, match=r"n\.csv: not a CSV log"):
        read_csv_log(p)
    p.write_text("1 2 3\n4\n")
    with pytest.raises(ValueError, match=r"n\.csv: first line is not a header"):
        read_csv_log(p)


def test_bad_columns_and_rows_are_refused():
    with pytest.raises(ValueError, match=r"CSV column name 'a,b'"):
        CsvWriter(io.BytesIO(), ["a,b"])
    with pytest.raises(ValueError, match=r"CSV column names repeated: \['x'\]"):
        CsvWriter(io.BytesIO(), ["x", "x"])
    w = CsvWriter(io.BytesIO(), ["x", "y"])
    with pytest.raises(ValueError, match=r"CSV row has 1 values, expected 2"):
        w.write_row([1.0])


def test_bytes_reach_the_target_only_on_flush():
    out = io.BytesIO()
    w = CsvWriter(out, ["x"])
    w.write_row([1.0])
    assert out.getvalue() == b""
    w.flush()
    assert out.getvalue() == b"x\n1.0\n"


def test_an_existing_file_is_never_overwritten(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("precious\n")
    with pytest.raises(FileExistsError):
        CsvWriter(p, ["x"])
    assert p.read_text() == "precious\n"
