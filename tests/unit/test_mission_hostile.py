"""Hostile and unflyable mission files (issue 11, item 7): every one gets ONE line naming the
file and the key (and line) and what was expected, exit 2, in bounded time and memory, never a
traceback. The first block is the twelve files the issue reports (0 of 12 were refused
cleanly); the rest pin each limit of the safe loader and each semantic refusal."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tracemalloc
import typing
from pathlib import Path

import pytest

from uam_offboard import config
from uam_offboard.cli import main
from uam_offboard.errors import ConfigError, MissionError, one_line
from uam_offboard.mission import load_mission, schema
from uam_offboard.mission.loader import check_thrust_margin
from uam_offboard.mission.vehicle import THRUST_MARGIN, VehicleLimits
from uam_offboard.model.params import UamParams

ROOT = Path(__file__).resolve().parents[2]
HOLD = "segments:\n  - type: hold\n    duration_s: 5\n"


def _bomb(levels: int = 9, width: int = 10) -> str:
    rows = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    rows += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]" for i in range(1, levels)]
    return "\n".join(rows) + "\n" + HOLD


# (id, text, key, line, needles): the issue's twelve
ISSUE_CASES = [
    ("alias_loop", "segments: &a\n  - type: hold\n    duration_s: 5\n    position_m: *a\n",
     "segments[0].position_m", 4, ("alias loop", "anchor at segments")),
    ("deep_nesting", HOLD + "name: " + "[" * 3000 + "]" * 3000 + "\n", None, 4,
     ("nested too deeply", f"at most {config.MAX_DEPTH} levels")),
    ("huge_int_overflow", "segments:\n  - type: hold\n    duration_s: 1" + "0" * 330 + "\n",
     "segments[0].duration_s", 3, ("a number written with 331 characters",
                                   f"at most {config.MAX_NUMBER_CHARS}")),
    ("huge_int_digits", HOLD + "loop_rate_hz: " + "9" * 5000 + "\n", "loop_rate_hz", 4,
     ("5000 characters",)),
    ("huge_int_in_range_check", HOLD + "loop_rate_hz: " + "9" * 60 + "\n", "loop_rate_hz", 4,
     ("expected a value <= 250.0 [Hz]", "got 1e+60")),
    ("list_where_a_name_goes", "segments:\n  - type: [hold]\n    duration_s: 5\n",
     "segments[0].type", 2, ("expected a segment name, one of ['hold'", "got ['hold']")),
    ("empty_keyframes", HOLD + "arm:\n  profile: keyframes\n  times_s: []\n  keyframes_rad: []\n",
     "arm.times_s", 6, ("expected a list of at least 1 item", "got []")),
    ("denormal_speed", "segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n"
     "    speed_m_s: 5.0e-324\n", "segments[0].speed_m_s", 4,
     ("a denormal is too small to be meaningful", "got 5e-324")),
    ("alias_bomb", _bomb(), "a3[7]", 4, (f"more than {config.MAX_NODES} YAML nodes",
                                         "alias bomb")),
    ("reference_below_ground", "safety:\n  min_altitude_m: -10\n" + "segments:\n"
     "  - {type: hold, duration_s: 5, position_m: [0, 0, -5], smoothing_s: 5}\n",
     "safety.min_altitude_m", 2, ("expected a value >= 0.0 [m]", "got -10")),
    ("thrust_cannot_hover", HOLD + "safety:\n  thrust_max_norm: 0.3\n",
     "safety.thrust_max_norm", 5, ("the thrust ceiling 0.3 gives 16.5 N",
                                   "needs 34.3 N (2.8 kg x peak 9.81 m/s^2 x (1 + 0.25 margin)",
                                   "expected >= 0.625", "got 0.3")),
    ("mission_lasting_years", "segments:\n  - type: polygon\n"
     "    vertices_m: [[0, 0, 0], [1, 0, 0], [1, 1, 0]]\n    durations_s: [86400, 86400, 86400]\n"
     "    laps: 1000\n", "segments[0].durations_s[0]", 4, ("expected a value <= 3600.0 [s]",)),
    ("null_gains_block", HOLD + "controller:\n  gains:\n    position: null\n",
     "controller.gains.position", 6, ("expected a mapping of SurfaceGains keys", "got None")),
]


def write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def expect_error(tmp_path: Path, text: str, key, line, *needles, vehicle=None) -> str:
    path = write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        load_mission(path, vehicle=vehicle)
    err = info.value
    msg = str(err)
    head = f"{path}:{line}: " if line is not None else f"{path}: "
    head += f"{one_line(key)}: " if key else ""
    assert msg.startswith(head), f"{msg!r} does not start with {head!r}"
    assert (err.file, err.key, err.line) == (str(path), key, line)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert "\n" not in msg and len(msg) < 700
    return msg


@pytest.mark.parametrize("name,text,key,line,needles", ISSUE_CASES,
                         ids=[c[0] for c in ISSUE_CASES])
def test_issue_11_hostile_file_gets_one_line(tmp_path, name, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


@pytest.mark.parametrize("name,text,key,line,needles", ISSUE_CASES,
                         ids=[c[0] for c in ISSUE_CASES])
def test_issue_11_check_exits_2_with_one_line(tmp_path, capsys, name, text, key, line, needles):
    path = write(tmp_path, text)
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"uam-offboard check: error: {path}:")
    assert "Traceback" not in err


def test_issue_11_fly_refuses_before_connecting(tmp_path, capsys):
    """``fly`` validates first: exit 2, one line, and nothing created (no log folder, so no
    connection was attempted)."""
    for name, text, *_ in ISSUE_CASES:
        path = write(tmp_path, text, f"{name}.yaml")
        logs = tmp_path / f"logs_{name}"
        assert main(["fly", str(path), "--connect", "udpin://127.0.0.1:9", "--log-dir",
                     str(logs)]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"uam-offboard fly: error: {path}:"), err
        assert not logs.exists()


def test_issue_11_files_through_the_installed_command(tmp_path):
    """The real entry point in a fresh process: exit 2, one line, no traceback. The timeout
    only keeps a regression from hanging the suite (the time is measured by
    tools/fuzz_missions.py, not asserted)."""
    paths = [write(tmp_path, text, f"{name}.yaml") for name, text, *_ in ISSUE_CASES]
    code = ("import sys\nfrom uam_offboard.cli import main\n"
            "codes = [main(['check', p]) for p in sys.argv[1:]]\nprint(codes)\n")
    proc = subprocess.run([sys.executable, "-c", code, *map(str, paths)], capture_output=True,
                          text=True, timeout=120)
    assert proc.stdout.strip() == str([2] * len(paths))
    lines = proc.stderr.splitlines()
    assert len(lines) == len(paths) and "Traceback" not in proc.stderr
    for path, line in zip(paths, lines, strict=True):
        assert line.startswith(f"uam-offboard check: error: {path}:")


@pytest.mark.parametrize("name", ["alias_bomb", "deep_nesting", "huge_int_digits"])
def test_hostile_files_are_refused_in_bounded_memory(tmp_path, name):
    text = next(c[1] for c in ISSUE_CASES if c[0] == name)
    path = write(tmp_path, text)
    tracemalloc.start()
    try:
        with pytest.raises(MissionError):
            load_mission(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 32 * 2**20, f"{peak / 2**20:.1f} MiB"


# --------------------------------------------------------------------------- loader limits
@pytest.mark.parametrize("text,key,line,needles", [
    # alias loops through a mapping, and through two anchors
    ("a: &x {b: *x}\n" + HOLD, "a.b", 1, ("alias loop", "anchor at a")),
    ("a: &x [1, {c: &y [*x]}]\n" + HOLD, "a[1].c[0]", 1, ("alias loop",)),
    # nesting: block style, and deep only once aliases are expanded
    ("".join("  " * i + f"k{i}:\n" for i in range(40)) + "  " * 40 + "x: 1\n", None, 32,
     ("nested too deeply",)),
    ("a0: &a0 [[[[[[[[[[1]]]]]]]]]]\na1: &a1 [[[[[[[[[[*a0]]]]]]]]]]\n"
     "a2: &a2 [[[[[[[[[[*a1]]]]]]]]]]\na3: [[[[[[[[[[*a2]]]]]]]]]]\n" + HOLD, "a3" + "[0]" * 10,
     4, ("nested deeper than 32 levels once aliases are expanded",)),
    # too many nodes without any alias
    ("x: [" + "0," * (config.MAX_NODES + 1) + "]\n" + HOLD, None, 1, ("too many YAML nodes",)),
    # scalars PyYAML's own constructors choke on
    ("segments:\n  - type: hold\n    duration_s: !!int abc\n", "segments[0].duration_s", 3,
     ("cannot read 'abc' as int", "expected a valid number")),
    ("segments:\n  - type: hold\n    duration_s: !!float x1\n", "segments[0].duration_s", 3,
     ("cannot read 'x1' as float",)),
    ("segments:\n  - type: hold\n    duration_s: !!int ''\n", "segments[0].duration_s", 3,
     ("cannot read '' as int",)),
    (HOLD + "sim:\n  turbulence: !!bool maybe\n", "sim.turbulence", 5,
     ("cannot read 'maybe' as bool", "expected a valid true or false")),
    ("segments:\n  - type: hold\n    duration_s: 2001-13-45\n", "segments[0].duration_s", 3,
     ("cannot read '2001-13-45' as timestamp",)),
    ("segments:\n  - type: hold\n    duration_s: !!timestamp soon\n", "segments[0].duration_s",
     3, ("cannot read 'soon' as timestamp",)),
    ("segments:\n  - type: hold\n    duration_s: 2001-12-14\n", "segments[0].duration_s", 3,
     ("expected a number [s]", "datetime.date(2001, 12, 14)")),
    ("segments:\n  - type: hold\n    duration_s: 1:2:3:4:5:6:7:8:9:10:11:12:13:14:15:16:17:18:"
     "19:20:21:22:23:24:25:26:27\n", "segments[0].duration_s", 3, ("a number written with",)),
    # tags of the unsafe loader are not constructed
    (HOLD + "name: !!python/object/apply:os.system ['true']\n", None, 4,
     ("invalid YAML", "could not determine a constructor")),
    # keys: duplicates, unhashable, control characters (the message stays one line)
    (HOLD + "loop_rate_hz: 50\nloop_rate_hz: 60\n", "loop_rate_hz", 5,
     ("duplicate key (first given on line 4)",)),
    (HOLD + "? [a, b]\n: 1\n", None, 4, ("invalid YAML (found unhashable key)",)),
    (HOLD + '"bad\\nkey": 1\n', "bad\nkey", 4, ("bad\\nkey: unknown key",)),
    # two documents, a merge of something that is not a mapping
    (HOLD + "---\n" + HOLD, None, 4, ("invalid YAML", "another document")),
    ("base: &b {type: hold}\nsegments:\n  - <<: 3\n    duration_s: 1\n", None, 3,
     ("invalid YAML", "merging")),
])
def test_the_safe_loader_refuses(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


def test_file_too_large_is_refused_before_parsing(tmp_path):
    text = HOLD + "# " + "x" * config.MAX_FILE_BYTES + "\n"
    expect_error(tmp_path, text, None, None, f"file larger than {config.MAX_FILE_BYTES // 1024}"
                 " KiB")


def test_a_file_that_never_ends_is_read_only_up_to_the_limit(tmp_path):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    with pytest.raises(MissionError, match="/dev/zero: file larger than"):
        load_mission("/dev/zero")


def test_not_utf8_names_the_byte(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_bytes(HOLD.encode() + b"name: \xff\xfe\n")
    with pytest.raises(MissionError, match=r"bad\.yaml: cannot read file \(not UTF-8 text: "
                       r"byte 49\)"):
        load_mission(path)


def test_got_is_cut_to_a_bounded_length(tmp_path):
    msg = expect_error(tmp_path, HOLD + "name: [" + ", ".join(["x" * 50] * 100) + "]\n",
                       "name", 4, "expected a string")
    assert len(msg) < 400 and "..." in msg


def test_legitimate_aliases_and_merge_keys_still_load(tmp_path):
    path = write(tmp_path, "segments:\n  - &h {type: hold, duration_s: 2, position_m: "
                 "[0, 0, 0.5], smoothing_s: 2}\n  - <<: *h\n    position_m: [0, 0, 0]\n"
                 "  - *h\n", "ok.yaml")
    m = load_mission(path)
    assert m.duration_s == pytest.approx(6.0) and len(m.segments) == 3
    assert m.segments[0] == m.segments[2] and m.segments[1].position_m == (0.0, 0.0, 0.0)
    _, lines = config.load_yaml(path)
    assert lines["segments[2]"] == 5   # the alias's own line, not its anchor's


def test_limits_are_generous_for_real_files():
    """The shipped missions are far inside every limit."""
    for path in sorted((ROOT / "missions").glob("*.yaml")):
        text = path.read_text()
        assert len(text.encode()) < config.MAX_FILE_BYTES / 10
        loader = config._SafeLimitedLoader(text, str(path))
        try:
            loader.get_single_node()
            assert loader.nodes < config.MAX_NODES / 10
        finally:
            loader.dispose()


# --------------------------------------------------------------------------- wrong types
@pytest.mark.parametrize("text,key,line,needles", [
    (HOLD + "controller: null\n", "controller", 4,
     ("expected a mapping of ControllerSpec keys (for all defaults write {})", "got None")),
    (HOLD + "safety:\n", "safety", 4, ("expected a mapping of SafetySpec keys",)),
    (HOLD + "safety:\n  geofence: null\n", "safety.geofence", 5, ("Geofence keys",)),
    (HOLD + "controller:\n  gains: null\n", "controller.gains", 5,
     ("expected a mapping", "got None")),
    (HOLD + "takeoff: [1, 2]\n", "takeoff", 4, ("expected a mapping of TakeoffSpec keys",)),
    (HOLD + "name: {a: 1}\n", "name", 4, ("expected a string",)),
    (HOLD + "name: 3\n", "name", 4, ("expected a string",)),
    (HOLD + "loop_rate_hz: true\n", "loop_rate_hz", 4, ("expected a number [Hz]", "got True")),
    (HOLD + "loop_rate_hz: {a: 1}\n", "loop_rate_hz", 4, ("expected a number [Hz]",)),
    (HOLD + "loop_rate_hz: [100]\n", "loop_rate_hz", 4, ("expected a number [Hz]",)),
    (HOLD + "yaw_rad: 1.0e-310\n", "yaw_rad", 4, ("denormal",)),
    (HOLD + "sim:\n  seed: 1.0e+300\n", "sim.seed", 5, ("expected a value <= 2147483647",)),
    (HOLD + "sim:\n  wind_gear: 1" + "0" * 40 + "\n", "sim.wind_gear", 5,
     ("expected one of [0, 1, 2]",)),
    ("segments:\n  - type: polygon\n    vertices_m: [[0,0,0],[1,0,0],[1,1,0]]\n"
     "    speed_m_s: 0.3\n    laps: 1.0e+300\n", "segments[0].laps", 5,
     ("expected a value <= 1000",)),
    ("segments:\n  - type: hold\n    duration_s: 5\n    position_m: {x: 1}\n",
     "segments[0].position_m", 4, ("expected a list of 3 numbers [m]",)),
    ("segments:\n  - type: hold\n    duration_s: 5\n    position_m: [[0], 0, 0]\n",
     "segments[0].position_m[0]", 4, ("expected a number [m]",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [1, 2, 3]\n    speed_m_s: 1\n",
     "segments[0].vertices_m[0]", 3, ("expected a list of numbers [m]",)),
    ("segments:\n  - type: {hold: 1}\n    duration_s: 5\n", "segments[0].type", 2,
     ("expected a segment name",)),
    ("segments:\n  - type: 7\n    duration_s: 5\n", "segments[0].type", 2,
     ("expected a segment name",)),
    ("segments: [null]\n", "segments[0]", 1, ("expected a mapping",)),
    ("segments: 5\n", "segments", 1, ("expected a list",)),
    (HOLD + "arm:\n  profile: keyframes\n  times_s: [0, 1]\n  keyframes_rad: [0, 1]\n",
     "arm.keyframes_rad[0]", 7, ("expected a list of numbers [rad]",)),
    (HOLD + "arm:\n  profile: [fixed]\n", "arm.profile", 5, ("expected a string",)),
    (HOLD + "controller:\n  name: [cngftsm]\n", "controller.name", 5, ("expected a string",)),
])
def test_wrong_type_at_any_key(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


@pytest.mark.parametrize("text,key,line,needles", [
    ("segments:\n  - type: waypoints\n    vertices_m: []\n    speed_m_s: 1\n",
     "segments[0].vertices_m", 3, ("expected a list of at least 1 item",)),
    ("segments:\n  - type: polygon\n    vertices_m: []\n    speed_m_s: 1\n",
     "segments[0].vertices_m", 3, ("expected at least 3 points",)),
    ("segments:\n  - type: steps\n    setpoints_m: []\n    durations_s: []\n",
     "segments[0].setpoints_m", 3, ("expected a list of at least 1 item",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n    durations_s: []\n",
     "segments[0].durations_s", 4, ("expected a list of at least 1 item",)),
    (HOLD + "arm:\n  profile: keyframes\n  times_s: [0]\n  keyframes_rad: []\n",
     "arm.keyframes_rad", 7, ("expected a list of at least 1 item",)),
    ("segments: []\n", "segments", 1, ("at least one segment",)),
    ("segments:\n  - type: waypoints\n    speed_m_s: 1\n    vertices_m: ["
     + ", ".join(["[1, 0, 0]"] * (schema.MAX_POINTS + 1)) + "]\n",
     "segments[0].vertices_m", 4, (f"expected a list of at most {schema.MAX_POINTS} items",)),
])
def test_empty_or_overlong_lists(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


def test_every_number_has_a_range_and_every_list_a_length_bound():
    """'Too large or too small to be meaningful' holds at every key: each numeric field of the
    mission format has both bounds, each list field a maximum length."""
    classes = [schema.MissionFile, schema.SafetySpec, schema.Geofence, schema.TakeoffSpec,
               schema.ArmSpec, schema.ControllerSpec, *schema.SEGMENT_TYPES.values()]
    for cls in classes:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            args = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
            base = args[0]
            origin = typing.get_origin(base)
            where = f"{cls.__name__}.{f.name}"
            if base in (int, float) or origin is tuple:
                assert f.metadata["lo"] is not None or f.metadata["choices"], where
                assert f.metadata["hi"] is not None or f.metadata["choices"], where
            if origin is tuple and f.metadata["length"] is None and f.name != "segments":
                assert f.metadata["max_len"] is not None, where


# --------------------------------------------------------------------------- semantics
@pytest.mark.parametrize("text,key,line,needles", [
    (HOLD + "safety:\n  geofence: {shape: box, min_m: [-5, -5, -1], max_m: [5, 5, 9]}\n",
     "safety.geofence.min_m[2]", 5, ("expected >= 0 m (the ground",)),
    ("segments:\n  - {type: hold, duration_s: 5, position_m: [0, 0, -2.5], smoothing_s: 5}\n"
     "safety:\n  min_altitude_m: 0\n", "segments[0]", 2,
     ("goes down to -0.50 m above home at t = 5.00 s",
      "expected >= safety.min_altitude_m = 0 m")),
    ("segments:\n  - {type: spiral, duration_s: 20, climb_m_s: -0.5, ramp_s: 2}\n"
     "safety:\n  min_altitude_m: 0\n", "segments[0]", 2, ("goes down to",)),
    (HOLD + "takeoff:\n  altitude_m: -3\n", "takeoff.altitude_m", 5, (">= 0.3 [m]",)),
])
def test_references_and_limits_below_the_ground(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


def test_mission_longer_than_the_maximum(tmp_path):
    n = int(schema.MAX_MISSION_S // 3000) + 1
    text = "segments:\n" + "  - {type: hold, duration_s: 3000}\n" * n
    expect_error(tmp_path, text, f"segments[{n - 1}]", n + 1, "the mission lasts 6000 s by the "
                 "end of this segment", "expected at most 3600 s")
    text = ("segments:\n  - type: polygon\n    vertices_m: [[0,0,0],[1,0,0],[1,1,0]]\n"
            "    durations_s: [3000, 3000, 3000]\n    laps: 1000\n")
    expect_error(tmp_path, text, "segments[0]", 2, "expected at most 3600 s")
    # 3600 s exactly is allowed
    m = load_mission(write(tmp_path, "segments:\n  - {type: hold, duration_s: 3600}\n", "ok.yaml"))
    assert m.duration_s == pytest.approx(schema.MAX_MISSION_S)


def test_polygon_laps_beyond_the_piece_cap(tmp_path):
    verts = ", ".join(f"[{x}, {y}, 0]" for x, y in ((0, 0), (0.1, 0), (0.1, 0.1), (0.05, 0.15),
                                                       (0, 0.1), (-0.05, 0.05), (-0.05, 0.0),
                                                       (-0.02, -0.02), (0.0, -0.03),
                                                       (0.02, -0.02), (0.04, -0.01)))
    text = f"segments:\n  - type: polygon\n    vertices_m: [{verts}]\n    speed_m_s: 0.5\n" \
           "    laps: 1000\n"
    expect_error(tmp_path, text, "segments[0].laps", 5, "1000 laps of 11 sides is more than")


@pytest.mark.parametrize("text,key,line,needles", [
    ("segments:\n  - {type: hold, duration_s: 2, position_m: [0, 0, 1], smoothing_s: 1.0e-7}\n",
     "segments[0].smoothing_s", 2, ("expected 0 (none) or >= 0.001 s",)),
    ("segments:\n  - {type: spiral, duration_s: 2, ramp_s: 1.0e-9}\n", "segments[0].ramp_s", 2,
     ("expected 0 (none) or >= 0.001 s",)),
    (HOLD + "arm:\n  profile: keyframes\n  times_s: [0, 1.0e-12]\n"
     "  keyframes_rad: [[0, 0], [1, 1]]\n", "arm.times_s[1]", 6, ("+ 0.001 s (increasing)",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n    durations_s: [1.0e-200]\n",
     "segments[0].durations_s[0]", 4, ("expected a value >= 0.001 [s]",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n    speed_m_s: 1.0e-200\n",
     "segments[0].speed_m_s", 4, ("expected a value >= 0.001 [m/s]",)),
    ("segments:\n  - {type: spiral, duration_s: 2, radius_m: 1.0e-300}\n",
     "segments[0].radius_m", 2, ("expected a value >= 0.001 [m]",)),
])
def test_numbers_too_small_to_be_meaningful(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


# --------------------------------------------------------------------------- thrust vs vehicle
def test_thrust_rule_closed_form(tmp_path):
    """Ceiling: thrust_n(u_max) >= (1 + margin) m max|g + a|; with the linear curve of the
    default vehicle thrust_n(u) = m g u / 0.5, so at hover the smallest ceiling is
    0.5 (1 + 0.25) = 0.625 exactly."""
    assert THRUST_MARGIN == 0.25
    ok = load_mission(write(tmp_path, HOLD + "safety:\n  thrust_max_norm: 0.626\n", "ok.yaml"))
    assert ok.safety.thrust_max_norm == 0.626
    expect_error(tmp_path, HOLD + "safety:\n  thrust_max_norm: 0.624\n",
                 "safety.thrust_max_norm", 5, "expected >= 0.625")
    # floor: thrust_n(u_min) <= (1 - margin) m min|g + a| -> 0.5 * 0.75 = 0.375 at hover
    expect_error(tmp_path, HOLD + "safety:\n  thrust_min_norm: 0.4\n",
                 "safety.thrust_min_norm", 5, "could not descend", "expected <= 0.375")


def test_thrust_needed_includes_the_references_acceleration(tmp_path):
    # a 2 m climb in 2 s (minimum-jerk): peak upward acceleration 5.774 * 2 / 4 = 2.887 m/s^2
    text = ("segments:\n  - {type: hold, duration_s: 2, position_m: [0, 0, 2], smoothing_s: 2}\n"
            "safety:\n  thrust_max_norm: 0.7\n  max_speed_m_s: 3\n")
    msg = expect_error(tmp_path, text, "safety.thrust_max_norm", 4, "peak 12.7 m/s^2")
    assert "expected >= 0.809" in msg


def test_thrust_checked_against_the_vehicle_file(tmp_path, capsys):
    """A heavier vehicle whose hover thrust is 0.8 cannot be flown with the default ceiling
    0.9 (needs 1.25 * 0.8 = 1.0, more than its own MPC_THR_MAX 0.95)."""
    veh = tmp_path / "heavy.yaml"
    veh.write_text("model:\n  body_mass_kg: 4.0\npropulsion:\n  hover_thrust_norm: 0.8\n"
                   "  max_thrust_norm: 0.95\n", encoding="utf-8")
    path = write(tmp_path, HOLD)
    assert main(["check", str(path)]) == 0
    capsys.readouterr()
    assert main(["check", str(path), "--vehicle", str(veh)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"{path}: safety.thrust_max_norm: the thrust ceiling 0.9 gives" in err
    assert f"vehicle {veh}: 5 kg, hover thrust 0.8" in err
    assert "the vehicle cannot give it at all" in err
    # the vehicle's own ceiling caps the mission's
    light = tmp_path / "light.yaml"
    light.write_text("propulsion:\n  hover_thrust_norm: 0.5\n  max_thrust_norm: 0.6\n",
                     encoding="utf-8")
    assert main(["check", str(path), "--vehicle", str(light)]) == 2
    assert "(capped by the vehicle's own 0.6)" in capsys.readouterr().err


def test_check_thrust_margin_for_a_vehicle_read_at_run_time():
    """The interface for pre-flight: the same rule with the hover thrust the real vehicle
    reports (MPC_THR_HOVER), on an already loaded mission."""
    m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
    check_thrust_margin(m, VehicleLimits.paper())
    heavy = VehicleLimits.from_params(UamParams.paper(), hover_thrust_norm=0.75,
                                      source="MPC_THR_HOVER 0.75 read from the vehicle")
    with pytest.raises(MissionError, match=r"polygon_1m8\.yaml: safety\.thrust_max_norm: .*"
                       r"MPC_THR_HOVER 0\.75 read from the vehicle\); expected >= 0\.93"):
        check_thrust_margin(m, heavy)


def test_shipped_missions_pass_every_check():
    for path in sorted((ROOT / "missions").glob("*.yaml")):
        load_mission(path)


def test_config_error_is_still_a_value_error():
    err = ConfigError("f.yaml", "k", "expected x", 1, 3)
    assert isinstance(err, ValueError) and str(err) == "f.yaml:3: k: expected x, got 1"
