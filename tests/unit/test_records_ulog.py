"""The ULog writer, checked against pyulog (the reader PX4's own tools use)."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from pyulog import ULog

from uam_offboard.records.ulog import SYNC_MAGIC, ULOG_MAGIC, UlogWriter

INT_LIMITS = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}


def _read(buf: io.BytesIO) -> ULog:
    return ULog(io.BytesIO(buf.getvalue()))  # pyulog closes the file it reads


def test_header_is_the_spec_magic_version_and_start_time():
    buf = io.BytesIO()
    UlogWriter(buf, start_time_us=123_456_789).close()
    raw = buf.getvalue()
    assert raw[:7] == ULOG_MAGIC == b"ULog\x01\x12\x35"
    assert raw[7] == 1
    assert struct.unpack("<Q", raw[8:16])[0] == 123_456_789
    # the flag-bits message comes first: size 40, type 'B', all zero
    assert raw[16:19] == struct.pack("<HB", 40, ord("B")) and raw[19:59] == bytes(40)
    u = _read(buf)
    assert u.start_timestamp == 123_456_789
    assert not u.file_corruption


def test_every_field_type_round_trips_bit_exactly():
    rng = np.random.default_rng(7)
    f32 = rng.standard_normal((50, 4)).astype(np.float32)
    f32[3, 1] = np.nan
    f32[4, 2] = -0.0
    f32[5, 0] = np.float32(np.inf)
    f64 = rng.standard_normal(50) * 1e6
    ints = {t: rng.integers(lo, hi, size=50, endpoint=True, dtype=np.dtype(t[:-2]))
            for t, (lo, hi) in INT_LIMITS.items()}
    for t, (lo, hi) in INT_LIMITS.items():  # the extremes of every type
        ints[t][0], ints[t][1] = lo, hi
    buf = io.BytesIO()
    with UlogWriter(buf, 1000) as w:
        fields = [("float[4]", "q"), ("double", "t_s")] + [(t, "v_" + t[:-2]) for t in INT_LIMITS]
        fields += [("bool", "valid"), ("char[6]", "tag")]
        h = w.add_topic("test_types", fields)
        assert h.n_values == 4 + 1 + len(INT_LIMITS) + 2
        for k in range(50):
            vals = [float(x) for x in f32[k]] + [float(f64[k])]
            vals += [int(ints[t][k]) for t in INT_LIMITS] + [k % 3 == 0, b"abc%03d" % k]
            w.write(h, 1000 + 10 * k, vals)
    u = _read(buf)
    d = u.get_dataset("test_types").data
    assert d["timestamp"].tolist() == [1000 + 10 * k for k in range(50)]
    for i in range(4):
        got = d[f"q[{i}]"]
        assert got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), f32[:, i].view(np.uint32))
    assert np.array_equal(d["t_s"].view(np.uint64), f64.view(np.uint64))
    for t in INT_LIMITS:
        assert np.array_equal(d["v_" + t[:-2]], ints[t]), t
    assert d["valid"].tolist() == [int(k % 3 == 0) for k in range(50)]
    tags = np.column_stack([d[f"tag[{i}]"] for i in range(6)]).astype(np.uint8)
    assert [bytes(row) for row in tags] == [b"abc%03d" % k for k in range(50)]
    fmt = u.message_formats["test_types"]
    assert fmt.fields[0] == ("uint64_t", 0, "timestamp")
    assert fmt.fields[1] == ("float", 4, "q")
    assert fmt.fields[-1] == ("char", 6, "tag")


def test_info_params_logged_text_sync_and_dropout():
    long_text = "".join(chr(65 + k % 26) for k in range(150_000))  # > one message: 'M' parts
    buf = io.BytesIO()
    with UlogWriter(buf, 0) as w:
        w.info("sys_name", "uam-offboard")
        w.info("ver_sw", "0.1.0")
        w.info("n_int", 42)
        w.info("n_big", 2**40)
        w.info("x_double", 0.1)
        w.info("flag", True)
        w.info("mission_text", long_text)
        w.param("MPC_THR_HOVER", 0.5)
        w.param("UAM_RATE", 250)
        h = w.add_topic("uam_loop", [("float", "x")])
        w.write(h, 5_000, [1.0])
        w.log("warning", "geofence: hold", 5_000)
        w.log(7, "debug text", 6_000)
        w.log("info", "tagged", 6_500, tag=12)
        w.sync()
        w.dropout(70_000)  # clamped to uint16
        w.write(h, 7_000, [2.0])
        w.param("UAM_RATE", 100)  # a change in the data section
        w.info("uam_log_closed", True)
    raw = buf.getvalue()
    u = _read(buf)
    info = u.msg_info_dict
    assert info["sys_name"] == "uam-offboard" and info["ver_sw"] == "0.1.0"
    assert info["n_int"] == 42 and u._msg_info_dict_types["n_int"] == "int32_t"
    assert info["n_big"] == 2**40 and u._msg_info_dict_types["n_big"] == "int64_t"
    assert info["x_double"] == 0.1 and info["flag"] is True
    assert info["uam_log_closed"] is True
    assert "".join(u.msg_info_multiple_dict["mission_text"][0]) == long_text
    assert u.initial_parameters == {"MPC_THR_HOVER": 0.5, "UAM_RATE": 250}
    assert u.changed_parameters == [(7_000, "UAM_RATE", 100)]
    logs = [(m.log_level_str(), m.timestamp, m.message) for m in u.logged_messages]
    assert logs == [("WARNING", 5_000, "geofence: hold"), ("DEBUG", 6_000, "debug text")]
    tagged = u.logged_messages_tagged[12][0]
    assert (tagged.log_level_str(), tagged.timestamp, tagged.message) == ("INFO", 6_500, "tagged")
    assert [d.duration for d in u.dropouts] == [0xFFFF]
    assert u.get_dataset("uam_loop").data["x"].tolist() == [1.0, 2.0]
    assert SYNC_MAGIC in raw
    assert not u.file_corruption


def test_multi_instance_topics_are_separate_datasets():
    buf = io.BytesIO()
    with UlogWriter(buf) as w:
        a = w.add_topic("sensor", [("float", "v")], multi_id=0)
        b = w.add_topic("sensor", [("float", "v")], multi_id=1)
        w.write(a, 1, [1.0])
        w.write(b, 1, [2.0])
    u = _read(buf)
    assert u.get_dataset("sensor", 0).data["v"].tolist() == [1.0]
    assert u.get_dataset("sensor", 1).data["v"].tolist() == [2.0]


def _small_log() -> tuple[bytes, int]:
    """A 30-sample log and the offset where its data section starts."""
    buf = io.BytesIO()
    with UlogWriter(buf, 0) as w:
        w.info("sys_name", "cut")
        h = w.add_topic("vehicle_attitude", [("float[4]", "q")])
        g = w.add_topic("uam_loop", [("double", "t_s"), ("uint32_t", "overruns")])
        w.start_data()
        w.flush()
        data_start = len(buf.getvalue())
        for k in range(30):
            w.write(h, 100 * k, [1.0, 0.0, 0.0, k / 30])
            w.write(g, 100 * k, [k * 1e-4, k])
            if k == 10:
                w.log("info", "ten", 1000)
    return buf.getvalue(), data_start


def test_a_log_cut_anywhere_in_the_data_reads_up_to_the_cut():
    raw, data_start = _small_log()
    full = ULog(io.BytesIO(raw)).get_dataset("uam_loop").data["overruns"]
    assert full.tolist() == list(range(30))
    counts = []
    for cut in range(data_start, len(raw)):
        u = ULog(io.BytesIO(raw[:cut]))  # must not raise
        assert not u.file_corruption
        loop = [d for d in u.data_list if d.name == "uam_loop"]
        got = loop[0].data["overruns"].tolist() if loop else []
        assert got == list(range(len(got)))  # every complete sample before the cut, in order
        counts.append(len(got))
    assert counts[0] == 0 and counts[-1] == 29  # the last sample is cut in every prefix
    assert counts == sorted(counts) and len(set(counts)) == 30


def test_declaring_a_topic_after_data_started_is_refused():
    w = UlogWriter(io.BytesIO())
    h = w.add_topic("a", [("float", "x")])
    w.write(h, 0, [1.0])
    with pytest.raises(RuntimeError, match=r"add_topic\('b'\): the data section has started"):
        w.add_topic("b", [("float", "x")])


@pytest.mark.parametrize("fields, message", [
    ([("float32", "x")], r"ULog field type 'float32': expected one of"),
    ([("float[0]", "x")], r"array length must be >= 1"),
    ([("float", "q[4]")], r"field name 'q\[4\]'.*give arrays in the type"),
    ([("float", "x"), ("double", "x")], r"duplicate or reserved field name 'x'"),
    ([("uint64_t", "timestamp")], r"duplicate or reserved field name 'timestamp'"),
])
def test_bad_field_declarations_are_named(fields, message):
    w = UlogWriter(io.BytesIO())
    with pytest.raises(ValueError, match=message):
        w.add_topic("t", fields)


def test_bad_keys_levels_and_values_are_named():
    w = UlogWriter(io.BytesIO())
    with pytest.raises(ValueError, match=r"ULog key 'has space'"):
        w.info("has space", "x")
    with pytest.raises(TypeError, match=r"parameter 'P': expected int or float, got str"):
        w.param("P", "1")
    with pytest.raises(ValueError, match=r"integer 4294967296 does not fit int32_t"):
        w.param("P", 2**32)
    with pytest.raises(ValueError, match=r"log level 'loud'"):
        w.log("loud", "x", 0)


def test_a_path_target_is_created_exclusively(tmp_path):
    p = tmp_path / "a.ulg"
    with UlogWriter(p, 5) as w:
        w.write(w.add_topic("t", [("float", "x")]), 6, [1.5])
    before = p.read_bytes()
    with pytest.raises(FileExistsError):
        UlogWriter(p)
    assert p.read_bytes() == before
    assert ULog(str(p)).get_dataset("t").data["x"].tolist() == [1.5]
