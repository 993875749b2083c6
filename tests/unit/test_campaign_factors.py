"""The factors that were refused last round reach the flight: the link's jitter and loss,
the estimator profile, the wind schedule and the initial offset (issue 13, item 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import uam_offboard.app.offline as offline
from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.campaign.adapter import fly_run
from uam_offboard.campaign.spec import FACTORS, CampaignSpecError, spec_from_mapping
from uam_offboard.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")


def one_run(**fixed):
    s = spec_from_mapping({"seed": 3, "missions": [HOVER], "controllers": ["cngftsm"],
                           "robustness": False, "factors": fixed}, file="t.yaml")
    return s.runs_for(0)[0]


class _Seen(Exception):
    pass


@pytest.fixture
def spy(monkeypatch):
    """Capture what fly_run hands the loop (the mission, the options) and the vehicle the
    loop builds, then stop the flight: the test is about the hand-over, not the flight."""
    seen: dict = {}
    real = offline.fly_offline

    def fake(m, params=None, propulsion=None, options=None):
        seen["mission"], seen["options"] = m, options
        inner = options.vehicle_factory

        def factory(*a, **kw):
            seen["vehicle"] = inner(*a, **kw)
            raise _Seen
        try:
            real(m, params, propulsion, dataclasses_replace(options, vehicle_factory=factory))
        except _Seen:
            pass
        raise _Seen
    monkeypatch.setattr(offline, "fly_offline", fake)
    return seen


def dataclasses_replace(o, **kw):
    import dataclasses
    return dataclasses.replace(o, **kw)


def test_link_factors_reach_the_loop_options(spy):
    rec = fly_run(one_run(setpoint_jitter_s=0.004, setpoint_loss_frac=0.1,
                          telemetry_jitter_s=0.003, telemetry_loss_frac=0.2))
    assert rec["error"].startswith("_Seen")
    o = spy["options"]
    assert (o.setpoint_jitter_s, o.setpoint_loss_frac, o.telemetry_jitter_s,
            o.telemetry_loss_frac) == (0.004, 0.1, 0.003, 0.2)


@pytest.mark.parametrize("profile", ["ideal", "gps_outdoor"])
def test_estimator_profile_reaches_the_vehicle(spy, profile):
    fly_run(one_run(estimator_profile=profile))
    from uam_offboard.sim.estimator import sensor_profile
    assert spy["vehicle"].sensors == sensor_profile(profile)
    assert spy["mission"].sim.sensors == profile


def test_the_missions_profile_is_the_default(spy):
    fly_run(one_run())
    from uam_offboard.sim.estimator import sensor_profile
    assert spy["vehicle"].sensors == sensor_profile(load_mission(HOVER).sim.sensors)


def test_wind_schedule_reaches_the_vehicle(spy):
    fly_run(one_run(wind_schedule="0:0,3:1,5:2+turb"))
    ws = spy["vehicle"].wind_schedule
    assert ws is not None and ws.steps == ((0.0, 0, False), (3.0, 1, False), (5.0, 2, True))
    assert spy["options"].wind_gear is None            # a constant gear would drop it


def test_wind_schedule_with_a_wind_speed_blows_its_gear_2_at_that_speed(spy):
    fly_run(one_run(wind_schedule="0:1,4:2", wind_speed_m_s=3.3))
    v = spy["vehicle"]
    assert v.wind_schedule.steps[-1][1] == 2 and v.wind_params.gear_speeds_m_s[2] == 3.3


def test_wind_schedule_none_flies_the_missions_constant_gear(spy):
    polygon = str(ROOT / "missions" / "polygon_1m8.yaml")
    s = spec_from_mapping({"seed": 3, "missions": [polygon], "controllers": ["cngftsm"],
                           "robustness": False, "factors": {"wind_schedule": "none"}},
                          file="t.yaml")
    fly_run(s.runs_for(0)[0])
    assert spy["vehicle"].wind_schedule is None
    assert spy["vehicle"].wind_gear == load_mission(polygon).sim.wind_gear == 2


def test_initial_offset_moves_the_start_point(spy):
    fly_run(one_run(initial_offset_m=0.4, initial_offset_direction_deg=90.0))
    start = load_mission(HOVER).start_pos_m
    # 90 deg = east = -y in the z-up frame (x north, y west)
    assert np.allclose(spy["mission"].start_pos_m - start, [0.0, -0.4, 0.0], atol=1e-12)
    ref = spy["mission"].reference(0.0).pos_m
    assert np.allclose(ref - start, [0.0, -0.4, 0.0], atol=1e-12)


@pytest.mark.parametrize("factors, key, text", [
    ({"estimator_profile": "lidar"}, "factors.estimator_profile", "expected one of"),
    ({"wind_schedule": "3:1,2:2"}, "factors.wind_schedule", "increasing times"),
    ({"wind_schedule": "0:5"}, "factors.wind_schedule", "gear 0, 1 or 2"),
    ({"wind_schedule": "soon"}, "factors.wind_schedule", "expected T:GEAR"),
    ({"wind_schedule": "0:1", "wind_gear": 1}, "factors.wind_schedule", "not both"),
    ({"setpoint_loss_frac": 1.5}, "factors.setpoint_loss_frac", "expected a number in"),
])
def test_bad_values_of_the_new_factors_are_refused(factors, key, text):
    with pytest.raises(CampaignSpecError) as ei:
        spec_from_mapping({"seed": 1, "missions": [HOVER], "controllers": ["cngftsm"],
                           "factors": factors}, file="t.yaml")
    assert key in str(ei.value) and text in str(ei.value)


def test_every_factor_is_applied():
    assert all(f.applied for f in FACTORS.values())


# ------------------------------------------------------------- the loop's link model
M = load_mission(HOVER)


def _fly(**kw):
    return fly_offline(M, options=OfflineOptions(land=False, **kw))


def test_a_perfect_link_draws_nothing_and_flies_as_before():
    a = _fly()
    b = _fly(setpoint_jitter_s=0.0, telemetry_loss_frac=0.0)
    assert a["mean_abs_error_m"] == b["mean_abs_error_m"]
    assert a["offline"]["setpoints_lost"] == a["offline"]["telemetry_samples_lost"] == 0


def test_setpoint_loss_and_jitter_change_the_flight():
    base = _fly()
    lost = _fly(setpoint_loss_frac=0.3)
    n = lost["offline"]["setpoints_lost"]
    assert 0.24 < n / lost["offline"]["setpoints_sent"] < 0.36
    assert lost["mean_abs_error_m"] != base["mean_abs_error_m"]
    jit = _fly(setpoint_jitter_s=0.01)
    assert jit["offline"]["setpoints_lost"] == 0
    assert jit["mean_abs_error_m"] != base["mean_abs_error_m"]
    assert _fly(setpoint_jitter_s=0.01)["mean_abs_error_m"] == jit["mean_abs_error_m"]


def test_telemetry_loss_and_jitter_change_the_flight():
    base = _fly()
    lost = _fly(telemetry_loss_frac=0.3)
    assert lost["offline"]["telemetry_samples_lost"] > 0.2 * base["tracking_samples"]
    assert lost["mean_abs_error_m"] != base["mean_abs_error_m"]
    jit = _fly(telemetry_jitter_s=0.004)       # some samples older than a 10 ms period
    assert 0 < jit["offline"]["telemetry_samples_lost"] < 0.2 * base["tracking_samples"]
    assert jit["mean_abs_error_m"] != base["mean_abs_error_m"]


def test_a_dead_telemetry_link_trips_the_apps_staleness_rule():
    d = fly_offline(M, options=OfflineOptions(land=False, telemetry_loss_frac=1.0,
                                              max_time_s=60.0))
    assert not d["completed"]


def test_bad_link_options_are_refused():
    with pytest.raises(ValueError, match="setpoint_loss_frac"):
        _fly(setpoint_loss_frac=-0.1)


def test_the_mission_writer_carries_the_profile_and_the_schedule(tmp_path):
    from uam_offboard.campaign.cli import write_mission
    run = one_run(estimator_profile="gps_outdoor", wind_schedule="0:0,2:1+turb,4:2",
                  initial_offset_m=0.3)
    path = write_mission(run, tmp_path)
    m = load_mission(path)
    assert m.sim.sensors == "gps_outdoor"
    assert m.sim.wind_schedule_text() == "0:0,2:1+turb,4:2" and m.sim.wind_gear == 2
    import json
    st = json.loads(path.with_suffix(".settings.json").read_text())
    assert st["expressed"]["initial_offset_m"] == "takeoff.start_offset_m"
    assert np.allclose(m.start_pos_m[:2], (0.3, 0.0))
    assert st["expressed"]["wind_schedule"] == "sim.wind_schedule"


def test_without_arm_telemetry_the_flight_uses_the_commanded_joints(spy):
    fly_run(one_run(arm_telemetry=False))
    assert spy["options"].arm_telemetry is False


def test_arm_telemetry_off_changes_the_flight_of_a_lagging_servo():
    on = fly_run(one_run(arm_servo_lag_s=0.4))
    off = fly_run(one_run(arm_servo_lag_s=0.4, arm_telemetry=False))
    assert on["error"] is None and off["error"] is None
    assert on["mean_abs_error_m"] != off["mean_abs_error_m"]
