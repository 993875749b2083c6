"""fly_run: every applied factor reaches the flight, runs are exact re-flights."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import uam_offboard.app.offline as offline
from uam_offboard.campaign import adapter
from uam_offboard.campaign.adapter import fly_run, truth_factory, vehicle_kwargs
from uam_offboard.campaign.spec import FACTORS, spec_from_mapping
from uam_offboard.sim.vehicle import SimVehicle

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")


def one_run(controller="cngftsm", **fixed):
    s = spec_from_mapping({"seed": 3, "missions": [HOVER], "controllers": [controller],
                           "factors": fixed}, file="t.yaml")
    return s.runs_for(0)[0]


def test_truth_arguments_reach_the_vehicle_and_the_binding_is_restored():
    f = {n: fac.default for n, fac in FACTORS.items()}
    f.update(body_mass_scale=1.2, link_mass_scale=0.5, link_length_scale=1.1,
             inertia_scale=2.0, motor_time_constant_s=0.07, arm_servo_lag_s=0.4,
             arm_servo_rate_max_rad_s=1.5, wind_speed_m_s=3.5, wind_direction_deg=10.0,
             gust_sigma_scale=2.0, turbulence_w20_m_s=4.0, att_p_scale=0.5,
             rate_p_scale=1.5, rate_i_scale=0.0, rate_d_scale=2.0)
    kw = vehicle_kwargs(f)
    nominal, prop = adapter.controller_view()
    make = truth_factory(kw, nominal)
    v = make(nominal, prop, dt_s=1e-3, seed=1, wind_gear=2)
    with pytest.raises(RuntimeError, match="other params"):
        make(dataclasses.replace(nominal), prop)
    assert offline.SimVehicle is SimVehicle
    p = v.params
    assert p.body_mass_kg == pytest.approx(1.2 * nominal.body_mass_kg)
    assert p.link1_mass_kg == pytest.approx(0.5 * nominal.link1_mass_kg)
    assert p.link2_length_m == pytest.approx(1.1 * nominal.link2_length_m)
    assert p.body_inertia_kg_m2[0] == pytest.approx(2.0 * nominal.body_inertia_kg_m2[0])
    assert p.link1_inertia_kg_m2[1] == pytest.approx(
        0.5 * 1.1 ** 2 * nominal.link1_inertia_kg_m2[1])
    assert v.propulsion.motor_time_constant_s == 0.07
    assert v.propulsion.hover_thrust_norm == prop.hover_thrust_norm   # the truth's own
    assert v.arm_servo.wn_rad_s == pytest.approx(2.0 / 0.4)
    assert v.arm_servo.rate_max_rad_s == 1.5
    assert v.wind_params.gear_speeds_m_s[2] == 3.5
    assert v.wind_params.wind_to_azimuth_deg == 10.0
    assert v.wind_params.gust_sigma_frac[0] == pytest.approx(0.4)
    assert v.wind_params.turbulence_w20_m_s == 4.0
    assert v.attitude_gains.att_p[0] == pytest.approx(3.25)
    assert v.attitude_gains.rate_p[0] == pytest.approx(30.0)
    assert v.attitude_gains.rate_i == (0.0, 0.0, 0.0)
    assert v.attitude_gains.rate_d[0] == pytest.approx(0.8)


def test_a_run_is_an_exact_reflight_and_factors_change_it():
    base = fly_run(one_run())
    assert base["error"] is None and base["completed"] and not base["diverged"]
    again = fly_run(one_run())
    for k in ("mean_abs_error_m", "max_abs_error_m", "convergence_time_s",
              "robustness_error_m"):
        assert again[k] == base[k]
    # each of these factors must change the flight (none is silently ignored)
    for name, value in (("arm_servo_lag_s", 0.45), ("hover_thrust_error_frac", 0.15),
                        ("body_mass_scale", 1.15), ("setpoint_delay_s", 0.04),
                        ("motor_time_constant_s", 0.08), ("rate_p_scale", 0.5),
                        ("wind_speed_m_s", 4.0), ("disturbance", "paper")):
        rec = fly_run(one_run(**{name: value}))
        assert rec["error"] is None, rec["error"]
        assert rec["mean_abs_error_m"] != base["mean_abs_error_m"], name


def test_robustness_is_zero_for_the_undisturbed_twin_itself():
    f = {"wind_gear": 0, "disturbance": "none", "turbulence": False}
    rec = fly_run(one_run(**f))
    assert rec["robustness_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert fly_run(one_run())["robustness_error_m"] > 1e-5      # hover_short: wind gear 1


def test_a_failed_flight_is_a_record_not_an_exception():
    rec = fly_run(one_run(telemetry_delay_s=0.0095))     # >= one 10 ms period minus a step
    assert rec["diverged"] and rec["divergence_reason"] == "exception"
    assert "telemetry_delay_s" in rec["error"]


def test_a_flight_that_never_reaches_tracking_is_a_divergence_with_no_errors():
    # a draw of campaigns/robustness.yaml (k=2) where NGFTSM's approach never settles at
    # the start point: the summary has no tracking errors
    polygon = str(ROOT / "missions" / "polygon_1m8.yaml")
    f = {"setpoint_delay_s": 0.024822836705828532, "telemetry_delay_s": 0.0056926984155820926,
         "body_mass_scale": 0.9727573230921078, "link_mass_scale": 0.9277144314425144,
         "link_length_scale": 1.0339476279936046, "inertia_scale": 1.014058113260071,
         "hover_thrust_error_frac": -0.0877063031723514,
         "motor_time_constant_s": 0.04649976125342253, "arm_servo_lag_s": 0.18171652884107828,
         "wind_speed_m_s": 3.5400792939258525, "wind_direction_deg": 257.7792684565743,
         "gust_sigma_scale": 0.8485292413322053, "turbulence": False,
         "turbulence_w20_m_s": 6.891074582068269, "att_p_scale": 0.8827727650129175,
         "rate_p_scale": 1.0435030706361599, "rate_i_scale": 0.7169678139526032,
         "rate_d_scale": 0.923995581949881}
    s = spec_from_mapping({"seed": 20261216, "missions": [polygon], "controllers": ["ngftsm"],
                           "factors": f}, file="t.yaml")
    rec = fly_run(s.runs_for(2)[0])
    assert rec["error"] is None
    assert not rec["completed"] and rec["diverged"]
    assert rec["divergence_reason"] == "tracking phase not completed"
    assert rec["mean_error_m"] is None and rec["convergence_time_s"] is None


def test_options_the_loop_sets_itself_are_merged_field_by_field():
    # the flight core's fly_offline passes the mission's wind (direction) to SimVehicle
    from uam_offboard.sim.wind import WindParams
    f = {n: fac.default for n, fac in FACTORS.items()}
    f.update(gust_sigma_scale=2.0)
    nominal, prop = adapter.controller_view()
    make = truth_factory(vehicle_kwargs(f), nominal)
    v = make(nominal, prop, wind=WindParams(wind_to_azimuth_deg=30.0))
    with pytest.raises(RuntimeError, match="sets 'arm_servo' itself"):
        make(nominal, prop, arm_servo="fast")
    assert v.wind_params.wind_to_azimuth_deg == 30.0          # the mission's, kept
    assert v.wind_params.gust_sigma_frac[0] == pytest.approx(0.4)   # the factor's
    f.update(wind_direction_deg=200.0)
    v = truth_factory(vehicle_kwargs(f), nominal)(nominal, prop,
                                                  wind=WindParams(wind_to_azimuth_deg=30.0))
    assert v.wind_params.wind_to_azimuth_deg == 200.0         # a drawn direction wins
