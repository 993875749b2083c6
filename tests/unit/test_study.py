"""The reproduction study (issue #4): disturbance reading, references, metrics, acceptance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uam_offboard.cli import main
from uam_offboard.model.disturbances import paper_disturbance
from uam_offboard.study.metrics import robustness, run_metrics, segment_metrics
from uam_offboard.study.runner import reference_at, setpoint_changes
from uam_offboard.study.study import run_study


def test_disturbance_reading_of_eq_39_40():
    np.testing.assert_allclose(paper_disturbance(3.0)[0:3], [5, 5, 5])
    t = 12.0
    np.testing.assert_allclose(paper_disturbance(t)[0:6], [5 * math.sin(t), -5 * math.cos(t), 5 * math.cos(t),
                                                          -0.5 * math.cos(t), 0.5 * math.sin(t), 0.5 * math.cos(t)])
    t = 25.0
    np.testing.assert_allclose(paper_disturbance(t)[0:6], [-5 * math.cos(t), 5 * math.sin(t), -5 * math.sin(t),
                                                          0.5 * math.sin(t), -0.5 * math.cos(t), 0.5 * math.sin(t)])
    t = 4.0
    np.testing.assert_allclose(paper_disturbance(t)[3:6], [0.5 * math.sin(t), 0.5 * math.cos(t), -0.5 * math.sin(t)])
    assert np.all(paper_disturbance(30.5) == 0) and np.all(paper_disturbance(10.0)[0:3] == 5)
    assert np.all(paper_disturbance(3.0)[6:8] == 0)


def test_square_reference_is_eq_41_with_the_last_row_read_as_25_to_30():
    expect = {2.0: (0, 0, 0), 5.0: (0, 0, 0), 5.001: (0, 0, 5), 12.0: (0, 5, 5), 17.0: (5, 5, 5),
              22.0: (5, 0, 5), 25.0: (5, 0, 5), 27.0: (0, 0, 5), 30.0: (0, 0, 5)}
    for t, p in expect.items():
        np.testing.assert_array_equal(reference_at("square", t), p)
    t = 1.3
    np.testing.assert_allclose(reference_at("spiral", t), [0.5 * math.sin(t), 0.5 * math.cos(t), 0.5 * t])
    assert setpoint_changes("square", 30.0)[-1] == (25.0, 30.0)


def test_convergence_time_of_a_first_order_error_is_its_5_percent_settling_time():
    dt, tau = 1e-3, 0.2
    t = np.arange(0, 10, dt)
    e = 0.01 * np.exp(-t / tau) + 0.0
    conv, ss, band = segment_metrics(e, dt, 0.0, 10.0)
    assert conv == pytest.approx(tau * math.log(20), abs=2e-3)
    assert band == pytest.approx(0.05 * 0.01, rel=1e-3)
    m = run_metrics(np.stack([e, 2 * e, 0 * e], axis=1), dt, [(0.0, 10.0)], ss_window="settle")
    assert m["per_axis"]["z"]["convergence_time_s"] == 0.0
    assert m["steady_state_error_m"] == pytest.approx(np.mean([np.abs(e[1000:]).mean(), 2 * np.abs(e[1000:]).mean(), 0]), rel=1e-6)


def test_robustness_is_mean_abs_difference_per_axis():
    a = np.zeros((100, 6))
    b = np.zeros((100, 6))
    b[:, 1] = 0.002
    r, axes = robustness(a, b)
    assert axes == pytest.approx({"x": 0.0, "y": 0.002, "z": 0.0}) and r == pytest.approx(0.002 / 3)


@pytest.fixture(scope="module")
def study():
    results, info = run_study(jobs=2)
    return {(r.task.variant, r.task.scenario, r.task.controller): r.metrics for r in results}, info


def test_full_variant_keeps_the_papers_ranking_on_every_scenario(study):
    m, _ = study
    for scen in ("hover", "square", "spiral"):
        sse = {c: m[("full", scen, c)]["steady_state_error_m"] for c in ("cngftsm", "ngftsm", "sm", "smpid")}
        assert sse["cngftsm"] < sse["ngftsm"] < min(sse["sm"], sse["smpid"]), (scen, sse)
        assert 3e-4 < sse["ngftsm"] < 5e-3, (scen, sse)          # the paper's order, ~1e-3 m
        assert sse["cngftsm"] < sse["ngftsm"] / 10, (scen, sse)  # an order of magnitude below
        conv = {c: m[("full", scen, c)]["convergence_time_s"] for c in ("cngftsm", "ngftsm", "sm", "smpid")}
        assert max(conv["cngftsm"], conv["ngftsm"]) < min(conv["sm"], conv["smpid"]), (scen, conv)


def test_underactuated_variant_is_stable_and_cngftsm_is_best(study):
    m, info = study
    for scen in ("hover", "square", "spiral"):
        per = {c: m[("underactuated", scen, c)] for c in ("cngftsm", "ngftsm", "sm", "smpid")}
        assert not any(v["diverged"] for v in per.values())
        assert all(v["invalid_steps"] == 0 for v in per.values())
        best = min(per, key=lambda c: per[c]["steady_state_error_m"])
        assert best == "cngftsm", (scen, {c: v["steady_state_error_m"] for c, v in per.items()})
    assert info["runs"] == 48


def test_reproduce_cli_quick_writes_the_documented_json(tmp_path, capsys):
    path = tmp_path / "r.json"
    assert main(["reproduce", "--quick", "--only", "hover", "--json", str(path), "--jobs", "1"]) == 0
    data = json.loads(path.read_text())
    for variant in ("full", "underactuated"):
        for c in ("cngftsm", "ngftsm", "sm", "smpid"):
            m = data["variants"][variant]["hover"][c]
            assert set(m) >= {"convergence_time_s", "steady_state_error_m", "robustness_error_m", "per_axis"}
            assert set(m["per_axis"]) == {"x", "y", "z"}
    assert data["settings"]["quick"] is True and data["settings"]["duration_s"] == 3.0
    assert "Table 4" in capsys.readouterr().out


def test_disturbances_live_with_the_model_and_the_old_path_reexports_them():
    from uam_offboard.model import disturbances as new
    from uam_offboard.study import disturbances as old

    assert old.paper_disturbance_into is new.paper_disturbance_into
    assert old.paper_disturbance is new.paper_disturbance


# ------------------------------------------------------------ study options and ablations
def test_reach_metric_is_the_first_entry_after_the_peak_settle_the_last_exit():
    dt, tau = 1e-3, 0.2
    t = np.arange(0, 10, dt)
    e = 0.01 * np.exp(-t / tau)
    e[(t > 3.0) & (t < 3.2)] += 0.002          # a later excursion of 4 band widths
    c_settle, _, band = segment_metrics(e, dt, 0.0, 10.0, "settle")
    c_reach, _, _ = segment_metrics(e, dt, 0.0, 10.0, "reach")
    assert band == pytest.approx(5e-4, rel=1e-3)
    assert c_reach == pytest.approx(tau * math.log(20), abs=2e-3)
    assert c_settle == pytest.approx(3.2, abs=2e-3)
    rise = np.r_[np.linspace(0, 0.01, 200), 0.01 * np.exp(-t[:9800] / tau)]   # hover-like
    c, _, _ = segment_metrics(rise, dt, 0.0, 10.0, "reach")
    assert c == pytest.approx(0.2 + tau * math.log(20), abs=3e-3)
    with pytest.raises(ValueError, match="metric"):
        segment_metrics(e, dt, 0.0, 10.0, "median")


def test_every_ablation_row_changes_exactly_one_option():
    import dataclasses

    from uam_offboard.study.ablation import ABLATIONS
    from uam_offboard.study.runner import StudyOptions

    base = dataclasses.asdict(StudyOptions())
    names = [a.name for a in ABLATIONS]
    assert names[0] == "baseline" and len(set(names)) == len(names)
    causes = set()
    for a in ABLATIONS[1:]:
        diff = {k for k, v in dataclasses.asdict(a.options).items() if v != base[k]}
        if a.name == "paper_readings":
            assert diff == {"feedforward", "smpid_kp_ki"}
        else:
            assert len(diff) == 1, (a.name, diff)
            causes.add(a.cause.split(" (")[0])
    assert {"tilt limit and attitude coupling", "command filter", "metric window",
            "arm geometry", "disturbance reading", "integration step"} <= causes


def test_study_options_are_checked():
    from uam_offboard.study.runner import StudyOptions

    for bad in (dict(arm="folded"), dict(metric="x"), dict(ss_window="tail"), dict(disturbance_frame="ned"),
                dict(dt_s=0.0), dict(dt_s=0.1)):
        with pytest.raises(ValueError):
            StudyOptions(**bad)


def test_regulation_form_grows_the_spiral_error_as_the_papers_figures_do():
    """Issue 15 item 4: without the reference's velocity and acceleration, SM's spiral error
    is ~5x its hover error (paper: 0.112 vs 0.023 m), NGFTSM's peak is ~0.037 m (paper 0.032-0.038)."""
    from uam_offboard.study.runner import Run, StudyOptions, run_one

    reg = StudyOptions(feedforward=False)
    sm_ff = run_one(Run("sm", "spiral", "full", True, duration_s=8.0)).err[3000:, 0:3]
    sm_reg = run_one(Run("sm", "spiral", "full", True, duration_s=8.0, options=reg)).err[3000:, 0:3]
    sm_hover = run_one(Run("sm", "hover", "full", True, duration_s=8.0, options=reg)).err[3000:, 0:3]
    assert np.abs(sm_reg).mean() > 3 * np.abs(sm_ff).mean()
    assert np.abs(sm_reg).mean() > 3 * np.abs(sm_hover).mean()   # 5.3x over the 30 s
    assert 0.10 < np.abs(sm_reg).max() < 0.16
    ng = run_one(Run("ngftsm", "spiral", "full", True, duration_s=8.0, options=reg)).err[3000:, 0:3]
    assert 0.025 < np.abs(ng).max() < 0.05


