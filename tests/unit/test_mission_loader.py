"""Mission files -> Mission: shipped missions, references r(t) per segment type (continuity,
finite differences), the paper's spiral and square (Eq. 41), plan figures vs closed forms."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.control.types import Reference
from uam_offboard.errors import MissionError
from uam_offboard.mission import Mission, load_mission
from uam_offboard.mission.cli import format_plan
from uam_offboard.mission.plan import tilt_needed_deg
from uam_offboard.mission.trajectory import MIN_JERK_PEAK_ACC, MIN_JERK_PEAK_SPEED

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SHIPPED = ("hover", "square", "spiral", "polygon_1m8")
G = 9.81
H = 1e-5  # [s]


def write(tmp_path: Path, text: str, name: str = "m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def mission_from(tmp_path: Path, segments: str, extra: str = "") -> Mission:
    return load_mission(write(tmp_path, f"segments:\n{segments}{extra}"))


def assert_derivatives(m: Mission, ts, tol_v=2e-6, tol_a=2e-5):
    for t in ts:
        lo, hi, mid = m.reference(t - H), m.reference(t + H), m.reference(t)
        np.testing.assert_allclose((hi.pos_m - lo.pos_m) / (2 * H), mid.vel_m_s, atol=tol_v,
                                   err_msg=f"velocity at t={t}")
        np.testing.assert_allclose((hi.vel_m_s - lo.vel_m_s) / (2 * H), mid.acc_m_s2,
                                   atol=tol_a, err_msg=f"acceleration at t={t}")


def assert_continuous(m: Mission, dt=1e-3, jerk_bound=20.0):
    """Sampled every dt: position, velocity and acceleration change by at most
    (peak speed, peak acceleration, a jerk bound) * dt: no jumps anywhere."""
    plan = m.plan()
    ts = np.arange(-0.5, m.duration_s + 0.5, dt)
    R = [m.reference(float(t)) for t in ts]
    P = np.array([r.pos_m for r in R])
    V = np.array([r.vel_m_s for r in R])
    A = np.array([r.acc_m_s2 for r in R])
    slack = 1.0 + 1e-3  # the plan samples every 5 ms: its peaks are within 1e-4
    assert np.linalg.norm(np.diff(P, axis=0), axis=1).max() <= plan.peak_speed_m_s * dt * slack + 1e-12
    assert np.linalg.norm(np.diff(V, axis=0), axis=1).max() <= plan.peak_acc_m_s2 * dt * slack + 1e-12
    assert np.linalg.norm(np.diff(A, axis=0), axis=1).max() <= jerk_bound * dt


# --------------------------------------------------------------------------- shipped
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_mission_loads_and_is_flyable(name):
    m = load_mission(MISSIONS / f"{name}.yaml")
    assert isinstance(m, Mission) and m.source_file.endswith(f"{name}.yaml")
    plan = m.plan()
    assert plan.discontinuities == ()               # no jumps: smoothed for PX4
    assert plan.peak_speed_m_s <= m.safety.max_speed_m_s
    assert plan.peak_tilt_deg <= m.safety.max_tilt_deg
    assert m.controller.name == "cngftsm" and m.controller.config is not None
    assert 10 <= m.loop_rate_hz <= 250
    r = m.reference(0.0)
    assert isinstance(r, Reference)
    np.testing.assert_allclose(r.pos_m, m.start_pos_m)
    assert_continuous(m, dt=2e-3)


@pytest.mark.parametrize("name", ("hover", "square", "spiral"))
def test_section5_missions_are_30_s_with_the_paper_arm_swing_from_2_m(name):
    m = load_mission(MISSIONS / f"{name}.yaml")
    assert m.duration_s == pytest.approx(30.0)
    np.testing.assert_allclose(m.start_pos_m, [0.0, 0.0, 2.0])
    assert m.sim.disturbance == "paper"
    for t in (0.0, 3.0, 17.0, 29.0):
        r = m.reference(t)
        assert r.arm_rad[0] == pytest.approx(math.sin(0.5 * t))
        assert r.arm_rad[1] == pytest.approx(np.clip(math.cos(0.5 * t), -math.pi / 6, math.pi / 6))


def test_polygon_1m8_is_the_gentle_flight_test():
    m = load_mission(MISSIONS / "polygon_1m8.yaml")
    plan = m.plan()
    np.testing.assert_allclose(m.start_pos_m, [0.0, 0.0, 1.8])
    assert m.sim.wind_gear == 2 and m.controller.name == "cngftsm"
    assert plan.altitude_range_m == pytest.approx((1.8, 1.8))
    assert plan.path_length_m == pytest.approx(3.0, abs=1e-6)   # hexagon, 0.5 m sides
    assert plan.peak_speed_m_s == pytest.approx(0.3)
    assert plan.peak_tilt_deg < 3.0                              # "a few degrees"
    assert plan.peak_jerk_m_s3 == pytest.approx(8 * 0.3**2 / (3 * 0.3), rel=0.02)
    np.testing.assert_allclose(m.reference(m.duration_s + 5).pos_m, m.start_pos_m, atol=1e-9)


def test_shipped_spiral_is_the_paper_curve_shifted_to_the_start_point():
    m = load_mission(MISSIONS / "spiral.yaml")
    for t in np.linspace(2.0, 28.0, 27):   # between the 2 s ramps the clock is w = t - 1 s
        w = t - 1.0
        r = m.reference(t)
        np.testing.assert_allclose(r.pos_m - m.start_pos_m,
                                   [0.5 * math.sin(w), 0.5 * math.cos(w) - 0.5, 0.5 * w],
                                   atol=1e-12)
        np.testing.assert_allclose(r.vel_m_s, [0.5 * math.cos(w), -0.5 * math.sin(w), 0.5],
                                   atol=1e-12)


def test_shipped_square_follows_eq41_smoothed():
    m = load_mission(MISSIONS / "square.yaml")
    corners = [(0, 0, 0), (0, 0, 5), (0, 5, 5), (5, 5, 5), (5, 0, 5), (0, 0, 5)]
    for i, c in enumerate(corners):
        # each set-point is reached smoothing_s = 4 s after its step time and held for 1 s
        t_reached = 5.0 * i + (4.0 if i else 0.0)
        for t in (t_reached, 5.0 * (i + 1)):
            np.testing.assert_allclose(m.reference(t).pos_m - m.start_pos_m, c, atol=1e-12)
    plan = m.plan()
    assert plan.path_length_m == pytest.approx(25.0)
    assert plan.peak_speed_m_s == pytest.approx(MIN_JERK_PEAK_SPEED * 5 / 4, rel=1e-5)
    assert plan.peak_acc_m_s2 == pytest.approx(MIN_JERK_PEAK_ACC * 5 / 16, rel=1e-4)


# --------------------------------------------------------------------------- per segment type
SEGMENTS = {
    "hold": "  - {type: hold, duration_s: 2}\n  - {type: hold, duration_s: 3, position_m: [1, 0, 0], smoothing_s: 2}\n",
    "waypoints_speed": "  - type: waypoints\n    vertices_m: [[1, 0, 0], [1, 1, 0.5], [0, 1, 0]]\n    speed_m_s: 0.6\n    accel_m_s2: 0.4\n",
    "waypoints_durations": "  - type: waypoints\n    vertices_m: [[1, 0, 0], [1, 2, 0]]\n    durations_s: [3, 4]\n",
    "polygon": "  - type: polygon\n    vertices_m: [[0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0.2]]\n    speed_m_s: 0.4\n    laps: 2\n",
    "spiral": "  - {type: spiral, duration_s: 12, radius_m: 0.4, omega_rad_s: 0.8, climb_m_s: 0.2, ramp_s: 3}\n",
    "steps": "  - type: steps\n    setpoints_m: [[0, 0, 0], [0, 0, 1], [1, 0, 1]]\n    durations_s: [1, 4, 4]\n    smoothing_s: 3\n",
}


@pytest.mark.parametrize("kind", sorted(SEGMENTS))
def test_segment_references_are_smooth_and_derivatives_consistent(tmp_path, kind):
    m = mission_from(tmp_path, SEGMENTS[kind])
    assert m.plan().discontinuities == ()
    rng = np.random.default_rng(11)
    assert_derivatives(m, rng.uniform(0.01, m.duration_s - 0.01, 40))
    assert_continuous(m, dt=1e-3)
    # before the start: the start point at rest; after the end: the final point at rest
    r0, r_end = m.reference(-1.0), m.reference(m.duration_s + 1.0)
    np.testing.assert_allclose(r0.pos_m, m.start_pos_m)
    np.testing.assert_allclose(r_end.pos_m, m.reference(m.duration_s).pos_m, atol=1e-12)
    for r in (r0, r_end):
        assert not np.any(r.vel_m_s) and not np.any(r.acc_m_s2)
        assert not np.any(r.arm_rate_rad_s) and not np.any(r.arm_acc_rad_s2)


def test_waypoints_visit_each_vertex_at_rest(tmp_path):
    m = mission_from(tmp_path, SEGMENTS["waypoints_durations"])
    assert m.duration_s == pytest.approx(7.0)
    for t, p in ((3.0, (1, 0, 0)), (7.0, (1, 2, 0))):
        r = m.reference(t)
        np.testing.assert_allclose(r.pos_m - m.start_pos_m, p, atol=1e-12)
        assert np.linalg.norm(r.vel_m_s) < 1e-12 and np.linalg.norm(r.acc_m_s2) < 1e-12


def test_arm_keyframes_are_smooth_and_hit_each_keyframe(tmp_path):
    m = mission_from(tmp_path, "  - {type: hold, duration_s: 10}\n",
                     "arm:\n  profile: keyframes\n  times_s: [1, 4, 8]\n"
                     "  keyframes_rad: [[0, 0], [0.5, -0.3], [0.5, 0.2]]\n")
    for t, q in ((0.0, (0, 0)), (1.0, (0, 0)), (4.0, (0.5, -0.3)), (8.0, (0.5, 0.2)),
                 (9.5, (0.5, 0.2))):
        np.testing.assert_allclose(m.reference(t).arm_rad, q, atol=1e-12)
    for t in np.linspace(1.1, 7.9, 15):
        lo, hi, mid = m.reference(t - H), m.reference(t + H), m.reference(t)
        np.testing.assert_allclose((hi.arm_rad - lo.arm_rad) / (2 * H), mid.arm_rate_rad_s, atol=1e-6)
        np.testing.assert_allclose((hi.arm_rate_rad_s - lo.arm_rate_rad_s) / (2 * H),
                                   mid.arm_acc_rad_s2, atol=1e-5)


# --------------------------------------------------------------------------- the paper
def test_spiral_with_paper_parameters_is_the_paper_formula(tmp_path):
    """Section 5.3: x = 0.5 sin t, y = 0.5 cos t, z = 0.5 t around the start point."""
    m = mission_from(tmp_path, "  - {type: spiral, duration_s: 30, center_m: [0, 0, 0]}\n")
    for t in np.linspace(0.0, 30.0, 121):
        r = m.reference(t)
        np.testing.assert_allclose(r.pos_m - m.start_pos_m,
                                   [0.5 * math.sin(t), 0.5 * math.cos(t), 0.5 * t], atol=1e-12)
        np.testing.assert_allclose(r.acc_m_s2, [-0.5 * math.sin(t), -0.5 * math.cos(t), 0],
                                   atol=1e-12)
    jumps = m.plan().discontinuities
    assert len(jumps) == 2 and "t = 0.00 s" in jumps[0] and "position steps by 0.5 m" in jumps[0]
    assert "velocity steps by 0.707 m/s" in jumps[0]
    assert "t = 30.00 s (at the end" in jumps[-1]


EQ41 = ("  - type: steps\n"
        "    setpoints_m: [[0, 0, 0], [0, 0, 5], [0, 5, 5], [5, 5, 5], [5, 0, 5], [0, 0, 5]]\n"
        "    durations_s: [5, 5, 5, 5, 5, 5]\n")


def test_steps_match_eq41_timing(tmp_path):
    m = mission_from(tmp_path, EQ41, "safety: {max_speed_m_s: 3}\n")
    expect = [(0.0, (0, 0, 0)), (5.0, (0, 0, 0)), (5.0 + 1e-9, (0, 0, 5)), (10.0, (0, 0, 5)),
              (10.0 + 1e-9, (0, 5, 5)), (15.0, (0, 5, 5)), (15.0 + 1e-9, (5, 5, 5)),
              (20.0, (5, 5, 5)), (20.0 + 1e-9, (5, 0, 5)), (25.0, (5, 0, 5)),
              (25.0 + 1e-9, (0, 0, 5)), (30.0, (0, 0, 5)), (40.0, (0, 0, 5))]
    for t, p in expect:
        r = m.reference(t)
        np.testing.assert_allclose(r.pos_m - m.start_pos_m, p, err_msg=f"t={t}")
        assert not np.any(r.vel_m_s)
    plan = m.plan()
    assert plan.duration_s == 30.0 and plan.path_length_m == pytest.approx(25.0)
    assert [d.split(" (")[0] for d in plan.discontinuities] == \
        ["t = 5.00 s", "t = 10.00 s", "t = 15.00 s", "t = 20.00 s", "t = 25.00 s"]
    assert all("position steps by 5 m" in d for d in plan.discontinuities)


def test_steps_smoothing_replaces_each_step_by_a_min_jerk_move(tmp_path):
    m = mission_from(tmp_path, EQ41 + "    smoothing_s: 3\n", "safety: {max_speed_m_s: 5}\n")
    z = lambda t: m.reference(t).pos_m[2] - m.start_pos_m[2]  # noqa: E731
    assert z(5.0) == 0.0 and z(6.5) == pytest.approx(2.5) and z(8.0) == pytest.approx(5.0)
    assert m.reference(6.5).vel_m_s[2] == pytest.approx(MIN_JERK_PEAK_SPEED * 5 / 3)
    assert m.plan().discontinuities == ()


# --------------------------------------------------------------------------- plan closed forms
def test_plan_of_a_square_polygon_with_durations(tmp_path):
    T = 4.0
    m = mission_from(tmp_path, "  - type: polygon\n    vertices_m: [[0, 0, 0], [1, 0, 0], "
                     f"[1, 1, 0], [0, 1, 0]]\n    durations_s: [{T}, {T}, {T}, {T}]\n    laps: 2\n")
    plan = m.plan()
    assert plan.duration_s == pytest.approx(8 * T)
    assert plan.path_length_m == pytest.approx(8.0, rel=1e-9)       # 2 laps of 4 m
    assert plan.peak_speed_m_s == pytest.approx(MIN_JERK_PEAK_SPEED / T, rel=1e-6)
    assert plan.peak_acc_m_s2 == pytest.approx(MIN_JERK_PEAK_ACC / T**2, rel=1e-4)
    a = MIN_JERK_PEAK_ACC / T**2
    assert plan.peak_tilt_deg == pytest.approx(math.degrees(math.atan(a / G)), rel=1e-4)
    assert plan.peak_jerk_m_s3 == pytest.approx(60 / T**3, rel=0.01)
    assert plan.segments[0].path_length_m == pytest.approx(8.0)
    np.testing.assert_allclose(m.reference(2 * T).pos_m - m.start_pos_m, [1, 1, 0], atol=1e-12)


def test_plan_of_a_square_polygon_with_speed(tmp_path):
    # side 1 m, V = 0.5 m/s, a = 0.5 m/s^2: ramps Ta = 1.5 V/a = 1.5 s covering V Ta / 2 each
    m = mission_from(tmp_path, "  - type: polygon\n    vertices_m: [[0, 0, 0], [1, 0, 0], "
                     "[1, 1, 0], [0, 1, 0]]\n    speed_m_s: 0.5\n    accel_m_s2: 0.5\n")
    side_s = 2 * 1.5 + (1.0 - 0.5 * 1.5) / 0.5
    plan = m.plan()
    assert plan.duration_s == pytest.approx(4 * side_s)
    assert plan.path_length_m == pytest.approx(4.0)
    assert plan.peak_speed_m_s == pytest.approx(0.5)
    assert plan.peak_acc_m_s2 == pytest.approx(0.5, rel=1e-5)
    assert plan.peak_tilt_deg == pytest.approx(math.degrees(math.atan(0.5 / G)), rel=1e-5)


def test_plan_of_a_spiral_and_vertical_acceleration_in_the_tilt(tmp_path):
    m = mission_from(tmp_path, "  - {type: spiral, duration_s: 10, radius_m: 1.0, "
                     "omega_rad_s: 1.5, climb_m_s: 0.3}\n", "safety: {max_speed_m_s: 3}\n")
    plan = m.plan()
    assert plan.path_length_m == pytest.approx(10 * math.hypot(1.5, 0.3), rel=1e-6)
    assert plan.peak_speed_m_s == pytest.approx(math.hypot(1.5, 0.3))
    assert plan.peak_acc_m_s2 == pytest.approx(1.5**2)
    assert plan.peak_tilt_deg == pytest.approx(math.degrees(math.atan(1.5**2 / G)), rel=1e-9)
    assert plan.altitude_range_m == pytest.approx((2.0, 5.0))
    # a 45 deg climb (min-jerk, 4 s): accelerating upwards needs atan(a / (g + a)), braking
    # the climb atan(a / (g - a)), with a the peak of each axis' acceleration
    up = mission_from(tmp_path, "  - type: waypoints\n    vertices_m: [[2, 0, 2]]\n"
                      "    durations_s: [4]\n", "safety: {max_speed_m_s: 3}\n")
    a = MIN_JERK_PEAK_ACC * 2 / 16
    t_acc = 4 * (0.5 - math.sqrt(3) / 6)
    assert tilt_needed_deg(up.reference(t_acc).acc_m_s2) == pytest.approx(
        math.degrees(math.atan(a / (G + a))))
    assert up.plan().peak_tilt_deg == pytest.approx(math.degrees(math.atan(a / (G - a))), rel=1e-5)


def test_plan_text_and_json_name_the_figures(tmp_path):
    m = load_mission(MISSIONS / "polygon_1m8.yaml")
    text = format_plan(m.plan())
    for word in ("duration", "path length", "peak speed", "peak acceleration", "tilt",
                 "polygon", "cngftsm", "100 Hz", "geofence", "wind gear 2"):
        assert word in text
    d = m.plan().as_dict()
    assert d["segments"][1]["type"] == "polygon" and d["sim"]["wind_gear"] == 2


# --------------------------------------------------------------------------- the rest of the API
def test_overrides_layer_over_the_file(tmp_path):
    path = MISSIONS / "polygon_1m8.yaml"
    m = load_mission(path, {"sim.wind_gear": 1, "controller": {"name": "smpid"},
                            "loop_rate_hz": 250})
    assert m.sim.wind_gear == 1 and m.controller.name == "smpid" and m.loop_rate_hz == 250
    assert m.source_file == str(path) and m.sim.seed == 1          # the rest is the file's
    with pytest.raises(MissionError, match=r"polygon_1m8\.yaml \(overrides: sim\.wind_gear\): "
                       r"sim\.wind_gear: expected one of \[0, 1, 2\], got 7"):
        load_mission(path, {"sim.wind_gear": 7})
    with pytest.raises(MissionError, match=r"list items cannot be overridden"):
        load_mission(path, {"segments[0].duration_s": 1})


def test_reference_nan_time_is_invalid_not_a_guess():
    m = load_mission(MISSIONS / "hover.yaml")
    r = m.reference(float("nan"))
    assert np.all(np.isnan(r.pos_m)) and np.all(np.isnan(r.arm_rad))


def test_segment_at_and_segment_starts():
    m = load_mission(MISSIONS / "polygon_1m8.yaml")
    assert m.segment_starts_s == pytest.approx((0.0, 3.0, m.duration_s - 3.0))
    assert [m.segment_at(t) for t in (-1, 0, 2.9, 3.1, 10, m.duration_s - 1, 1e6)] == \
        [0, 0, 0, 1, 1, 2, 2]


def test_approach_is_a_gentle_move_to_the_start_point():
    m = load_mission(MISSIONS / "polygon_1m8.yaml")
    ap = m.approach([0.0, 0.0, 0.0])
    assert ap.duration_s == pytest.approx(MIN_JERK_PEAK_SPEED * 1.8 / m.takeoff.climb_speed_m_s)
    np.testing.assert_allclose(ap.reference(0.0).pos_m, [0, 0, 0])
    np.testing.assert_allclose(ap.reference(ap.duration_s).pos_m, m.start_pos_m)
    assert ap.reference(ap.duration_s / 2).vel_m_s[2] == pytest.approx(m.takeoff.climb_speed_m_s)
    np.testing.assert_allclose(ap.reference(ap.duration_s + 1).vel_m_s, 0.0)
    assert m.approach(m.start_pos_m).duration_s == 0.0


def test_mission_is_frozen_and_its_start_point_read_only():
    m = load_mission(MISSIONS / "hover.yaml")
    with pytest.raises(AttributeError):
        m.duration_s = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        m.start_pos_m[0] = 1.0
    r = m.reference(1.0)
    r.pos_m[0] = 99.0                       # a caller may modify what it gets
    assert m.reference(1.0).pos_m[0] == 0.0


def test_mission_package_stays_pure():
    """No event loop, sockets, clock, logging or MAVLink in the mission core (import boundary)."""
    import ast
    import subprocess
    import sys

    banned = {"asyncio", "socket", "time", "logging", "threading", "mavsdk", "pymavlink"}
    pkg = Path(__file__).resolve().parents[2] / "uam_offboard" / "mission"
    for src in pkg.glob("*.py"):
        for node in ast.walk(ast.parse(src.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not {n.split(".")[0] for n in names} & banned, f"{src.name} imports {names}"
    code = ("import sys, uam_offboard.mission as m; m.load_mission(sys.argv[1]).reference(1.0);"
            "print(sorted(x for x in ('asyncio', 'mavsdk', 'pymavlink') if x in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(MISSIONS / "hover.yaml")],
                         capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"
