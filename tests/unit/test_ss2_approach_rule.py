"""Issue 15 item 5: the shaped approach's braking acceleration is a physical rule, not a margin.

APPROACH_ACCEL_M_S2 must equal g tan(max_tilt) - |d_max| / m rounded down to 0.5 m/s^2, with
g and m from Table 1 (UamParams.paper()), the default tilt limit, and d_max the horizontal
per-axis bound of Eq. (39) as the model's disturbance produces it. Every expectation here is
computed from those sources, not copied from control/config.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.control import kernels as K
from uam_offboard.control.config import (
    APPROACH_ACCEL_M_S2,
    CONTROLLERS,
    EQ39_FORCE_BOUND_N,
    ControllerConfig,
    approach_accel_rule,
    default_config,
)
from uam_offboard.model.disturbances import paper_disturbance
from uam_offboard.model.params import UamParams


def _eq39_horizontal_bound_per_axis_n() -> float:
    """max over t in [0, 30] s of |tau_p-ext,x| and |tau_p-ext,y|, from the model's Eq. (39):
    a 1 ms grid plus the sinusoids' peaks t = pi/2 + k pi and the segment ends."""
    ts = list(np.arange(0.0, 30.0 + 1e-12, 1e-3))
    ts += [math.pi / 2 + k * math.pi for k in range(10)] + [10.0, 20.0, 30.0]
    return max(max(abs(paper_disturbance(t)[0]), abs(paper_disturbance(t)[1])) for t in ts)


def test_eq39_bound_is_the_models_disturbance():
    assert EQ39_FORCE_BOUND_N == pytest.approx(_eq39_horizontal_bound_per_axis_n(), abs=1e-9)


def test_constant_is_the_rule_from_table_1_the_tilt_limit_and_eq39():
    p = UamParams.paper()
    tilt = ControllerConfig().max_tilt_deg
    a_raw = p.gravity_m_s2 * math.tan(math.radians(tilt)) - _eq39_horizontal_bound_per_axis_n() / p.total_mass_kg
    expected = 0.5 * math.floor(a_raw / 0.5)
    assert (p.total_mass_kg, p.gravity_m_s2, tilt) == (2.8, 9.81, 35.0)
    assert a_raw == pytest.approx(5.0833, abs=1e-4)
    assert APPROACH_ACCEL_M_S2 == expected == 5.0          # 5.5 (the old 80 % margin) fails here
    for name in CONTROLLERS:
        cfg = default_config(name, "underactuated")
        assert cfg.position.approach_accel == APPROACH_ACCEL_M_S2
        assert cfg.attitude.approach_accel == 0.0
        assert default_config(name, "full").position.approach_accel == 0.0


def test_rule_rounds_down_and_stays_feasible():
    g, m = 9.81, 2.8
    for tilt, d, step in ((35.0, 5.0, 0.5), (45.0, 5.0, 0.5), (35.0, 0.0, 0.5), (30.0, 7.07, 0.25),
                          (60.0, 12.0, 1.0)):
        a = approach_accel_rule(tilt, d, m, g, step)
        cap = g * math.tan(math.radians(tilt)) - d / m
        assert a <= cap + 1e-12 and a + step > cap       # the largest multiple of step inside
        assert a / step == pytest.approx(round(a / step), abs=1e-12)
    assert approach_accel_rule(45.0, 0.0, 1.0, 10.0) == 10.0    # an exact multiple keeps itself
    assert approach_accel_rule(35.0, 5.0 * math.sqrt(2.0), m, g) == 4.0   # Eq. 39's |[5 5]|: 4.34


@pytest.mark.parametrize("bad", [dict(max_tilt_deg=0.0), dict(max_tilt_deg=90.0),
                                 dict(force_bound_n=-1.0), dict(total_mass_kg=0.0),
                                 dict(gravity_m_s2=0.0), dict(step_m_s2=0.0)])
