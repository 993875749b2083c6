"""Every class of bad mission file gives one clear MissionError naming the file, the dotted
key, the line where known, and what was expected."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from uam_offboard.errors import ConfigError, MissionError
from uam_offboard.mission import load_mission

HOLD = "segments:\n  - type: hold\n    duration_s: 5\n"


def expect_error(tmp_path: Path, text: str, key: str | None, line: int | None, *needles: str):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError) as info:
        load_mission(path)
    err = info.value
    assert isinstance(err, ConfigError) and isinstance(err, ValueError)
    msg = str(err)
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    head = where + (f"{key}: " if key else "")
    assert msg.startswith(head), f"{msg!r} does not start with {head!r}"
    assert (err.file, err.key, err.line) == (str(path), key, line)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------- the file
def test_missing_file(tmp_path):
    with pytest.raises(MissionError, match=re.escape(f"{tmp_path / 'nope.yaml'}: file not found")):
        load_mission(tmp_path / "nope.yaml")


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(MissionError, match="expected a YAML file, got a directory"):
        load_mission(tmp_path)


def test_yaml_syntax_error_names_the_line(tmp_path):
    expect_error(tmp_path, "segments:\n  - type: hold\n    duration_s: [5\nname: x\n", None, 4,
                 "invalid YAML")


def test_duplicate_key_names_both_lines(tmp_path):
    expect_error(tmp_path, "segments:\n  - type: hold\n    duration_s: 5\n    type: spiral\n",
                 "segments[0].type", 4, "duplicate key (first given on line 2)")
    expect_error(tmp_path, HOLD + "sim: {seed: 1}\nsim: {seed: 2}\n", "sim", 5, "line 4")


def test_top_level_not_a_mapping(tmp_path):
    expect_error(tmp_path, "- 1\n- 2\n", None, None, "expected a mapping of MissionFile keys")


def test_empty_file_misses_segments(tmp_path):
    expect_error(tmp_path, "# nothing\n", "segments", None, "missing required key")


# --------------------------------------------------------------------------- keys
@pytest.mark.parametrize("text,key,line,needles", [
    # wrong type
    (HOLD + "loop_rate_hz: fast\n", "loop_rate_hz", 4, ("expected a number [Hz]", "'fast'")),
    ("segments:\n  - type: hold\n    duration_s: [5]\n", "segments[0].duration_s", 3,
     ("expected a number [s]",)),
    (HOLD + "sim:\n  turbulence: 1\n", "sim.turbulence", 5, ("expected true or false",)),
    (HOLD + "sim:\n  seed: 1.5\n", "sim.seed", 5, ("expected an integer",)),
    (HOLD + "safety: 3\n", "safety", 4, ("expected a mapping of SafetySpec keys",)),
    ("segments: {type: hold}\n", "segments", 1, ("expected a list",)),
    ("segments:\n  - hold\n", "segments[0]", 2, ("expected a mapping",)),
    # unknown keys (with a hint when close)
    (HOLD + "segmnets: []\n", "segmnets", 4, ("unknown key; expected one of", "'segments'")),
    ("segments:\n  - type: hold\n    duration: 5\n", "segments[0].duration", 3,
     ("unknown key (did you mean 'duration_s'?)",)),
    (HOLD + "safety:\n  geofence:\n    radius: 3\n", "safety.geofence.radius", 6,
     ("unknown key", "radius_m")),
    # NaN / inf
    ("segments:\n  - type: polygon\n    vertices_m: [[0,0,0],[1,0,0],[1,1,0]]\n"
     "    speed_m_s: .nan\n", "segments[0].speed_m_s", 4, ("expected a finite number [m/s]",)),
    ("segments:\n  - type: hold\n    duration_s: .inf\n", "segments[0].duration_s", 3,
     ("finite",)),
    ("segments:\n  - type: steps\n    setpoints_m: [[0, 0, .nan]]\n    durations_s: [1]\n",
     "segments[0].setpoints_m[0][2]", 3, ("finite",)),
    # out of range
    (HOLD + "loop_rate_hz: 500\n", "loop_rate_hz", 4, ("expected a value <= 250.0 [Hz]", "500")),
    (HOLD + "loop_rate_hz: 5\n", "loop_rate_hz", 4, ("expected a value >= 10.0 [Hz]",)),
    ("segments:\n  - type: hold\n    duration_s: -1\n", "segments[0].duration_s", 3,
     ("expected a value >= 0.001 [s]", "-1")),
    (HOLD + "sim:\n  wind_gear: 3\n", "sim.wind_gear", 5, ("expected one of [0, 1, 2]", "3")),
    (HOLD + "controller:\n  name: pid\n", "controller.name", 5,
     ("expected one of ['cngftsm', 'ngftsm', 'sm', 'smpid']",)),
    (HOLD + "takeoff:\n  altitude_m: 0.1\n", "takeoff.altitude_m", 5, (">= 0.3 [m]",)),
    (HOLD + "safety:\n  max_tilt_deg: 90\n", "safety.max_tilt_deg", 5, ("<= 80.0 [deg]",)),
    (HOLD + "arm:\n  angles_rad: [0, 4]\n", "arm.angles_rad[1]", 5, ("<= 3.14159",)),
    (HOLD + "arm:\n  angles_rad: [0, 0, 0]\n", "arm.angles_rad", 5, ("expected a list of 2 values",)),
    # missing required keys
    ("segments:\n  - type: hold\n", "segments[0].duration_s", 2, ("missing required key",)),
    ("segments:\n  - duration_s: 3\n", "segments[0].type", 2,
     ("missing required key; expected one of ['hold', 'polygon', 'spiral', 'steps', "
      "'waypoints']",)),
    ("segments:\n  - type: circle\n", "segments[0].type", 2, ("expected one of", "'circle'")),
    ("segments: []\n", "segments", 1, ("at least one segment",)),
    ("segments:\n  - type: polygon\n    vertices_m: [[0,0,0],[1,0,0],[1,1,0]]\n",
     "segments[0]", 2, ("missing required key: speed_m_s", "durations_s")),
])
def test_bad_keys(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


# --------------------------------------------------------------------------- content
POLY = "segments:\n  - type: polygon\n    vertices_m: {v}\n    speed_m_s: 0.3\n"


@pytest.mark.parametrize("text,key,line,needles", [
    (POLY.format(v="[[0,0,0],[1,0,0]]"), "segments[0].vertices_m", 3,
     ("expected at least 3 points",)),
    (POLY.format(v="[[0,0,0],[1,0,0],[2,0,0]]"), "segments[0].vertices_m", 3, ("collinear",)),
    (POLY.format(v="\n      - [0, 0, 0]\n      - [1, 0, 0]\n      - [1, 0, 0]\n      - [0, 1, 0]"),
     "segments[0].vertices_m[2]", 6, ("zero-length side", "repeats vertices_m[1]")),
    (POLY.format(v="\n      - [0, 0, 0]\n      - [1, 0]\n      - [1, 1, 0]"),
     "segments[0].vertices_m[1]", 5, ("expected a list of 3 numbers",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [[0, 0, 0]]\n    speed_m_s: 0.3\n",
     "segments[0].vertices_m[0]", 3, ("zero-length leg", "where the segment starts")),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0], [2, 0, 0]]\n"
     "    durations_s: [3]\n", "segments[0].durations_s", 4,
     ("expected 2 durations (one per leg)", "[3.0]")),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n    durations_s: [3]\n"
     "    speed_m_s: 1\n", "segments[0].durations_s", 4, ("not both",)),
    ("segments:\n  - type: waypoints\n    vertices_m: [[1, 0, 0]]\n    durations_s: [3]\n"
     "    accel_m_s2: 1\n", "segments[0].accel_m_s2", 5, ("used only with speed_m_s",)),
    ("segments:\n  - type: polygon\n    vertices_m: [[1,0,0],[1,1,0],[0,1,0]]\n"
     "    durations_s: [3, 3, 3]\n", "segments[0].vertices_m[0]", 3,
     ("must start where the previous segment ends",)),
    ("segments:\n  - type: steps\n    setpoints_m: [[0, 0, 1], [0, 0, 2]]\n"
     "    durations_s: [5]\n", "segments[0].durations_s", 4, ("expected 2 durations",)),
    ("segments:\n  - type: steps\n    setpoints_m: [[0, 0, 1], [0, 0, 2]]\n"
     "    durations_s: [5, 2]\n    smoothing_s: 3\n", "segments[0].smoothing_s", 5,
     ("expected <= durations_s[1] = 2 s",)),
    ("segments:\n  - {type: hold, duration_s: 2, smoothing_s: 3}\n", "segments[0].smoothing_s",
     2, ("expected <= duration_s = 2 s",)),
    ("segments:\n  - type: spiral\n    duration_s: 4\n    ramp_s: 3\n", "segments[0].ramp_s", 4,
     ("expected <= duration_s / 2 = 2 s",)),
    ("segments:\n  - type: spiral\n    duration_s: 4\n    omega_rad_s: 0\n    climb_m_s: 0\n",
     "segments[0]", 2, ("does not move",)),
])
def test_inconsistent_segments(tmp_path, text, key, line, needles):
    expect_error(tmp_path, text, key, line, *needles)


def test_speed_exceeding_the_missions_own_limit_names_the_speed_key(tmp_path):
    text = ("segments:\n"
            "  - {type: hold, duration_s: 1}\n"
            "  - {type: hold, duration_s: 1}\n"
            "  - type: waypoints\n"
            "    vertices_m: [[3, 0, 0]]\n"
            "    speed_m_s: 1.5\n"
            "safety:\n"
            "  max_speed_m_s: 1.0\n")
    expect_error(tmp_path, text, "segments[2].speed_m_s", 6,
                 "expected <= safety.max_speed_m_s = 1 m/s (the mission's own limit)", "got 1.5")


def test_peak_speed_above_the_limit_is_caught_on_the_reference(tmp_path):
    # each set-point reached by a 1 s minimum-jerk move: 1.875 * 2 m / 1 s = 3.75 m/s
    text = ("segments:\n  - {type: hold, duration_s: 1}\n  - type: steps\n"
            "    setpoints_m: [[0, 0, 2], [0, 2, 2]]\n    durations_s: [2, 2]\n"
            "    smoothing_s: 1\nsafety:\n  max_speed_m_s: 3.0\n")
    expect_error(tmp_path, text, "segments[1].smoothing_s", 6, "the reference needs 3.750 m/s",
                 "at t = 1.50 s", "expected <= safety.max_speed_m_s = 3 m/s", "got 1.0")


def test_durations_too_short_for_the_speed_limit(tmp_path):
    text = ("segments:\n  - type: waypoints\n    vertices_m: [[4, 0, 0]]\n"
            "    durations_s: [2]\n")   # min-jerk: 1.875 * 4 / 2 = 3.75 m/s > 2 m/s (default)
    expect_error(tmp_path, text, "segments[0].durations_s", 4, "needs 3.750 m/s",
                 "safety.max_speed_m_s = 2 m/s")


def test_too_steep_for_the_tilt_limit(tmp_path):
    text = ("segments:\n  - type: steps\n    setpoints_m: [[3, 0, 0]]\n    durations_s: [2]\n"
            "    smoothing_s: 2\nsafety:\n  max_speed_m_s: 10\n  max_tilt_deg: 10\n")
    expect_error(tmp_path, text, "segments[0].smoothing_s", 5, "needs a tilt of",
                 "expected <= safety.max_tilt_deg = 10 deg")


def test_spiral_leaving_the_geofence(tmp_path):
    text = ("segments:\n  - {type: hold, duration_s: 1}\n"
            "  - {type: spiral, duration_s: 30, ramp_s: 2}\n"
            "safety:\n  geofence: {max_altitude_m: 8}\n")
    expect_error(tmp_path, text, "segments[1]", 3, "leaves the geofence",
                 "cylinder radius 20 m, ceiling 8 m", "at t = ")


def test_box_geofence_and_its_keys(tmp_path):
    seg = "segments:\n  - type: waypoints\n    vertices_m: [[3, 0, 0]]\n    speed_m_s: 0.5\n"
    expect_error(tmp_path, seg + "safety:\n  geofence: {shape: box, min_m: [-2, -2, 0], "
                 "max_m: [2, 2, 5]}\n", "segments[0]", 2, "leaves the geofence", "box")
    expect_error(tmp_path, seg + "safety:\n  geofence:\n    shape: box\n    max_m: [9, 9, 9]\n",
                 "safety.geofence.min_m", 6, "missing required key")
    expect_error(tmp_path, seg + "safety:\n  geofence:\n    min_m: [0, 0, 0]\n",
                 "safety.geofence.min_m", 7, "used only with shape 'box'")
    expect_error(tmp_path, seg + "safety:\n  geofence:\n    shape: box\n    min_m: [0, 0, 0]\n"
                 "    max_m: [1, 1, 0]\n    radius_m: 3\n", "safety.geofence.radius_m", 10,
                 "used only with shape 'cylinder'")
    expect_error(tmp_path, seg + "safety:\n  geofence:\n    shape: box\n    min_m: [0, 0, 0]\n"
                 "    max_m: [1, 1, 0]\n", "safety.geofence.max_m[2]", 9, "expected > min_m[2]")


def test_start_point_outside_the_geofence_or_too_low(tmp_path):
    expect_error(tmp_path, HOLD + "takeoff:\n  altitude_m: 30\n", "takeoff.altitude_m", 5,
                 "outside the geofence")
    expect_error(tmp_path, HOLD + "takeoff:\n  altitude_m: 0.4\n", "takeoff.altitude_m", 5,
                 "expected >= safety.min_altitude_m = 0.5 m")


def test_reference_below_the_minimum_altitude(tmp_path):
    text = ("segments:\n  - type: waypoints\n    vertices_m: [[0, 0, -1.8]]\n    speed_m_s: 0.5\n")
    expect_error(tmp_path, text, "segments[0]", 2, "goes down to",
                 "expected >= safety.min_altitude_m = 0.5 m")


@pytest.mark.parametrize("extra,key,line,needles", [
    ("safety:\n  thrust_min_norm: 0.5\n  thrust_max_norm: 0.4\n", "safety.thrust_max_norm", 6,
     ("expected > safety.thrust_min_norm = 0.5",)),
    ("safety:\n  stale_telemetry_s: 2\n  link_lost_s: 1\n", "safety.link_lost_s", 6,
     ("expected >= safety.stale_telemetry_s = 2 s",)),
    ("loop_rate_hz: 10\nsafety:\n  watchdog_timeout_s: 0.1\n", "safety.watchdog_timeout_s", 6,
     ("expected >= 2 control periods (0.2 s at loop_rate_hz = 10)",)),
])
def test_inconsistent_safety_timings(tmp_path, extra, key, line, needles):
    expect_error(tmp_path, HOLD + extra, key, line, *needles)


@pytest.mark.parametrize("arm,key,line,needles", [
    ("arm:\n  profile: fixed\n  omega_rad_s: 1\n", "arm.omega_rad_s", 6,
     ("used only with profile 'paper_swing'",)),
    ("arm:\n  profile: keyframes\n  times_s: [0, 1]\n", "arm.keyframes_rad", 4,
     ("missing required key",)),
    ("arm:\n  profile: keyframes\n  times_s: [0, 1]\n  keyframes_rad: [[0, 0]]\n",
     "arm.keyframes_rad", 7, ("expected 2 keyframes",)),
    ("arm:\n  profile: keyframes\n  times_s: [0, 1]\n  keyframes_rad: [[0, 0], [0]]\n",
     "arm.keyframes_rad[1]", 7, ("expected a list of 2 joint angles",)),
    ("arm:\n  profile: keyframes\n  times_s: [2, 1]\n  keyframes_rad: [[0, 0], [0, 1]]\n",
     "arm.times_s[1]", 6, ("increasing",)),
    ("arm:\n  profile: keyframes\n  times_s: [0, 9]\n  keyframes_rad: [[0, 0], [0, 1]]\n",
     "arm.times_s[1]", 6, ("expected <= the mission's duration 5 s",)),
])
def test_bad_arm(tmp_path, arm, key, line, needles):
    expect_error(tmp_path, HOLD + arm, key, line, *needles)


# --------------------------------------------------------------------------- gains
# These go through uam_offboard.control.config.gains_from_mapping (the control library).
def test_bad_gain_value_names_the_gain_key_and_line(tmp_path):
    text = HOLD + "controller:\n  name: cngftsm\n  gains:\n    position:\n      alpha: [1, -2, 1]\n"
    expect_error(tmp_path, text, "controller.gains.position.alpha[1]", 8, "expected a value > 0")


def test_unknown_gain_key(tmp_path):
    text = HOLD + "controller:\n  gains:\n    rbf_position:\n      widht: 3\n"
    expect_error(tmp_path, text, "controller.gains.rbf_position.widht", 7, "unknown key")


def test_good_gains_reach_the_controller_config(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text(HOLD + "controller:\n  name: ngftsm\n  gains:\n    rbf_position: {delta: 2.5}\n",
                    encoding="utf-8")
    m = load_mission(path)
    assert m.controller.name == "ngftsm"
    assert m.controller.gains == {"rbf_position": {"delta": 2.5}}
    assert m.controller.config.name == "ngftsm"
    assert m.controller.config.rbf_position.delta == 2.5
