"""Campaign statistics on hand-made records: the numbers the report prints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uam_offboard.campaign.analysis import factor_table, summarize, table, write_report
from uam_offboard.campaign.spec import spec_from_mapping

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")


def records(spec, n=40):
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        f = spec.draw(k)
        for c in ("cngftsm", "sm"):
            # sm's error grows with the delay, cngftsm's does not
            e = 0.002 + (0.5 * f["setpoint_delay_s"] if c == "sm" else 0.0) \
                + 1e-4 * rng.random()
            out.append({"key": f"{k}|hover_short|{c}", "k": k, "mission": "hover_short",
                        "controller": c, "factors": f, "error": None,
                        "mean_abs_error_m": [e, e / 2, e / 4], "mean_error_m": e,
                        "max_abs_error_m": [3 * e] * 3, "max_error_m": 3 * e,
                        "convergence_time_s": 0.1, "failsafes": 0, "invalid_setpoints": 0,
                        "robustness_error_m": 0.0005 if c == "cngftsm" else 0.01,
                        "diverged": c == "sm" and k % 10 == 0, "cpu_s": 0.4})
    out.append({"key": "99|hover_short|sm", "k": 99, "mission": "hover_short",
                "controller": "sm", "factors": spec.draw(99), "error": "RuntimeError: x",
                "diverged": True, "cpu_s": 0.1})
    return out


def test_statistics_divergence_robustness_and_factor_ranking(tmp_path):
    spec = spec_from_mapping({"seed": 2, "missions": [HOVER], "controllers": ["cngftsm", "sm"],
                              "factors": {"setpoint_delay_s": {"dist": "uniform", "low": 0.0,
                                                               "high": 0.05},
                                          "body_mass_scale": {"dist": "uniform", "low": 0.9,
                                                              "high": 1.1}}}, file="a.yaml")
    recs = records(spec)
    s = summarize(spec, recs)
    g = {x["controller"]: x for x in s["groups"]}
    assert [x["controller"] for x in s["groups"]] == ["cngftsm", "sm"]
    sm = g["sm"]
    assert sm["runs"] == 41 and sm["errors"] == 1
    assert sm["diverged"] == 5 and sm["divergence_rate"] == pytest.approx(5 / 41)
    e = np.array([r["mean_error_m"] for r in recs if r["controller"] == "sm" and
                  r["error"] is None])
    assert sm["mean_error_m"]["p95"] == pytest.approx(np.percentile(e, 95))
    assert sm["mean_error_m"]["median"] == pytest.approx(np.median(e))
    assert sm["mean_error_axes_m"]["y"]["max"] == pytest.approx(e.max() / 2)
    assert g["cngftsm"]["robust_fraction"] == 1.0 and sm["robust_fraction"] == 0.0
    top = sm["factors"][0]
    assert top["factor"] == "setpoint_delay_s" and top["rho"] > 0.95 and top["p"] < 1e-6
    assert all(abs(f["rho"]) < 0.5 for f in g["cngftsm"]["factors"])
    t = table(s)
    assert "| hover_short | sm | 41 |" in t and "5 (12.2 %)" in t
    assert "setpoint_delay_s +" in factor_table(s)
    write_report(spec, recs, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "![error_cdf_hover_short.png](error_cdf_hover_short.png)" in md
    assert (tmp_path / "factors_hover_short.png").stat().st_size > 1000


def test_the_total_lag_is_ranked_beside_its_parts():
    from uam_offboard.campaign.analysis import factor_ranking, ranked_factors
    spec = spec_from_mapping({"seed": 4, "missions": [HOVER], "controllers": ["cngftsm"],
                              "factors": {n: {"dist": "uniform", "low": 0.0, "high": 0.03}
                                          for n in ("setpoint_delay_s",
                                                    "motor_time_constant_s")}},
                             file="l.yaml")
    assert ranked_factors(spec)[-1] == "lag_total_s"
    recs = []
    for k in range(60):
        f = spec.draw(k)
        lag = f["setpoint_delay_s"] + f["telemetry_delay_s"] + f["motor_time_constant_s"]
        recs.append({"factors": f, "mean_error_m": lag ** 3})   # only the sum matters
    top = factor_ranking(recs, ranked_factors(spec))[0]
    assert top["factor"] == "lag_total_s" and top["rho"] == pytest.approx(1.0)
