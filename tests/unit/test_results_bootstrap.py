"""The p95 intervals and the paired comparison of campaign/analysis.py (issue 13 item 6:
"CNGFTSM the best of the four at p95" needs an interval and a paired test, and a diverged
run must count against a controller, not drop out of its statistics)."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.campaign.analysis import (
    bootstrap_quantile_ci,
    comparison_table,
    paired_quantile_difference,
    quantile,
    summarize,
)
from uam_offboard.campaign.spec import spec_from_mapping

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")


def test_quantile_is_numpys_linear_one_and_an_infinite_neighbour_wins():
    rng = np.random.default_rng(3)
    x = rng.random(37)
    for q in (0.0, 0.5, 0.95, 1.0):
        assert quantile(x, q) == pytest.approx(np.percentile(x, 100 * q), rel=0, abs=1e-15)
    # 1 diverged of 40: the p95 (position 37.05) lies between two finite runs
    y = np.append(rng.random(39), math.inf)
    finite_twin = np.where(np.isinf(y), 1e9, y)
    assert quantile(y) == pytest.approx(np.percentile(finite_twin, 95), abs=1e-15)
    # 3 of 40 diverged (7.5 % > 5 %): no finite p95
    z = np.append(rng.random(37), [math.inf] * 3)
    assert quantile(z) == math.inf
    assert math.isnan(quantile([], 0.95))                  # no data
    with pytest.raises(ValueError, match="nan"):
        quantile([1.0, math.nan])


def _slow_ci(x, q, n_boot, level, seed):
    """The definition, one resample at a time with numpy's percentile (finite data)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    qs = [np.percentile(np.asarray(x)[i], 100 * q) for i in idx]
    lo = (1 - level) / 2
    return np.percentile(qs, 100 * lo), np.percentile(qs, 100 * (1 - lo))


def test_bootstrap_interval_equals_the_one_resample_at_a_time_definition():
    x = np.random.default_rng(5).lognormal(size=60)
    lo, hi = bootstrap_quantile_ci(x, 0.95, n_boot=300, level=0.9, seed=11)
    slo, shi = _slow_ci(x, 0.95, 300, 0.9, 11)
    assert lo == pytest.approx(slo, abs=1e-12) and hi == pytest.approx(shi, abs=1e-12)
    assert bootstrap_quantile_ci(x, seed=11) == bootstrap_quantile_ci(x, seed=11)  # seeded
    assert all(math.isnan(v) for v in bootstrap_quantile_ci([1.0]))                # no data


def test_bootstrap_interval_covers_the_true_p95_and_narrows_with_more_runs():
    true = 0.95                     # uniform(0, 1)
    widths, covered = [], 0
    for n in (100, 1600):
        x = np.random.default_rng(n).random(n)
        lo, hi = bootstrap_quantile_ci(x, seed=1)
        covered += lo <= true <= hi
        widths.append(hi - lo)
    assert covered == 2
    assert widths[1] < 0.5 * widths[0]      # ~ 1/sqrt(n): a quarter, allow a half


def test_a_controller_that_diverges_often_has_an_infinite_upper_bound():
    x = np.append(np.full(36, 0.01), [math.inf] * 4)       # 10 % diverged
    lo, hi = bootstrap_quantile_ci(x, seed=2)
    assert hi == math.inf and quantile(x) == math.inf


def test_paired_difference_uses_the_draws_together():
    rng = np.random.default_rng(8)
    b = rng.lognormal(-4, 1, size=80)            # very spread over the draws
    a = 0.5 * b                                   # but a halves every draw's error
    d = paired_quantile_difference(a, b, seed=3)
    assert d["n"] == 80 and d["diff"] == pytest.approx(-0.5 * np.percentile(b, 95))
    assert d["p_a_lower"] == 1.0                  # a's p95 is lower in every resample
    assert d["ci"][1] < 0.0
    # unpaired (independent resamples) the same data would overlap; paired, a resample of
    # a is always half the same resample of b
    lo, hi = d["ci"]
    assert lo == pytest.approx(-0.5 * bootstrap_quantile_ci(b, seed=3)[1], rel=1e-12)
    assert hi == pytest.approx(-0.5 * bootstrap_quantile_ci(b, seed=3)[0], rel=1e-12)


def test_paired_difference_with_divergences():
    b = np.append(np.full(36, 0.02), [math.inf] * 4)      # b diverges in 10 %
    a = np.full(40, 0.03)                                  # a never, but larger errors
    d = paired_quantile_difference(a, b, seed=1)
    assert d["q_b"] == math.inf and d["diff"] == -math.inf and d["p_a_lower"] > 0.9
    both = paired_quantile_difference(b, b, seed=1)
    assert both["p_a_lower"] == 0.5 and math.isnan(both["diff"])
    with pytest.raises(ValueError, match="pair"):
        paired_quantile_difference([1.0, 2.0], [1.0])