def test_tilt_limit_and_massless_arm_both_remove_the_slow_convergence():
    """Issue 15 item 1: the M12 coupling is the cause: either a 1 deg tilt limit or no arm
    brings NGFTSM's hover convergence from ~0.9 s to ~0.2 s."""
    from uam_offboard.study.runner import Run, StudyOptions, run_one, setpoint_changes

    conv = {}
    for name, o in (("base", StudyOptions()), ("tilt", StudyOptions(max_tilt_deg=1.0)),
                    ("massless", StudyOptions(arm="massless"))):
        r = run_one(Run("ngftsm", "hover", "full", True, duration_s=10.0, options=o))
        conv[name] = run_metrics(r.err[:, 0:3], 1e-3, setpoint_changes("hover", 10.0),
                                 "settle")["convergence_time_s"]
    assert conv["base"] > 0.6 and conv["tilt"] < 0.3 and conv["massless"] < 0.3, conv


def test_reproduce_cli_ablations_key_and_options(tmp_path):
    path = tmp_path / "r.json"
    assert main(["reproduce", "--quick", "--only", "hover", "--variant", "full", "--ablations",
                 "--metric", "settle", "--json", str(path), "--jobs", "1"]) == 0
    data = json.loads(path.read_text())
    from uam_offboard.study.ablation import ABLATIONS

    assert list(data["ablations"]) == [a.name for a in ABLATIONS]
    row = data["ablations"]["tilt_1deg"]
    assert set(row["convergence_time_s"]["hover"]) == {"cngftsm", "ngftsm", "sm", "smpid"}
    assert data["settings"]["options"]["metric"] == "settle"
    assert set(data["variants"]["full"]["hover"]["sm"]) >= {"convergence_time_s", "steady_state_error_m"}
    assert main(["reproduce", "--quick", "--dt", "0.5"]) == 2


