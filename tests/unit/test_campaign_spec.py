"""The campaign file: typed factors, distributions, seeded draws, clear errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from uam_offboard.campaign.analysis import spearman
from uam_offboard.campaign.spec import FACTORS, CampaignSpecError, load_spec, spec_from_mapping

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "campaigns" / "missions" / "hover_short.yaml")


def spec(factors=None, **kw):
    data = {"seed": 11, "missions": [HOVER], "controllers": ["cngftsm", "sm"],
            "factors": factors or {}, **kw}
    return spec_from_mapping(data, file="t.yaml")


def test_shipped_specs_load():
    files = sorted((ROOT / "campaigns").glob("*.yaml"))
    assert {f.name for f in files} >= {"smoke.yaml", "robustness.yaml", "gains_cngftsm.yaml",
                                       "robustness_cngftsm.yaml", "arm_lag.yaml",
                                       "arm_lag_commanded.yaml"}
    for f in files:
        s = load_spec(f)
        assert s.missions and s.controllers and s.randomized()


def test_the_robustness_files_share_their_draws():
    """The campaigns of docs/campaigns.md's Results fly robustness.yaml's draws, k for k
    (the paired comparisons rest on it); the gps cell differs in the sensor profile only."""
    rob = load_spec(ROOT / "campaigns" / "robustness.yaml")
    for name in ("robustness_cngftsm.yaml", "gains_cngftsm.yaml", "robustness_missions.yaml",
                 "gains_baselines.yaml", "gains_baselines_b.yaml", "gains_baselines_missions.yaml",
                 "spiral_speed.yaml"):
        other = load_spec(ROOT / "campaigns" / name)
        assert other.seed == rob.seed and other.factors == rob.factors, name
        assert other.draw(7) == rob.draw(7) and other.sim_seed(7) == rob.sim_seed(7)
    gps = load_spec(ROOT / "campaigns" / "robustness_gps.yaml")
    assert {k: v for k, v in gps.factors.items() if k != "estimator_profile"} == rob.factors
    assert gps.draw(7) == {**rob.draw(7), "estimator_profile": "gps_outdoor"}
    assert gps.sim_seed(7) == rob.sim_seed(7)


def test_the_four_controller_files_fly_the_same_controllers():
    """The polygon and the paper's three missions compare the same four columns (the
    baselines at the gains the baselines' campaign picked), and the gps cell's baseline is
    one of them."""
    rob = load_spec(ROOT / "campaigns" / "robustness.yaml")
    mis = load_spec(ROOT / "campaigns" / "robustness_missions.yaml")
    gps = load_spec(ROOT / "campaigns" / "robustness_gps.yaml")
    assert [c.label for c in rob.controllers] == ["cngftsm", "ngftsm", "sm", "smpid"]
    assert rob.controllers == mis.controllers
    assert all(c in rob.controllers for c in gps.controllers) and len(gps.controllers) == 2


def test_draw_is_a_pure_function_of_seed_and_k():
    f = {"setpoint_delay_s": {"dist": "uniform", "low": 0.0, "high": 0.05},
         "arm_servo_lag_s": {"dist": "lognormal", "median": 0.17, "sigma": 0.4,
                             "low": 0.02, "high": 1.0}}
    a, b = spec(f), spec(f)
    draws = [a.draw(k) for k in range(20)]
    assert [b.draw(k) for k in reversed(range(20))] == draws[::-1]   # any order
    assert len({d["setpoint_delay_s"] for d in draws}) == 20        # k changes the draw
    assert spec(f, seed=12).draw(3) != draws[3]                     # seed changes it
    # a factor's draw does not depend on which other factors the file names
    only = spec({"arm_servo_lag_s": f["arm_servo_lag_s"]})
    assert [only.draw(k)["arm_servo_lag_s"] for k in range(20)] == \
        [d["arm_servo_lag_s"] for d in draws]
    assert only.draw(0)["setpoint_delay_s"] == FACTORS["setpoint_delay_s"].default
    assert a.sim_seed(4) == b.sim_seed(4) != a.sim_seed(5)


def test_distributions_respect_their_bounds_and_kinds():
    s = spec({"setpoint_delay_s": {"dist": "normal", "mean": 0.02, "std": 0.05,
                                   "low": 0.005, "high": 0.04},
              "wind_gear": {"dist": "choice", "values": [0, 2], "weights": [1, 3]},
              "body_mass_scale": 1.1, "turbulence": {"dist": "choice",
                                                     "values": [True, False]}})
    d = [s.draw(k) for k in range(400)]
    sp = np.array([x["setpoint_delay_s"] for x in d])
    assert sp.min() >= 0.005 and sp.max() <= 0.04 and (sp == 0.04).any()   # clipped
    gears = [x["wind_gear"] for x in d]
    assert set(gears) == {0, 2} and all(isinstance(g, int) for g in gears)
    assert 0.65 < gears.count(2) / 400 < 0.85                               # weights
    assert {x["body_mass_scale"] for x in d} == {1.1}
    assert s.randomized() == ["setpoint_delay_s", "wind_gear", "turbulence"]
    ln = spec({"arm_servo_lag_s": {"dist": "lognormal", "median": 0.2, "sigma": 0.3,
                                   "low": 0.01, "high": 2.0}})
    v = np.array([ln.draw(k)["arm_servo_lag_s"] for k in range(2000)])
    assert abs(np.median(v) - 0.2) < 0.01


@pytest.mark.parametrize("factors, key, text", [
    ({"no_such": 1}, "factors.no_such", "unknown factor"),
    ({"setpoint_delay_s": {"dist": "beta"}}, "factors.setpoint_delay_s.dist", "expected one of"),
    ({"setpoint_delay_s": {"dist": "uniform", "low": 0.0}}, "factors.setpoint_delay_s.high",
     "missing"),
    ({"setpoint_delay_s": {"dist": "uniform", "low": 0.0, "high": 2.0}},
     "factors.setpoint_delay_s", "within the factor's range"),
    ({"setpoint_delay_s": {"dist": "normal", "mean": 0.01, "std": 0.01}},
     "factors.setpoint_delay_s", "give low/high to clip"),
    ({"setpoint_delay_s": {"dist": "uniform", "low": 0.0, "hi": 0.1}},
     "factors.setpoint_delay_s.hi", "unknown key"),
    ({"wind_gear": {"dist": "choice", "values": [0, 3]}}, "factors.wind_gear.values[1]",
     "expected one of"),
    ({"turbulence": {"dist": "uniform", "low": 0, "high": 1}}, "factors.turbulence.dist",
     "fixed or choice"),
    ({"wind_gear": 1, "wind_speed_m_s": 3.0}, "factors.wind_speed_m_s", "not both"),
])
def test_bad_factors_name_file_key_and_expectation(factors, key, text):
    with pytest.raises(CampaignSpecError) as ei:
        spec(factors)
    msg = str(ei.value)
    assert msg.startswith("t.yaml") and key in msg and text in msg


def test_a_factor_the_loop_cannot_apply_is_refused_not_ignored(monkeypatch):
    # every factor is applied today; the refusal stays for the next one declared early
    import dataclasses

    from uam_offboard.campaign import spec as spec_mod
    fac = dataclasses.replace(FACTORS["rate_p_scale"], name="future_x", applied=False,
                              needs="a model of it")
    monkeypatch.setitem(spec_mod.FACTORS, "future_x", fac)
    spec({"future_x": fac.default})                # the default is fine
    with pytest.raises(CampaignSpecError) as ei:
        spec({"future_x": 0.5})
    msg = str(ei.value)
    assert "factor 'future_x' cannot be applied" in msg and "\n" not in msg


def test_errors_carry_the_line(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"seed": 1, "missions": [HOVER], "controllers": ["cngftsm"],
                                 "factors": {"arm_servo_lag_s": {"dist": "uniform",
                                                                 "low": 0.1, "high": 9.0}}},
                                sort_keys=False))
    with pytest.raises(CampaignSpecError) as ei:
        load_spec(p)
    assert str(ei.value).startswith(f"{p}:")
    for bad, key in (({"missions": []}, "missions"), ({"controllers": ["pid"]},
                     "controllers[0].name"), ({"bogus": 1}, "bogus"),
                     ({"missions": ["nope.yaml"]}, "missions[0]")):
        data = {"seed": 1, "missions": [HOVER], "controllers": ["cngftsm"], **bad}
        with pytest.raises(CampaignSpecError, match=key.replace("[", r"\[")):
            spec_from_mapping(data, file="x.yaml")


def test_gains_grid_is_controllers_times_gain_sets_over_the_mission_gains():
    s = spec_from_mapping({"seed": 1, "missions": [HOVER], "controllers": ["sm"],
                           "gains_grid": [{"name": "cngftsm", "grid": {
                               "position.alpha": [[2.0, 2.0, 2.0], [4.0, 4.0, 4.0]],
                               "position.lam": [[2.0] * 3, [3.0] * 3]}}]}, file="g.yaml")
    labels = [c.label for c in s.controllers]
    assert labels[0] == "sm" and len(labels) == 5
    assert "cngftsm[alpha=4,lam=3]" in labels
    v = s.controllers[labels.index("cngftsm[alpha=4,lam=3]")]
    mission_gains = {"position": {"alpha": [3.0] * 3, "boundary_layer": 0.02},
                     "rbf_position": {"delta": 0.3}}
    g = v.gains_for("cngftsm", mission_gains)
    assert g["position"] == {"alpha": [4.0] * 3, "boundary_layer": 0.02, "lam": [3.0] * 3}
    assert g["rbf_position"] == {"delta": 0.3}
    assert len(s.all_runs(3)) == 3 * 5
    with pytest.raises(CampaignSpecError, match="controllers"):
        spec_from_mapping({"missions": [HOVER], "controllers": ["sm", "sm"]}, file="d.yaml")
    with pytest.raises(CampaignSpecError, match="boundary_layerx"):
        spec_from_mapping({"missions": [HOVER], "controllers": [
            {"name": "sm", "gains": {"position": {"boundary_layerx": 1}}}]}, file="d.yaml")


def test_spearman_against_hand_values():
    rho, p = spearman([1, 2, 3, 4, 5, 6], [2, 4, 6, 8, 10, 100])
    assert rho == pytest.approx(1.0) and p < 0.01
    # ties get average ranks: x ranks (1.5,1.5,3,4,5), y ranks (1,2,3,5,4)
    rho, _ = spearman([1, 1, 2, 3, 4], [1, 2, 3, 5, 4])
    rx, ry = np.array([1.5, 1.5, 3, 4, 5]), np.array([1, 2, 3, 5, 4])
    assert rho == pytest.approx(np.corrcoef(rx, ry)[0, 1])
    rng = np.random.default_rng(0)
    rho, p = spearman(rng.normal(size=500), rng.normal(size=500))
    assert abs(rho) < 0.12 and p > 0.01
    assert all(math.isnan(v) for v in spearman([1, 1, 1, 1], [1, 2, 3, 4]))