def _records(spec, n=60):
    """cngftsm and sm on the same draws; sm 3x the error, and diverged in 1 of 10 draws;
    records in a shuffled order (the pairing must go by k, not by position)."""
    out = []
    for k in range(n):
        f = spec.draw(k)
        e = 0.002 + 0.05 * f["setpoint_delay_s"]
        for c, ek, div in (("cngftsm", e, False), ("sm", 3 * e, k % 10 == 3)):
            out.append({"key": f"{k}|hover_short|{c}", "k": k, "mission": "hover_short",
                        "controller": c, "factors": f, "error": None,
                        "mean_abs_error_m": [ek] * 3,
                        "mean_error_m": None if div else ek,
                        "max_abs_error_m": [3 * ek] * 3, "max_error_m": 3 * ek,
                        "convergence_time_s": 0.1, "failsafes": int(div),
                        "invalid_setpoints": 0, "diverged": div, "cpu_s": 0.4})
    random.Random(4).shuffle(out)
    return out


def test_summary_carries_intervals_and_the_paired_comparison_and_is_strict_json():
    spec = spec_from_mapping({"seed": 2, "missions": [HOVER], "controllers": ["cngftsm", "sm"],
                              "factors": {"setpoint_delay_s": {"dist": "uniform", "low": 0.0,
                                                               "high": 0.05}}}, file="b.yaml")
    recs = _records(spec)
    s = summarize(spec, recs)
    json.dumps(s, allow_nan=False)               # no NaN/Infinity in summary.json
    g = {x["controller"]: x for x in s["groups"]}
    c_err = np.array([r["mean_error_m"] for r in recs if r["controller"] == "cngftsm"])
    lo, hi = g["cngftsm"]["mean_error_m"]["p95_ci"]
    assert lo <= np.percentile(c_err, 95) <= hi
    assert g["cngftsm"]["p95_all_m"] == pytest.approx(np.percentile(c_err, 95))
    assert g["sm"]["diverged"] == 6 and g["sm"]["p95_all_m"] == "inf"   # 10 % diverged
    assert g["sm"]["p95_all_ci_m"][1] == "inf"
    (p,) = s["paired"]
    assert (p["a"], p["b"], p["n_pairs"]) == ("cngftsm", "sm", 60)
    assert p["diff_m"] == "-inf" and p["p_a_lower"] > 0.95
    # the same numbers whatever the records' order
    assert summarize(spec, sorted(recs, key=lambda r: r["key"]))["paired"] == s["paired"]
    t = comparison_table(s)
    assert "| hover_short | sm | 60 | 6 |" in t and "inf" in t
    assert f"{1e3 * np.percentile(c_err, 95):.2f}" in t


def test_the_error_cdf_counts_the_diverged_runs_in_its_denominator():
    from uam_offboard.campaign.analysis import cdf_points
    spec = spec_from_mapping({"seed": 2, "missions": [HOVER], "controllers": ["cngftsm", "sm"],
                              "factors": {"setpoint_delay_s": {"dist": "uniform", "low": 0.0,
                                                               "high": 0.05}}}, file="c.yaml")
    recs = _records(spec, n=40)
    v, frac, n, n_div = cdf_points(recs, "hover_short", "sm")
    assert (n, n_div, v.size) == (40, 4, 36)
    assert frac[-1] == pytest.approx(0.9)           # tops out at 1 - the divergence rate
    assert np.all(np.diff(v) >= 0) and v[0] == pytest.approx(
        1e3 * min(r["mean_error_m"] for r in recs if r["controller"] == "sm"
                  and r["mean_error_m"] is not None))
    _, frac_c, n_c, n_div_c = cdf_points(recs, "hover_short", "cngftsm")
    assert (n_c, n_div_c) == (40, 0) and frac_c[-1] == 1.0


def test_two_controllers_that_both_diverge_too_often_are_shown_as_such():
    spec = spec_from_mapping({"seed": 2, "missions": [HOVER], "controllers": ["cngftsm", "sm"],
                              "factors": {"setpoint_delay_s": {"dist": "uniform", "low": 0.0,
                                                               "high": 0.05}}}, file="d.yaml")
    recs = _records(spec, n=40)
    for r in recs:
        if r["controller"] == "cngftsm" and r["k"] % 10 == 5:
            r.update(diverged=True, mean_error_m=None)
    s = summarize(spec, recs)
    assert s["paired"][0]["p95_a_m"] == s["paired"][0]["p95_b_m"] == "inf"
    assert "| hover_short | sm | 40 | 4 |" in comparison_table(s)
    assert "both inf" in comparison_table(s)