def test_ngftsm_equals_sm_at_table_2_beta_and_differs_when_the_terminal_term_works():
    """Issue 15 item 3: underactuated, alpha = lambda = c = k = 10: with beta = 400 NGFTSM and
    SM are one law (errors within 1e-5 m, fast-terminal share ~1e-5); with beta = 0.05 the
    |e|^(5/3) term carries ~10 % of the effort and the runs part."""
    from uam_offboard.study.runner import StudyOptions
    from uam_offboard.study.study import Task, run_task

    def pair(o):
        ng = run_task(Task("ngftsm", "hover", "underactuated", 5.0, o))
        sm = run_task(Task("sm", "hover", "underactuated", 5.0, o))
        return ng, float(np.abs(ng.err[:, :3] - sm.err[:, :3]).max())

    ng, d = pair(StudyOptions())
    assert d < 1e-5 and ng.metrics["fast_terminal_share"]["mean"] < 1e-4
    ng, d = pair(StudyOptions(ngftsm_beta=0.05))
    assert d > 1e-3 and ng.metrics["fast_terminal_share"]["mean"] > 0.03


# ------------------------------------------------ underactuated square (issue 15 item 5)
def _step_overshoots_m(err):
    """Overshoot past the new set-point of the stepped axis, per square step."""
    from uam_offboard.study.runner import SQUARE_POINTS
    out = []
    for k in range(1, 6):
        d = SQUARE_POINTS[k] - SQUARE_POINTS[k - 1]
        i = int(np.argmax(np.abs(d)))
        seg = err[5000 * k:5000 * (k + 1), i] * np.sign(d[i])
        out.append(max(0.0, -float(seg.min())))
    return out