def test_rule_rejects_bad_input(bad):
    kw = dict(max_tilt_deg=35.0, force_bound_n=5.0, total_mass_kg=2.8, gravity_m_s2=9.81,
              step_m_s2=0.5) | bad
    with pytest.raises(ValueError, match="approach_accel_rule"):
        approach_accel_rule(**kw)


def test_rule_refuses_a_tilt_limit_the_disturbance_exhausts():
    # g tan 10 deg = 1.73 m/s^2 < 5 N / 2.8 kg + 0.5
    with pytest.raises(ValueError, match="does not cover"):
        approach_accel_rule(10.0, 5.0, 2.8, 9.81)


def _extraction_limits(horizontal_n: float) -> bool:
    """The extraction of Eq. (20)-(22) (kernels.desired_attitude_kernel) at hover's vertical
    force m g with ``horizontal_n`` along y: does its tilt limit cut the force?"""
    p, cfg = UamParams.paper(), default_config("cngftsm", "underactuated")
    F = np.array([0.0, horizontal_n, p.total_mass_kg * p.gravity_m_s2])
    R, Flim = np.zeros((3, 3)), np.zeros(3)
    _, lim = K.desired_attitude_kernel(F, 0.0, math.radians(cfg.max_tilt_deg), cfg.thrust_min_n,
                                       cfg.thrust_max_n, R, Flim)
    return lim > 0.5


def test_braking_against_the_worst_disturbance_stays_inside_the_extractions_tilt_limit():
    """m a + |d_max| is the horizontal force braking at a needs with Eq. (39)'s bound against
    it: the extraction passes it at the rule's a and cuts it at the old 5.5 m/s^2."""
    m = UamParams.paper().total_mass_kg
    assert not _extraction_limits(m * APPROACH_ACCEL_M_S2 + EQ39_FORCE_BOUND_N)
    assert _extraction_limits(m * 5.5 + EQ39_FORCE_BOUND_N)
    assert _extraction_limits(m * (APPROACH_ACCEL_M_S2 + 0.5) + EQ39_FORCE_BOUND_N)


def _run(scenario, a=None, disturbed=True):
    import dataclasses

    from uam_offboard.study.runner import Run, run_one
    cfg = default_config("cngftsm", "underactuated")
    if a is not None:
        cfg = dataclasses.replace(cfg, position=dataclasses.replace(cfg.position, approach_accel=a))
    return run_one(Run("cngftsm", scenario, "underactuated", disturbed), config=cfg)


def test_underactuated_square_meets_1e_3_under_arrival_with_the_rule_not_with_5_5():
    """Issue 15 item 5 under the default `arrival` window: 9.83e-4 m with the rule's 5.0
    (a 1.7 % margin), 1.18e-3 m with the old 5.5; `settle` stays above 1e-3 m for both
    (its floor for a tilt-limited vehicle is 1.57e-3 m, test_study.py)."""
    from uam_offboard.study.metrics import run_metrics
    from uam_offboard.study.runner import setpoint_changes
    segs = setpoint_changes("square", 30.0)
    m = run_metrics(_run("square").err[:, 0:3], 1e-3, segs)["steady_state_error_by_window_m"]
    assert m["arrival"] <= 1e-3 and m["settle"] > 1e-3, m
    m55 = run_metrics(_run("square", a=5.5).err[:, 0:3], 1e-3, segs)["steady_state_error_by_window_m"]
    assert m55["arrival"] > 1e-3, m55


def test_hover_never_reaches_the_shaped_part_so_the_braking_does_not_move_it():
    """Hover's peak error (~10 mm) stays inside the edge a / alpha^2 = 0.05 m: the braking
    acceleration, old or new, leaves the run bit-identical."""
    r, r55 = _run("hover"), _run("hover", a=5.5)
    edge = APPROACH_ACCEL_M_S2 / default_config("cngftsm", "underactuated").position.alpha[0] ** 2
    assert np.abs(r.err[:, 0:3]).max() < edge
    np.testing.assert_array_equal(r.err, r55.err)
