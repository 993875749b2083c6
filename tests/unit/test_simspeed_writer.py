"""The written run (``campaign --run K --write-mission``) carries the whole draw: for every
factor the mission or the simulator can express, the simulator that ``fly --sim
--sim-config`` starts from the written files builds the same vehicle (model, propulsion,
wind, PX4 gains, servo, estimator, schedule, seed), the same PX4 look-alike (MPC_THR_HOVER,
joint telemetry) and the app flies the same mission (start point, rate, lead) as the
in-process run of that draw (issue 13 item 1; the writer of item 2). The link model's
factors are named as not expressed."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import uam_offboard.app.offline as offline
from uam_offboard.campaign.adapter import LINK_MODEL_FACTORS, fly_run
from uam_offboard.campaign.cli import EXPRESSIBLE, write_mission
from uam_offboard.campaign.spec import FACTORS, spec_from_mapping
from uam_offboard.errors import ConfigError
from uam_offboard.mission import load_mission
from uam_offboard.sim import cli as sim_cli
from uam_offboard.sim.commander import mavlink
from uam_offboard.sim.launch import sim_settings_args
from uam_offboard.sim.server import SimServer, load_sim_settings

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")

NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT

#: a value away from the default for every factor the written files can carry
MOVED = {
    "wind_gear": 2, "turbulence": True, "disturbance": "paper", "rate_hz": 50.0,
    "attitude_lead_s": 0.05, "estimator_profile": "gps_outdoor",
    "wind_schedule": "0:0,2:1+turb,4:2", "initial_offset_m": 0.3,
    "initial_offset_direction_deg": 45.0, "body_mass_scale": 1.05, "link_mass_scale": 1.1,
    "link_length_scale": 1.03, "inertia_scale": 1.2, "hover_thrust_error_frac": 0.06,
    "motor_time_constant_s": 0.05, "arm_servo_lag_s": 0.3, "arm_servo_rate_max_rad_s": 2.0,
    "arm_telemetry": False, "wind_speed_m_s": 3.0, "wind_direction_deg": 200.0,
    "gust_sigma_scale": 1.4, "turbulence_w20_m_s": 4.0, "att_p_scale": 1.1,
    "rate_p_scale": 0.9, "rate_i_scale": 1.2, "rate_d_scale": 0.7,
}
#: a factor that only acts together with another one
WITH = {"initial_offset_direction_deg": {"initial_offset_m": 0.3}}


def one_run(**fixed):
    s = spec_from_mapping({"seed": 3, "missions": [HOVER], "controllers": ["cngftsm"],
                           "robustness": False, "factors": fixed}, file="t.yaml")
    return s.runs_for(0)[0]


class _Seen(Exception):
    pass


def in_process(monkeypatch, run) -> dict:
    """What the in-process run hands the loop: the mission, the options, the app's
    propulsion (its hover-thrust belief, also the Commander's MPC_THR_HOVER) and the
    vehicle the loop builds (then the flight is stopped: this is about the hand-over)."""
    seen: dict = {}
    real = offline.fly_offline

    def fake(m, params=None, propulsion=None, options=None):
        seen.update(mission=m, options=options, propulsion=propulsion)
        inner = options.vehicle_factory

        def factory(*a, **kw):
            seen["vehicle"] = inner(*a, **kw)
            raise _Seen
        try:
            real(m, params, propulsion, dataclasses.replace(options, vehicle_factory=factory))
        except _Seen:
            pass
        raise _Seen
    monkeypatch.setattr(offline, "fly_offline", fake)
    fly_run(run)
    monkeypatch.setattr(offline, "fly_offline", real)
    return seen


def over_mavlink(path: Path) -> dict:
    """What ``fly PATH --sim --sim-config PATH.sim.yaml`` builds: the mission, and the sim
    from the mission's sim flags plus the settings file (app/cli.py _fly_with_sim)."""
    m = load_mission(path)
    sim_path = path.with_suffix(".sim.yaml")
    args = [*m.sim.sim_args(), *sim_settings_args(sim_path), "--offboard-local-port", "0",
            "--gcs-local-port", "0", "--offboard-port", "1", "--gcs-port", "1"]
    parser = argparse.ArgumentParser()
    sim_cli.register(parser.add_subparsers())
    cfg = sim_cli.build_config(parser.parse_args(["sim", *args]))
    server = SimServer(cfg)
    server.open()
    try:
        inst = server.instances[0]
        return {"mission": m, "vehicle": inst.vehicle,
                "mpc_thr_hover": inst.commander.params["MPC_THR_HOVER"],
                "suppressed": inst.suppressed}
    finally:
        server.close()


def fingerprint(v) -> dict:
    """Everything of a SimVehicle that a factor can move."""
    sched = v.wind_schedule
    return {"params": v.params, "propulsion": v.propulsion, "wind": v.wind_params,
            "attitude_gains": v.attitude_gains, "arm_servo": v.arm_servo,
            "position_gains": v.position_gains, "sensors": v.sensors,
            "schedule": None if sched is None else (sched.steps, sched.origin),
            "gear": v._gear, "turbulence": v.turbulence, "disturbance": v.disturbance,
            "seed": v._seed, "arm_mode": v.arm_mode, "cfg": tuple(v._cfg),
            "attg": tuple(v._attg)}


def both(monkeypatch, tmp_path, **factors):
    run = one_run(**factors)
    ip = in_process(monkeypatch, run)
    path = write_mission(run, tmp_path)
    return run, ip, over_mavlink(path), path


def assert_same_flight(run, ip, mv):
    assert fingerprint(mv["vehicle"]) == fingerprint(ip["vehicle"])
    assert mv["mpc_thr_hover"] == ip["propulsion"].hover_thrust_norm
    tel = ip["options"].arm_telemetry
    assert (NAMED_VALUE_FLOAT in mv["suppressed"]) is (not tel)     # the joints' stream
    m_ip, m_mv = ip["mission"], mv["mission"]
    np.testing.assert_array_equal(m_mv.start_pos_m, m_ip.start_pos_m)
    o = ip["options"]
    assert m_mv.loop_rate_hz == (o.rate_hz or m_ip.loop_rate_hz)
    lead = o.attitude_lead_s if o.attitude_lead_s is not None else \
        m_ip.controller.attitude_lead_s
    assert m_mv.controller.attitude_lead_s == lead
    assert m_mv.controller.name == m_ip.controller.name
    assert dict(m_mv.controller.gains) == dict(m_ip.controller.gains)
    assert m_mv.sim.seed == run.sim_seed


def test_every_factor_is_written_or_named_as_not_expressed():
    assert set(EXPRESSIBLE) | set(LINK_MODEL_FACTORS) == set(FACTORS)
    assert not set(EXPRESSIBLE) & set(LINK_MODEL_FACTORS)
    assert set(MOVED) == set(EXPRESSIBLE)


def test_the_default_draw_flies_the_same_both_ways(monkeypatch, tmp_path):
    run, ip, mv, path = both(monkeypatch, tmp_path)
    assert_same_flight(run, ip, mv)
    assert load_sim_settings(path.with_suffix(".sim.yaml")).given == {}


@pytest.mark.parametrize("name", sorted(MOVED))
def test_each_written_factor_reaches_the_sim_as_in_process(monkeypatch, tmp_path, name):
    """Moved alone (with its partner where it needs one), the factor changes the flight in
    process, and the simulator built from the written files is that same flight."""
    extra = WITH.get(name, {})
    base_run, base_ip, _, _ = both(monkeypatch, tmp_path / "base", **extra)
    run, ip, mv, path = both(monkeypatch, tmp_path / "moved", **extra, **{name: MOVED[name]})
    assert_same_flight(run, ip, mv)
    # and the factor did move something (else this test could not fail)
    moved = (fingerprint(ip["vehicle"]) != fingerprint(base_ip["vehicle"])
             or ip["propulsion"] != base_ip["propulsion"]
             or ip["options"].arm_telemetry != base_ip["options"].arm_telemetry
             or ip["options"].rate_hz != base_ip["options"].rate_hz
             or ip["options"].attitude_lead_s != base_ip["options"].attitude_lead_s
             or not np.array_equal(ip["mission"].start_pos_m, base_ip["mission"].start_pos_m))
    assert moved, name
    st = json.loads(path.with_suffix(".settings.json").read_text())
    assert name in st["expressed"] and st["not_expressed"] == {}
    assert st["fly"].endswith(f"--sim-config {path.with_suffix('.sim.yaml')}")


def test_the_link_models_factors_are_named_in_both_headers(tmp_path):
    run = one_run(setpoint_jitter_s=0.003, telemetry_loss_frac=0.01, body_mass_scale=1.02)
    path = write_mission(run, tmp_path)
    st = json.loads(path.with_suffix(".settings.json").read_text())
    assert set(st["not_expressed"]) == {"setpoint_jitter_s", "telemetry_loss_frac"}
    for p in (path, path.with_suffix(".sim.yaml")):
        head = p.read_text().splitlines()[:3]
        assert any("setpoint_jitter_s=0.003" in x and "telemetry_loss_frac=0.01" in x
                   for x in head), head
    assert "body_mass_scale" in st["expressed"]


def test_a_bad_settings_file_names_the_file_and_the_key(tmp_path):
    bad = tmp_path / "bad.sim.yaml"
    bad.write_text("wind:\n  gust_sigma_frac: [0.1, 0.2]\n")
    with pytest.raises(ConfigError, match=r"bad\.sim\.yaml:2: wind\.gust_sigma_frac: expected "
                                          r"a list of 3 values"):
        sim_settings_args(bad)
    bad.write_text("mpc_thr_hover: 1.5\n")
    with pytest.raises(ConfigError, match=r"bad\.sim\.yaml:1: mpc_thr_hover: expected a value "
                                          r"<= 0\.95"):
        load_sim_settings(bad)
    bad.write_text("propulsion: {hover_thrust_norm: 0.1}\n")     # below min_thrust_norm
    with pytest.raises(ConfigError, match=r"bad\.sim\.yaml.*min_thrust_norm"):
        load_sim_settings(bad)
    with pytest.raises(ConfigError, match=r"nowhere\.yaml: settings file not found"):
        load_sim_settings(tmp_path / "nowhere.yaml")


def test_the_written_sim_starts_the_paper_disturbance_at_the_arming(tmp_path):
    """In process the flight arms at its time 0, the origin of Eq. (39)-(40); the sim
    process runs for seconds before the app arms, so the written settings move the origin
    to the arming (else the profile's phase over the tracking window would differ)."""
    from uam_offboard.sim.vehicle import C_DIST_T0
    path = write_mission(one_run(disturbance="paper"), tmp_path)
    assert load_sim_settings(path.with_suffix(".sim.yaml")).disturbance_from == "arming"
    m = load_mission(path)
    args = [*m.sim.sim_args(), *sim_settings_args(path.with_suffix(".sim.yaml")),
            "--offboard-local-port", "0", "--gcs-local-port", "0"]
    parser = argparse.ArgumentParser()
    sim_cli.register(parser.add_subparsers())
    server = SimServer(sim_cli.build_config(parser.parse_args(["sim", *args])))
    server.open()
    try:
        inst = server.instances[0]
        inst.vehicle.step(2500)
        assert inst.vehicle._cfg[C_DIST_T0] == 0.0
        arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                                  0, 1.0, 0, 0, 0, 0, 0, 0)
        inst.dispatch(inst.gcs, arm, inst.t_s)
        assert inst.commander.armed
        assert inst.vehicle._cfg[C_DIST_T0] == pytest.approx(2.5)
        inst.vehicle.step(500)                       # a second arming changes nothing
        inst.dispatch(inst.gcs, arm, inst.t_s)
        assert inst.vehicle._cfg[C_DIST_T0] == pytest.approx(2.5)
    finally:
        server.close()
