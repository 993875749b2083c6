"""The compiled CSV formatter (records/floatfmt.py) against Python's own ``repr``: every
value a double can be, byte for byte, and the log's CSV through it."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from uam_offboard.records.floatfmt import format_rows, format_rows_py


def _same(values) -> None:
    col = np.asarray(values, dtype=float).reshape(-1, 1)
    got = format_rows(col, np.array([False])).decode().splitlines()
    want = [repr(float(x)) for x in col[:, 0]]
    bad = [(w, g) for w, g in zip(want, got, strict=True) if w != g]
    assert not bad, f"{len(bad)} differ, e.g. (repr, ours) {bad[:5]}"


def test_the_special_values_and_the_notation_boundaries():
    # repr: fixed notation for -4 < decimal point <= 16, ".0" after an integral value,
    # two exponent digits at least, "nan" without a sign
    _same([math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.5, 0.1, 1 / 3,
           1e-4, 1e-5, 0.00012, 0.000012, 1e15, 1e16, 9999999999999998.0, 1.2345e16,
           123456789012345678.0, 1e22, 1e23, 1e100, 1e-100, 5e-324, 2.2250738585072014e-308,
           2.225073858507201e-308, 1.7976931348623157e308, 2.0 ** 53, 2.0 ** 53 + 2])


def test_every_power_of_two_and_of_ten_and_their_neighbours():
    p2 = [2.0 ** e for e in range(-1074, 1024)]
    p10 = [float(f"1e{e}") for e in range(-323, 309)]
    _same(p2 + [-x for x in p2])
    _same(p10 + [math.nextafter(x, 0.0) for x in p10] + [math.nextafter(x, math.inf)
                                                         for x in p10[:-1]])


def test_every_exponent_with_an_empty_mantissa_and_subnormals():
    # a zero mantissa has an asymmetric rounding interval (Ryu's mm_shift)
    _same((np.arange(1, 2047, dtype=np.int64) << 52).view(np.float64))
    rng = np.random.default_rng(3)
    _same(rng.integers(1, 2 ** 52, size=20000, dtype=np.int64).view(np.float64))


@pytest.mark.parametrize("seed", range(3))
def test_random_bit_patterns_of_every_exponent(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 2 ** 64, size=200_000, dtype=np.uint64).view(np.float64)
    _same(x[np.isfinite(x)])


def test_values_as_a_flight_has_them():
    rng = np.random.default_rng(8)
    _same(rng.standard_normal(50_000) * rng.choice([1e-6, 1e-3, 1.0, 1e3, 5e10], 50_000))
    _same(np.float32(rng.standard_normal(50_000)).astype(float))     # MAVLink's floats
    _same(np.round(rng.standard_normal(50_000) * 1000.0, 3))
    _same([float(i) for i in range(-3000, 3000)])


def test_integer_columns_are_int_of_the_value():
    rng = np.random.default_rng(2)
    block = rng.standard_normal((500, 4)) * 1e6
    block[:, 1] = np.trunc(block[:, 1])
    block[:8, 2] = [0.0, -0.0, -0.5, 0.9, -1e15, 2.0 ** 62, -(2.0 ** 62), 7.99]
    is_int = np.array([False, True, True, False])
    assert format_rows(block, is_int) == format_rows_py(block, is_int)
    assert format_rows(block[:3], is_int).count(b"\n") == 3


def test_a_mismatched_mask_is_refused():
    with pytest.raises(ValueError, match="do not match"):
        format_rows(np.zeros((2, 3)), np.zeros(2, dtype=bool))


def test_the_log_falls_back_to_python_for_an_integer_beyond_int64(tmp_path):
    """An integer column the compiled path cannot hold (|x| >= 2**63: Python's int has no
    bound) is formatted by ``%`` row by row: the bytes CsvWriter writes."""
    from uam_offboard.records import flightlog as FL
    from uam_offboard.records.csvlog import CsvWriter

    cols = ["a", "n", "b"]
    rows = np.array([[0.5, 3.0, -0.0], [1e-7, 2.0 ** 70, math.nan], [2.5, -4.0, 1e300]])
    chunk = FL._RowChunk(rows, (1,), 60)
    buf = io.BytesIO()
    ref = CsvWriter(buf, cols)
    for r in rows.tolist():
        ref.write_row([r[0], int(r[1]), r[2]])
    ref.flush()
    assert buf.getvalue() == b"a,n,b\n" + chunk.render()
    assert b"1180591620717411303424" in chunk.render()