def test_shaped_approach_brakes_within_the_tilt_limit_without_overshoot():
    """Without disturbance each 5 m step arrives with < 5 mm overshoot (the 0.5 m clamp alone:
    33-104 mm, the law asking ~9 m/s^2 of a 35 deg tilt limit's 6.9), and the steady-state
    error of the disturbed run is below last round's 6.2e-3 m."""
    import dataclasses

    from uam_offboard.control.config import default_config
    from uam_offboard.study.runner import Run, run_one
    cfg = default_config("cngftsm", "underactuated")
    assert cfg.position.approach_accel > 0.0
    r = run_one(Run("cngftsm", "square", "underactuated", False), config=cfg)
    assert max(_step_overshoots_m(r.err)) < 5e-3
    off = dataclasses.replace(cfg, position=dataclasses.replace(cfg.position, approach_accel=0.0))
    r0 = run_one(Run("cngftsm", "square", "underactuated", False), config=off)
    assert max(_step_overshoots_m(r0.err)) > 0.03
    rd = run_one(Run("cngftsm", "square", "underactuated", True), config=cfg)
    m = run_metrics(rd.err[:, 0:3], 1e-3, setpoint_changes("square", 30.0), ss_window="settle")
    assert m["steady_state_error_m"] < 5e-3


def test_time_optimal_floor_of_the_square_steps():
    """The floor of the ``settle`` window for a tilt-limited vehicle: a point mass braking bang-bang at
    g tan(35 deg) (z: g - T_min/m) scores 1.57e-3 m, above 1e-3 m; it is the metric's 5 %
    band that keeps the last 0.25 m of each step inside the steady-state window."""
    from uam_offboard.study.metrics import step_floor_m, time_optimal_step_errors
    from uam_offboard.study.runner import SQUARE_POINTS
    a = 9.81 * math.tan(math.radians(35.0))
    e = time_optimal_step_errors(SQUARE_POINTS, (a, a, 9.81 - 1.0 / 2.8))
    # bang-bang: 5 m in 2 sqrt(5 / a) s, at rest at the end
    k_end = 10000 + int(math.ceil(2.0 * math.sqrt(5.0 / a) / 1e-3))
    assert abs(e[10000, 1] - 5.0) < 1e-3 and abs(e[k_end + 5, 1]) < 1e-12
    f = step_floor_m(SQUARE_POINTS, (a, a, 9.81 - 1.0 / 2.8), ss_window="settle")
    assert 1.4e-3 < f["steady_state_error_m"] < 1.7e-3
    # the tail after the band entry: d/3 sqrt(2 d / a) per step with d = 0.25 m
    # over x's windows: 4 unstepped segments from 1 s, 2 stepped from the band entry
    tail = 0.25 / 3.0 * math.sqrt(2 * 0.25 / a)
    entry = 2.0 * math.sqrt(5.0 / a) - math.sqrt(2 * 0.25 / a)
    assert f["per_axis"]["x"] == pytest.approx(2 * tail / (4 * 4.0 + 2 * (5.0 - entry)), rel=0.01)
    # faster braking lowers it; no acceleration bound a multirotor has removes it
    assert step_floor_m(SQUARE_POINTS, 9.81 * math.tan(math.radians(50.0)),
                        ss_window="settle")["steady_state_error_m"] > 1e-3
