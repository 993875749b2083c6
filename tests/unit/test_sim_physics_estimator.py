"""The simulator's state estimate (sim/estimator.py) and wind schedule (sim/wind.py): the
statistics of each error term, the delay, seeds, 'ideal' = truth, PX4's inner loops flying on
the estimate, MAVLink telemetry carrying it, the schedule switching at its times, and the
sensor-profile / schedule keys of missions and of ``uam-offboard sim``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.errors import ConfigError, MissionError
from uam_offboard.mission import load_mission
from uam_offboard.mission.schema import SENSOR_PROFILE_NAMES, SimSpec
from uam_offboard.model.params import UamParams
from uam_offboard.sim.commander import Commander
from uam_offboard.sim.endpoint import Home, Telemetry, mavlink
from uam_offboard.sim.estimator import (
    DEFAULT_SENSOR_PROFILE,
    SENSOR_PROFILES,
    EstimatorParams,
    butterworth2_coefficients,
    sensor_profile,
)
from uam_offboard.sim.server import SimConfig
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle, sim_vehicle_options
from uam_offboard.sim.wind import WindSchedule

P = UamParams.paper()
HOLD_NED = np.array([0.0, 0.0, -2.0])


def hovering(sensors, seed=0, **kw):
    v = SimVehicle(P, PropulsionParams(), sensors=sensors, seed=seed, **kw)
    v.reset(pos_ned_m=tuple(HOLD_NED))
    v.command_position(HOLD_NED, None, 0.0)
    return v


def errors(v, n, every=1):
    """n samples (every ``every`` steps) of estimate - truth: pos, vel, att (rad), rates."""
    out = {"pos": [], "vel": [], "att": [], "rates": []}
    for _ in range(n):
        v.step(every)
        out["pos"].append(v.pos_ned_m - v.truth_pos_ned_m)
        out["vel"].append(v.vel_ned_m_s - v.truth_vel_ned_m_s)
        e = v.euler_ned_rad - v.truth_euler_ned_rad
        out["att"].append((e + math.pi) % (2 * math.pi) - math.pi)
        out["rates"].append(v.omega_frd_rad_s - v.truth_omega_frd_rad_s)
    return {k: np.array(x) for k, x in out.items()}


# --------------------------------------------------------------------------- ideal
def test_ideal_reports_the_truth_exactly_in_wind():
    v = hovering("ideal", wind_gear=2, turbulence=True, seed=4)
    for _ in range(50):
        v.step(37)
        assert np.array_equal(v.pos_ned_m, v.truth_pos_ned_m)
        assert np.array_equal(v.vel_ned_m_s, v.truth_vel_ned_m_s)
        assert np.allclose(v.omega_frd_rad_s, v.truth_omega_frd_rad_s, rtol=0, atol=1e-15)
        assert np.allclose(v.q_ned, v.truth_q_ned, atol=1e-15)
        assert np.allclose(v.x_est_zup, v.x_zup, atol=1e-12)


def test_the_default_profile_is_the_indoor_lab_and_simvehicle_alone_is_ideal():
    assert DEFAULT_SENSOR_PROFILE == "indoor_mocap"
    assert SimConfig().sensors == "indoor_mocap" and SimSpec().sensors == "indoor_mocap"
    assert SimVehicle(P, PropulsionParams()).sensors.ideal


# --------------------------------------------------------------------------- statistics
def test_white_noise_has_the_profile_std_on_every_channel():
    sp = EstimatorParams(pos_noise_m=(0.01, 0.02), vel_noise_m_s=(0.03, 0.05),
                         att_noise_rad=(0.004, 0.008), gyro_noise_rad_s=0.02,
                         gyro_cutoff_hz=0.0)
    e = errors(hovering(sp, seed=2), 4000, every=3)
    assert e["pos"].std(0) == pytest.approx([0.01, 0.01, 0.02], rel=0.06)
    assert e["vel"].std(0) == pytest.approx([0.03, 0.03, 0.05], rel=0.06)
    assert e["att"].std(0) == pytest.approx([0.004, 0.004, 0.008], rel=0.08)
    assert e["rates"].std(0) == pytest.approx([0.02, 0.02, 0.02], rel=0.06)
    assert np.all(np.abs(e["pos"].mean(0)) < 0.002)             # no bias: zero mean


def test_gyro_low_pass_is_px4s_butterworth_and_cuts_the_noise():
    b0, b1, b2, a1, a2 = butterworth2_coefficients(40.0, 1000.0)
    assert (b0 + b1 + b2) / (1.0 + a1 + a2) == pytest.approx(1.0)      # unit DC gain
    z = np.exp(-2j * math.pi * 40.0 / 1000.0)                           # -3 dB at cutoff
    h = (b0 + b1 * z + b2 * z * z) / (1.0 + a1 * z + a2 * z * z)
    assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    raw = EstimatorParams(gyro_noise_rad_s=0.02, gyro_cutoff_hz=0.0)
    filt = EstimatorParams(gyro_noise_rad_s=0.02, gyro_cutoff_hz=40.0)
    s_raw = errors(hovering(raw, seed=5), 3000, every=2)["rates"].std()
    s_f = errors(hovering(filt, seed=5), 3000, every=2)["rates"].std()
    # noise bandwidth of a 2nd-order Butterworth: 1.11 fc = 44 Hz of the 500 Hz Nyquist band
    assert s_f / s_raw == pytest.approx(math.sqrt(1.11 * 40.0 / 500.0), rel=0.15)


def test_position_bias_wanders_within_its_bound_and_velocity_error_is_its_rate():
    sig, tau = 0.05, 0.5
    sp = EstimatorParams(pos_bias_m=(sig, sig), pos_bias_tau_s=tau, bias_bound_sigma=2.0)
    v = hovering(sp, seed=7)
    e = errors(v, 30000, every=1)                  # 30 s of 1 ms steps: 60 tau
    ep, ev = e["pos"], e["vel"]
    assert np.abs(ep).max() <= 2.0 * sig + 1e-12                   # clipped at 2 sigma
    assert ep.std(0) == pytest.approx([sig] * 3, rel=0.3)          # and it does wander there
    assert np.all((ep > 0.5 * sig).any(0)) and np.all((ep < -0.5 * sig).any(0))
    # velocity error = d/dt position error (an EKF's errors are consistent)
    # (except at the instants where the clip stops it)
    d = np.diff(ep, axis=0) / v.dt_s
    free = (np.abs(ep[1:]) < 2.0 * sig - 1e-9) & (np.abs(ep[:-1]) < 2.0 * sig - 1e-9)
    assert free.mean() > 0.99
    assert d[free] == pytest.approx(ev[1:][free], abs=1e-9)


def test_attitude_and_gyro_biases_are_bounded_gauss_markov():
    sp = EstimatorParams(att_bias_rad=(0.01, 0.02), att_bias_tau_s=0.3, gyro_bias_rad_s=0.005,
                         gyro_bias_tau_s=0.3, gyro_cutoff_hz=0.0, bias_bound_sigma=3.0)
    e = errors(hovering(sp, seed=3), 6000, every=5)
    # (Euler differences of a small body rotation: within 2 % of the clipped angles)
    assert np.all(np.abs(e["att"]).max(0) <= 1.02 * np.array([0.03, 0.03, 0.06]))
    assert e["att"].std(0) == pytest.approx([0.01, 0.01, 0.02], rel=0.3)
    assert np.abs(e["rates"]).max() <= 0.015 + 1e-9
    assert e["rates"].std() == pytest.approx(0.005, rel=0.3)


def test_position_estimate_is_the_truth_delayed():
    sp = EstimatorParams(delay_posvel_s=0.05, delay_att_s=0.02, gyro_cutoff_hz=0.0)
    v = SimVehicle(P, PropulsionParams(), sensors=sp)
    v.reset(pos_ned_m=(0.0, 0.0, -2.0))
    v.command_position((3.0, 0.0, -2.0), None, 0.0)    # moving: the delay shows
    pos, q = [], []
    for _ in range(600):
        v.step(1)
        pos.append((v.truth_pos_ned_m, v.pos_ned_m))
        q.append((v.truth_q_ned, v.q_ned))
    for k in range(100, 600, 50):
        assert np.array_equal(pos[k][1], pos[k - 50][0])           # 50 steps = 50 ms old
        assert np.allclose(q[k][1], q[k - 20][0], atol=1e-12)      # 20 ms old
    assert np.linalg.norm(pos[400][1] - pos[400][0]) > 1e-3         # and that is visible


def test_same_seed_same_estimate_whatever_the_chunking_other_seed_differs():
    def run(seed, chunks):
        v = hovering("gps_outdoor", seed=seed, wind_gear=1)
        for n in chunks:
            v.step(n)
        return v.pos_ned_m, v.q_ned, v.omega_frd_rad_s, v.x_zup

    a = run(3, [2000])
    b = run(3, [1, 999, 7, 993])
    c = run(4, [2000])
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_the_wind_of_a_seed_does_not_depend_on_the_sensor_profile():
    winds = []
    for prof in ("ideal", "gps_outdoor"):
        v = SimVehicle(P, PropulsionParams(), sensors=prof, wind_gear=2, seed=9)
        v.step(3000)                                   # idle on the ground
        winds.append(v.truth.wind_ned_m_s)
    assert np.array_equal(*winds)


# --------------------------------------------------------------------------- inner loops
def test_position_hold_flies_on_the_estimate_not_the_truth():
    sp = EstimatorParams(pos_bias_m=(0.3, 0.2), pos_bias_tau_s=3000.0)   # ~constant offset
    v = hovering(sp, seed=1)
    v.step(12000)
    bias = v.pos_ned_m - v.truth_pos_ned_m
    assert np.abs(bias).max() > 0.05
    assert v.pos_ned_m == pytest.approx(HOLD_NED, abs=0.01)            # PX4 holds its estimate
    assert v.truth_pos_ned_m == pytest.approx(HOLD_NED - bias, abs=0.01)  # the vehicle is off


def test_attitude_loop_flies_on_the_estimate():
    sp = EstimatorParams(att_bias_rad=(0.05, 0.05), att_bias_tau_s=3000.0, gyro_cutoff_hz=0.0)
    v = hovering(sp, seed=2)
    v.step(200)
    hover_u = PropulsionParams().hover_thrust_norm
    v.command_attitude((1.0, 0.0, 0.0, 0.0), hover_u)                 # "level"
    v.step(1500)
    est, tru = v.euler_ned_rad, v.truth_euler_ned_rad
    assert abs(est[0]) < 0.005 and abs(est[1]) < 0.005               # the estimate is level
    assert max(abs(tru[0]), abs(tru[1])) > 0.02                      # the airframe is not


def test_rate_loop_flies_on_the_gyro():
    sp = EstimatorParams(gyro_bias_rad_s=0.05, gyro_bias_tau_s=3000.0, gyro_cutoff_hz=40.0)
    v = hovering(sp, seed=6)
    v.command_rates((0.0, 0.0, 0.0), PropulsionParams().hover_thrust_norm)
    v.step(300)
    assert v.omega_frd_rad_s == pytest.approx([0.0] * 3, abs=0.01)   # the gyro reads zero ...
    bias = v._es[22:25]                                               # (FLU) E_BG
    assert np.linalg.norm(bias) > 0.03
    # ... while the body turns at minus the bias (FRD = FLU with y, z negated)
    assert v.truth_omega_frd_rad_s == pytest.approx(-bias * [1, -1, -1], abs=0.01)


def test_mavlink_state_messages_carry_the_estimate():
    v = hovering(EstimatorParams(pos_bias_m=(0.2, 0.2), pos_bias_tau_s=3000.0), seed=8)
    v.step(2000)
    tel = Telemetry(v, Commander(v), home=Home(), sysid=1)
    (lp,) = tel.build(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, v.t_s)
    got = np.array([lp.x, lp.y, lp.z])
    assert got == pytest.approx(v.pos_ned_m, abs=1e-5)
    assert np.abs(got - v.truth_pos_ned_m).max() > 0.05


# --------------------------------------------------------------------------- wind schedule
def test_schedule_switches_gears_at_its_times_whatever_the_chunking():
    sched = WindSchedule.parse("0:0,0.5:1,1.2:2+turb", origin="start")

    def run(chunks):
        v = SimVehicle(P, PropulsionParams(), wind_schedule=sched, seed=1)
        seen = []
        for n in chunks:
            v.step(n)
            seen.append((round(v.t_s, 6), v.wind_gear, v.turbulence))
        return v, seen

    v1, seen = run([1] * 1500)
    switch = {g: next(t for t, gg, _ in seen if gg == g) for g in (1, 2)}
    assert switch == {1: 0.5, 2: 1.2}
    assert all(tb == (t >= 1.2) for t, _, tb in seen)
    v2, _ = run([1500])                                     # one call crosses both steps
    assert v2.wind_gear == 2 and v2.turbulence
    assert np.array_equal(v1.truth.wind_ned_m_s, v2.truth.wind_ned_m_s)


def test_takeoff_origin_waits_for_lift_off():
    sched = WindSchedule.parse("0:1,2:2")
    v = SimVehicle(P, PropulsionParams(), wind_schedule=sched)
    v.step(1000)
    assert v.wind_schedule_t0_s is None and v.wind_gear == 0        # on the ground: calm
    v.command_position((0.0, 0.0, -1.0), None, 0.0)
    for _ in range(100):
        v.step(10)                                  # (lift-off is seen per step() call)
    t0 = v.wind_schedule_t0_s
    assert t0 is not None and 1.0 < t0 < 2.0 and v.wind_gear == 1
    v.step(int(round((t0 + 2.0 - v.t_s) / v.dt_s)) + 1)
    assert v.wind_gear == 2


def test_schedule_text_round_trip_and_errors():
    s = WindSchedule.parse("0:0, 14:1,22:2+turb")
    assert s.steps == ((0.0, 0, False), (14.0, 1, False), (22.0, 2, True))
    assert WindSchedule.parse(s.text()) == s and s.final_gear == 2
    assert s.at(13.9) == (0, False) and s.at(14.0) == (1, False) and s.at(30) == (2, True)
    for bad, msg in [("0:0,5:3", "gear 0, 1 or 2"), ("5:1,2:2", "increasing"),
                     ("0-1", "T:GEAR"), ("0:1+wind", "T:GEAR")]:
        with pytest.raises(ValueError, match=msg):
            WindSchedule.parse(bad)


# --------------------------------------------------------------------------- keys
def test_profile_names_agree_everywhere():
    from uam_offboard.sim.cli import register

    assert set(SENSOR_PROFILES) == set(SENSOR_PROFILE_NAMES) >= {"ideal", "indoor_mocap",
                                                                 "gps_outdoor"}
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    sim = ap.parse_args(["sim", "--sensors", "gps_outdoor"])
    assert sim.sensors == "gps_outdoor"
    for name, p in SENSOR_PROFILES.items():
        assert p.name == name and sensor_profile(name) is p
        assert p.ideal == (name == "ideal")
    with pytest.raises(ValueError, match="sensors: expected one of"):
        sensor_profile("lidar")


def test_sim_cli_schedule_flags_and_conflicts():
    from uam_offboard.sim.cli import build_config, register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    cfg = build_config(ap.parse_args(["sim", "--wind-schedule", "0:0,10:2", "--wind-from",
                                      "start", "--sensors", "ideal", "--wind-direction", "0"]))
    opts = cfg.vehicle_options()
    assert opts["sensors"] == "ideal" and opts["wind"].wind_to_azimuth_deg == 0.0
    assert opts["wind_schedule"] == WindSchedule(((0.0, 0, False), (10.0, 2, False)), "start")
    with pytest.raises(ConfigError, match="--wind-schedule or --wind"):
        build_config(ap.parse_args(["sim", "--wind", "1", "--wind-schedule", "0:2"]))
    with pytest.raises(ConfigError, match="increasing"):
        build_config(ap.parse_args(["sim", "--wind-schedule", "5:1,1:2"]))
    with pytest.raises(ConfigError, match="sensors"):
        build_config(argparse.Namespace(sensors="lidar"))


def test_polygon_mission_flies_the_papers_schedule(tmp_path):
    m = load_mission("missions/polygon_1m8.yaml")
    s = m.sim
    assert s.sensors == "indoor_mocap" and s.wind_gear == 2
    assert [(st.at_s, st.gear) for st in s.wind_schedule] == [(0.0, 0), (14.0, 1), (22.0, 2)]
    args = s.sim_args()
    assert args[args.index("--wind-schedule") + 1] == "0:0,14:1,22:2" and "--wind" not in args
    opts = sim_vehicle_options(s)
    assert opts["wind_schedule"].origin == "takeoff"
    assert sim_vehicle_options(s, constant_wind=True)["wind_schedule"] is None
    # fly --wind G: a constant gear replaces the schedule
    c = load_mission("missions/polygon_1m8.yaml", {"sim.wind_gear": 1})
    assert c.sim.wind_schedule is None and c.sim.sim_args()[-2:] == ["--wind", "1"]
    # ... but in a file, a wind_gear that is not the schedule's last gear is a mistake
    text = Path("missions/polygon_1m8.yaml").read_text(encoding="utf-8")
    bad = tmp_path / "p.yaml"
    bad.write_text(text.replace("  wind_gear: 2 ", "  wind_gear: 1 "), encoding="utf-8")
    with pytest.raises(MissionError, match="the gear the wind_schedule ends in"):
        load_mission(bad)


def _mission_with_sim(tmp_path, sim_yaml: str):
    text = Path("missions/hover.yaml").read_text(encoding="utf-8")
    head = text[:text.index("\nsim:")]
    p = tmp_path / "m.yaml"
    p.write_text(head + "\nsim:\n" + sim_yaml, encoding="utf-8")
    return p


def test_mission_sim_section_errors_name_the_key(tmp_path):
    p = _mission_with_sim(tmp_path, "  wind_schedule:\n    - {at_s: 5, gear: 1}\n"
                          "    - {at_s: 2, gear: 2}\n")
    with pytest.raises(MissionError, match=r"wind_schedule\[1\]\.at_s: expected times "
                       "increasing"):
        load_mission(p)
    p = _mission_with_sim(tmp_path, "  wind_schedule:\n    - {at_s: 0, gear: 4}\n")
    with pytest.raises(MissionError, match=r"sim\.wind_schedule\[0\]\.gear"):
        load_mission(p)
    p = _mission_with_sim(tmp_path, "  sensors: lidar\n")
    with pytest.raises(MissionError, match=r"sim\.sensors"):
        load_mission(p)
    p = _mission_with_sim(tmp_path, "  wind_schedule:\n    - {at_s: 0, gear: 1}\n"
                          "    - {at_s: 3, gear: 2, turbulence: true}\n  turbulence: false\n")
    m = load_mission(p)
    assert m.sim.wind_gear == 2 and m.sim.wind_schedule_text() == "0:1,3:2+turb"


def test_land_detector_reads_the_estimated_velocity():
    def land(sensors):
        v = SimVehicle(P, PropulsionParams(), sensors=sensors, seed=1)
        v.reset(pos_ned_m=(0.0, 0.0, -1.0))
        v.command_position((0.0, 0.0, math.nan), (math.nan, math.nan, 0.7), 0.0)  # PX4's land
        for _ in range(100):
            v.step(100)
            if v.landed:
                return v.t_s, v
        return None, v

    t_ideal, v = land("ideal")
    assert t_ideal is not None and v.on_ground
    # the same descent with a vertical velocity estimate noisier than LNDMC_Z_VEL_MAX: the
    # vehicle is on the ground, the detector (reading the estimate) never agrees
    t_noisy, v = land(EstimatorParams(vel_noise_m_s=(0.0, 1.0)))
    assert t_noisy is None and v.on_ground
