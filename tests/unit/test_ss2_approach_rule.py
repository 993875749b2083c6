"""Issue 15 item 5: the shaped approach's braking acceleration is a physical rule, not a margin.

APPROACH_ACCEL_M_S2 must be the worst case with Eq. (39)'s force bound d on every axis against
the vehicle: the extraction's tilt cone |F_h| <= F_z tan(max_tilt) at F_z = m g - d, braking
along one horizontal axis against d while holding the other against d,
a = (sqrt((F_z tan(max_tilt))^2 - d^2) - d) / m rounded down to 0.5 m/s^2, with g and m from
Table 1 (UamParams.paper()), the default tilt limit, and d as the model's disturbance
produces it. Every expectation here is computed from those sources, not copied from
control/config.py, and the worst case is checked against every corner of the disturbance box."""

from __future__ import annotations

import itertools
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


def _eq39_ts():
    """a 1 ms grid of [0, 30] s plus the sinusoids' peaks t = k pi / 2 and the segment ends"""
    return list(np.arange(0.0, 30.0 + 1e-12, 1e-3)) + [k * math.pi / 2 for k in range(20)] + [10.0, 20.0, 30.0]


def _eq39_bound_per_axis_n() -> float:
    """max over t in [0, 30] s and the three axes of |tau_p-ext|, from the model's Eq. (39)."""
    return max(float(np.abs(paper_disturbance(t)[0:3]).max()) for t in _eq39_ts())


def _worst_case_a(tilt_deg, d, m, g):
    """unrounded: the cone at F_z = m g - d, (m a + d, d) on its rim"""
    cap = (m * g - d) * math.tan(math.radians(tilt_deg))
    return (math.sqrt(cap * cap - d * d) - d) / m


def test_eq39_bound_is_the_models_disturbance_on_every_axis():
    assert EQ39_FORCE_BOUND_N == pytest.approx(_eq39_bound_per_axis_n(), abs=1e-9)
    # each axis reaches the bound (x and y at the braking and held axes, z on the vertical)
    for axis in range(3):
        assert max(abs(paper_disturbance(t)[axis]) for t in _eq39_ts()) == pytest.approx(EQ39_FORCE_BOUND_N)


def test_upward_disturbance_is_the_sign_that_lowers_the_thrust():
    """Paper z-up: the plant adds tau_p-ext to the thrust's generalised force (plant._gen_force),
    so Eq. (39)'s z = +5 N of [0, 10] s holds the vehicle up and the law lowers F_z to m g - d,
    the smaller cone; and the model does produce +d on z (not only -d)."""
    from uam_offboard.model.plant import _gen_force
    x, u, tau = np.zeros(8), np.zeros(6), np.zeros(8)
    u[0] = 20.0
    tau_ext = np.zeros(8)
    tau_ext[2] = EQ39_FORCE_BOUND_N
    _gen_force(x, u, tau_ext, 0, tau)
    assert tau[2] == pytest.approx(20.0 + EQ39_FORCE_BOUND_N)
    assert paper_disturbance(5.0)[2] == pytest.approx(+EQ39_FORCE_BOUND_N)


def test_constant_is_the_worst_case_rule_from_table_1_the_tilt_limit_and_eq39():
    p = UamParams.paper()
    tilt = ControllerConfig().max_tilt_deg
    d, m, g = _eq39_bound_per_axis_n(), p.total_mass_kg, p.gravity_m_s2
    fz = m * g - d
    cap = fz * math.tan(math.radians(tilt))
    a_raw = (math.sqrt(cap ** 2 - d ** 2) - d) / m
    expected = 0.5 * math.floor(a_raw / 0.5)
    assert (m, g, tilt) == (2.8, 9.81, 35.0)
    assert (fz, cap) == (pytest.approx(22.468), pytest.approx(15.7323, abs=1e-4))
    assert a_raw == pytest.approx(3.5416, abs=1e-4)
    # 5.5 (the old 80 % margin) and 5.0 (one axis at F_z = m g) fail here
    assert APPROACH_ACCEL_M_S2 == expected == 3.5
    for name in CONTROLLERS:
        cfg = default_config(name, "underactuated")
        assert cfg.position.approach_accel == APPROACH_ACCEL_M_S2
        assert cfg.attitude.approach_accel == 0.0
        assert default_config(name, "full").position.approach_accel == 0.0


def _cone_ok(a, tilt_deg, d, m, g, signs, brake_axis=0):
    """braking at a along +brake_axis (the other horizontal axis held) with the disturbance
    d * signs: does the thrust the law must ask, m (a + g e_z) - d_vec, lie in the tilt cone?"""
    acc = np.zeros(3)
    acc[brake_axis] = a
    F = m * (acc + np.array([0.0, 0.0, g])) - d * np.asarray(signs, dtype=float)
    return math.hypot(F[0], F[1]) <= F[2] * math.tan(math.radians(tilt_deg)) + 1e-12


