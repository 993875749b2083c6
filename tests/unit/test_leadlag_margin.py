"""The linear position loop around PX4's attitude and rate loops (control/leadlag.py):
its Nyquist test and margins on closed forms, its model of PX4's loops against the
simulator's measured response, and what it says about the campaign draws that
limit-cycle (docs/campaigns.md, Results 9)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.control.leadlag import (
    InnerLoop,
    best_lead,
    inner_response,
    margins,
    margins_of,
    outer_from_config,
    rbf_integral_gain,
)

ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("K, stable", [(1.0, True), (1.9, True), (2.1, False), (3.0, False)])
def test_given_k_over_s_s_plus_1_squared_then_gain_margin_is_2_over_k_at_1_rad_s(K, stable):
    # L = K / (s (s + 1)^2): the phase is -180 deg at w = 1 where |L| = K / 2
    w = np.logspace(-3, 3, 20000)
    s = 1j * w
    m = margins_of(w, K / (s * (s + 1.0) ** 2), 1)
    assert m.stable is stable
    if stable:
        assert m.gain_margin == pytest.approx(2.0 / K, rel=1e-3)
        assert m.phase_crossover_rad_s == pytest.approx(1.0, rel=1e-3)


def test_given_pd_on_a_double_integrator_then_phase_margin_is_closed_form():
    # L = (kd s + kp) / s^2, no lag: crossover where |L| = 1, PM = atan(kd wc / kp)
    kp, kd = 4.0, 3.0
    w = np.logspace(-3, 3, 40000)
    s = 1j * w
    m = margins_of(w, (kd * s + kp) / s ** 2, 2)
    wc = math.sqrt((kd ** 2 + math.sqrt(kd ** 4 + 4 * kp ** 2)) / 2.0)
    assert m.stable and m.gain_margin == math.inf
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(math.degrees(math.atan2(kd * wc, kp)), abs=0.05)


def test_rbf_integral_gain_is_sum_of_h0_squared_over_delta():
    from uam_offboard.control.config import RbfGains
    r = RbfGains(width=2.0, delta=0.3)
    h = [math.exp(-2 * c * c / 4.0) for c in (-1, -0.5, 0, 0.5, 1)]
    assert rbf_integral_gain(r) == pytest.approx(sum(v * v for v in h) / 0.3)


def test_a_pure_delay_in_the_link_costs_phase_w_t():
    inner = InnerLoop()
    from uam_offboard.control.config import default_config
    cfg = default_config("ngftsm", "underactuated")
    o0 = outer_from_config(cfg, rbf=False, lead_s=0.0, setpoint_delay_s=0.0)
    o1 = outer_from_config(cfg, rbf=False, lead_s=0.0, setpoint_delay_s=0.02)
    from uam_offboard.control.leadlag import loop_gain
    w = np.array([1.0, 3.0, 7.0])
    d = np.angle(loop_gain(w, o1, inner) / loop_gain(w, o0, inner))
    assert np.allclose(d, -0.02 * w, atol=1e-9)


# ------------------------------------------------------------------ against the sim
def _measured(f_scale: dict, motor_s: float, w: float) -> complex:
    """theta / theta_sp of the simulator's PX4-like loops (ideal sensors, hovering, the
    arm still), pitch setpoints 2 deg sin(w t) held for 10 ms (a 100 Hz stream)."""
    import dataclasses

    from uam_offboard.model.params import UamParams
    from uam_offboard.rotations import euler_zyx_to_quat
    from uam_offboard.sim.attitude_control import AttitudeControlParams
    from uam_offboard.sim.propulsion import PropulsionParams
    from uam_offboard.sim.vehicle import SimVehicle
    ag = AttitudeControlParams()
    att = dataclasses.replace(
        ag, att_p=tuple(v * f_scale["att_p"] for v in ag.att_p),
        rate_p=tuple(v * f_scale["rate_p"] for v in ag.rate_p),
        rate_i=tuple(v * f_scale["rate_i"] for v in ag.rate_i),
        rate_d=tuple(v * f_scale["rate_d"] for v in ag.rate_d))
    prop = dataclasses.replace(PropulsionParams(), motor_time_constant_s=motor_s)
    v = SimVehicle(UamParams.paper(), prop, attitude_gains=att, sensors="ideal")
    v.reset((0.0, 0.0, -5.0))
    amp = math.radians(2.0)
    period = 2 * math.pi / w
    n = int((8 * period) / 0.01)
    t, th = np.empty(n), np.empty(n)
    for i in range(n):
        ti = i * 0.01
        v.command_attitude(euler_zyx_to_quat(0.0, amp * math.sin(w * ti), 0.0),
                           prop.hover_thrust_norm)
        v.step(10)
        t[i] = ti + 0.01
        th[i] = v.truth_euler_ned_rad[1]
    keep = t > 2 * period
    c = np.exp(-1j * w * t[keep])
    return (2 * np.mean(th[keep] * c)) / (2 * np.mean(amp * np.sin(w * t[keep]) * c))


@pytest.mark.parametrize("case", ["default", "draw143"])
def test_inner_model_matches_the_simulators_attitude_loop(case):
    # draw 143 of campaigns/robustness_missions.yaml: rate P 0.80x, 59 ms motors - the
    # resonant inner loop the limit cycle rides on (gain 1.3 near 9 rad/s)
    sc = ({"att_p": 1.0, "rate_p": 1.0, "rate_i": 1.0, "rate_d": 1.0}, 0.03)
    if case == "draw143":
        sc = ({"att_p": 1.04, "rate_p": 0.803, "rate_i": 1.113, "rate_d": 1.406}, 0.059)
    inner = InnerLoop(gyro_cutoff_hz=0.0, attitude_delay_s=0.0,
                      motor_time_constant_s=sc[1]).scaled(**sc[0])
    for w in (4.0, 9.0, 14.0):
        meas = _measured(sc[0], sc[1], w)
        model = inner_response(np.array([w]), inner)[0] * np.exp(-1j * w * 0.005)  # the ZOH
        assert abs(meas) == pytest.approx(abs(model), abs=0.04), (case, w)
        dph = math.degrees(np.angle(meas / model))
        assert abs(dph) < 4.0, (case, w, dph)
    if case == "draw143":
        assert abs(inner_response(np.array([9.0]), inner)[0]) > 1.25   # the resonance


# ------------------------------------------------------------------ the campaign draws
def _loop_of_draw(k: int, lead_s: float | None = None, **gains):
    import dataclasses

    from uam_offboard.campaign.spec import load_spec
    from uam_offboard.mission import load_mission
    spec = load_spec(ROOT / "campaigns" / "robustness_missions.yaml")
    m = load_mission(ROOT / "missions" / "hover.yaml")
    cfg = m.controller.config
    if "delta" in gains:
        cfg = dataclasses.replace(cfg, rbf_position=dataclasses.replace(
            cfg.rbf_position, delta=gains["delta"]))
    f = spec.draw(k)
    inner = InnerLoop(motor_time_constant_s=f["motor_time_constant_s"]).scaled(
        att_p=f["att_p_scale"], rate_p=f["rate_p_scale"], rate_i=f["rate_i_scale"],
        rate_d=f["rate_d_scale"])
    lead = m.controller.attitude_lead_s if lead_s is None else lead_s
    o = outer_from_config(cfg, rbf=True, lead_s=lead, period_s=1.0 / m.loop_rate_hz,
                          setpoint_delay_s=f["setpoint_delay_s"],
                          telemetry_delay_s=f["telemetry_delay_s"])
    return o, inner


def test_the_limit_cycle_draws_have_almost_no_margin_and_a_nominal_draw_has_some():
    # the draws where CNGFTSM limit-cycles on hover/square/spiral (k = 47, 129, 139, 143)
    for k in (47, 129, 139, 143):
        mg = margins(*_loop_of_draw(k))
        assert not mg.stable or 1.0 / mg.peak_sensitivity < 0.08, k
        assert not mg.stable or mg.gain_margin < 1.1, k
    mg0 = margins(*_loop_of_draw(0))
    assert mg0.stable and 1.0 / mg0.peak_sensitivity > 0.2 and mg0.gain_margin > 1.3


def test_a_slower_rbf_buys_the_margin_a_per_vehicle_lead_cannot():
    # each limit-cycle draw's best lead leaves 1/Ms <= 0.2 (Ms >= 5); the RBF at delta 0.5
    # with a 0.05 s lead gives every one of them more than the best lead does
    for k in (47, 129, 139, 143):
        o, inner = _loop_of_draw(k)
        lead, mb = best_lead(o, inner)
        assert 0.03 <= lead <= 0.08 and 1.0 / mb.peak_sensitivity < 0.2, k
        ms = margins(*_loop_of_draw(k, lead_s=0.05, delta=0.5))
        assert ms.stable and ms.peak_sensitivity < mb.peak_sensitivity, k