CORNERS = list(itertools.product((-1.0, 1.0), repeat=3))


@pytest.mark.parametrize("tilt, d, m, g, step", [(35.0, 5.0, 2.8, 9.81, 0.5), (45.0, 5.0, 2.8, 9.81, 0.5),
                                                  (35.0, 0.0, 2.8, 9.81, 0.5), (30.0, 7.07, 2.8, 9.81, 0.25),
                                                  (60.0, 12.0, 2.8, 9.81, 1.0), (25.0, 3.0, 1.5, 9.81, 0.1)])
def test_rule_is_the_worst_corner_of_the_disturbance_box(tilt, d, m, g, step):
    """The cone is convex, so the box |d_i| <= d is feasible iff its 8 corners are: at the
    unrounded a every corner passes (one sits on the rim), a hair above one fails; the
    rounded rule is the largest multiple of step below it, on either braking axis."""
    a_raw = _worst_case_a(tilt, d, m, g)
    for axis in (0, 1):
        assert all(_cone_ok(a_raw - 1e-9, tilt, d, m, g, c, axis) for c in CORNERS)
        assert not all(_cone_ok(a_raw + 1e-6, tilt, d, m, g, c, axis) for c in CORNERS)
    a = approach_accel_rule(tilt, d, m, g, step)
    assert a <= a_raw and a + step > a_raw
    assert a / step == pytest.approx(round(a / step), abs=1e-12)
    assert all(_cone_ok(a, tilt, d, m, g, c) for c in CORNERS)
    assert not all(_cone_ok(a + step, tilt, d, m, g, c) for c in CORNERS)


def test_rule_edge_values():
    assert approach_accel_rule(45.0, 0.0, 1.0, 10.0) == 10.0    # no disturbance: g tan 45 exactly
    # the lenient one-axis reading at F_z = m g gave 5.0 here; the full worst case is 3.5
    assert approach_accel_rule(35.0, 5.0, 2.8, 9.81) == 3.5


@pytest.mark.parametrize("bad", [dict(max_tilt_deg=0.0), dict(max_tilt_deg=90.0),
                                 dict(force_bound_n=-1.0), dict(total_mass_kg=0.0),
                                 dict(gravity_m_s2=0.0), dict(step_m_s2=0.0),
                                 dict(force_bound_n=math.nan), dict(total_mass_kg=math.inf)])
def test_rule_rejects_bad_input(bad):
    kw = dict(max_tilt_deg=35.0, force_bound_n=5.0, total_mass_kg=2.8, gravity_m_s2=9.81,
              step_m_s2=0.5) | bad
    with pytest.raises(ValueError, match="approach_accel_rule: need finite"):
        approach_accel_rule(**kw)


def test_rule_takes_inputs_just_inside_its_bounds():
    """The input check's bounds are open where the docstring says so, and no tighter: small
    but valid numbers pass (a bound moved to 1 would refuse them)."""
    # 0.5 deg, 0.5 kg, 0.5 m/s^2 of gravity, 1 mm/s^2 steps, no disturbance
    assert approach_accel_rule(0.5, 0.0, 0.5, 0.5, step_m_s2=0.001) == pytest.approx(0.004)
    assert approach_accel_rule(89.0, 0.5, 0.5, 9.81) > 0.0        # tilt just below 90, d < 1
    # exactly one step of braking is enough (0.5 tan 45 deg = 0.49999999999999994 rounds to 1)
    assert approach_accel_rule(45.0, 0.0, 1.0, 0.5, step_m_s2=0.5) == 0.5


def test_rule_refuses_infeasible_cases_with_the_reason():
    # 30 N up on a 2.8 kg vehicle (m g = 27.5 N): no vertical thrust left
    with pytest.raises(ValueError, match=r"lifts the 2.8 kg vehicle \(m g = 27.468 N\)"):
        approach_accel_rule(35.0, 30.0, 2.8, 9.81)
    # exactly m g up: no thrust left either (the check is <= 0, not < 0)
    with pytest.raises(ValueError, match="lifts"):
        approach_accel_rule(35.0, 10.0, 1.0, 10.0)
    # 10 deg: F_z tan 10 deg = 22.47 * 0.176 = 3.96 N < the 5 N on the held axis
    with pytest.raises(ValueError, match="held axis"):
        approach_accel_rule(10.0, 5.0, 2.8, 9.81)
    # 18 deg: 7.30 N covers the held axis, but leaves (sqrt(7.30^2 - 25) - 5) / 2.8 = 0.11 m/s^2
    with pytest.raises(ValueError, match="of braking"):
        approach_accel_rule(18.0, 5.0, 2.8, 9.81)


def _extraction_limits(force_n) -> bool:
    """The extraction of Eq. (20)-(22) (kernels.desired_attitude_kernel) with the default
    underactuated limits: does its tilt limit (or a thrust limit) cut the force?"""
    cfg = default_config("cngftsm", "underactuated")
    R, Flim = np.zeros((3, 3)), np.zeros(3)
    _, lim = K.desired_attitude_kernel(np.asarray(force_n, dtype=float), 0.0, math.radians(cfg.max_tilt_deg),
                                       cfg.thrust_min_n, cfg.thrust_max_n, R, Flim)
    return lim > 0.5


def _worst_force_n(a):
    p, d = UamParams.paper(), EQ39_FORCE_BOUND_N
    return [p.total_mass_kg * a + d, d, p.total_mass_kg * p.gravity_m_s2 - d]


def test_the_extractions_tilt_limit_passes_the_worst_case_force_at_the_rule_and_cuts_it_above():
    """(m a + d, d, m g - d) is the force braking at a asks with Eq. (39)'s bound against it on
    every axis: the extraction passes it at the rule's a, and at every corner of the box; it
    cuts it one step above and at the lenient 5.0 / old 5.5."""
    p, d = UamParams.paper(), EQ39_FORCE_BOUND_N
    assert not _extraction_limits(_worst_force_n(APPROACH_ACCEL_M_S2))
    for c in CORNERS:
        F = p.total_mass_kg * np.array([APPROACH_ACCEL_M_S2, 0.0, p.gravity_m_s2]) - d * np.array(c)
        assert not _extraction_limits(F), c
    for a in (APPROACH_ACCEL_M_S2 + 0.5, 5.0, 5.5):
        assert _extraction_limits(_worst_force_n(a)), a


def _run(scenario, a=None, disturbed=True):
    import dataclasses

    from uam_offboard.study.runner import Run, run_one
    cfg = default_config("cngftsm", "underactuated")
    if a is not None:
        cfg = dataclasses.replace(cfg, position=dataclasses.replace(cfg.position, approach_accel=a))
    return run_one(Run("cngftsm", scenario, "underactuated", disturbed), config=cfg)


def test_underactuated_square_meets_1e_3_under_arrival_with_the_rule_not_with_5_5():
    """Issue 15 item 5 under the default `arrival` window: 4.88e-4 m with the rule's 3.5
    (51 % inside 1e-3 m), 1.18e-3 m with the old 5.5; `settle` stays above 1e-3 m (4.90e-3 m
    at 3.5; its floor for a tilt-limited vehicle is 1.57e-3 m, test_study.py)."""
    from uam_offboard.study.metrics import run_metrics
    from uam_offboard.study.runner import setpoint_changes
    segs = setpoint_changes("square", 30.0)
    m = run_metrics(_run("square").err[:, 0:3], 1e-3, segs)["steady_state_error_by_window_m"]
    assert m["arrival"] <= 1e-3 and m["settle"] > 1e-3, m
    m55 = run_metrics(_run("square", a=5.5).err[:, 0:3], 1e-3, segs)["steady_state_error_by_window_m"]
    assert m55["arrival"] > 1e-3, m55


def test_hover_never_reaches_the_shaped_part_so_the_braking_does_not_move_it():
    """Hover's peak error (~10.5 mm) stays inside the edge a / alpha^2 = 0.035 m: the braking
    acceleration, the rule's or the old 5.5, leaves the run bit-identical."""
    r, r55 = _run("hover"), _run("hover", a=5.5)
    edge = APPROACH_ACCEL_M_S2 / default_config("cngftsm", "underactuated").position.alpha[0] ** 2
    assert np.abs(r.err[:, 0:3]).max() < edge
    np.testing.assert_array_equal(r.err, r55.err)


def test_study_report_states_the_shipped_braking_and_its_rule(tmp_path, monkeypatch):
    """report.md's braking sentence is formatted from APPROACH_ACCEL_M_S2 and the rule (was a
    hard-coded "5.5 m/s^2 (80 % of the 35 deg tilt limit)")."""
    from uam_offboard.study import report
    settings = dict(duration_s=30.0, dt_s=1e-3, integrator="RK4, fixed step", quick=False,
                    disturbance="Eq. (39)-(40)", arm="swing", options={})
    data = dict(variants={}, settings=settings, timing=dict(wall_s=1.0, jobs=1, runs=0, cpu_s=1.0))
    md = report.write_report(data, [], tmp_path).read_text()
    assert f"brakes at a = {APPROACH_ACCEL_M_S2:g} m/s^2 (`approach_accel_rule`" in md
    assert "leaves 3.54 m/s^2, rounded down to 0.5)" in md and "5.5 m/s^2" not in md
    monkeypatch.setattr(report, "APPROACH_ACCEL_M_S2", 3.0)
    md = report.write_report(data, [], tmp_path).read_text()
    assert "brakes at a = 3 m/s^2" in md and "the rule gives 3.5, the constant differs" in md
