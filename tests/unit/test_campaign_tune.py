"""tools/tune_offline.py is a campaign over gains: its grid becomes a gains_grid over the
robustness spread (or fixed delays), checked by the campaign loader."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from uam_offboard.campaign.spec import load_spec, spec_from_mapping

ROOT = Path(__file__).resolve().parents[2]
spec_ = importlib.util.spec_from_file_location("tune_offline", ROOT / "tools" /
                                               "tune_offline.py")
tune = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(tune)
POLYGON = str(ROOT / "missions" / "polygon_1m8.yaml")


def test_the_grid_becomes_a_gains_campaign_over_the_robustness_spread():
    doc = tune.build_spec(POLYGON, ["alpha=2,3", "lam=2", "delta=0.3,0.5"], runs=5,
                          spread=None, delays=None)
    s = spec_from_mapping(doc, file="tune")
    labels = [c.label for c in s.controllers]
    assert len(labels) == 4 and "cngftsm[alpha=2,lam=2,delta=0.3]" in labels
    c = s.controllers[0]
    g = c.gains_for("cngftsm", {"position": {"alpha": [3.0] * 3, "lam": [2.0] * 3,
                                             "boundary_layer": 0.02}})
    assert g["position"]["alpha"] == [2.0] * 3 and g["position"]["boundary_layer"] == 0.02
    assert g["rbf_position"]["delta"] == 0.3
    rob = load_spec(ROOT / "campaigns" / "gains_cngftsm.yaml")
    assert s.seed == rob.seed and s.factors == rob.factors      # the same draws
    assert s.runs == 5 and not s.robustness


def test_fixed_delays_replace_the_spread():
    s = spec_from_mapping(tune.build_spec(POLYGON, ["lam=2,3"], runs=2, spread=None,
                                          delays="0.01,0.025"), file="tune")
    assert list(s.factors) == ["setpoint_delay_s"]
    assert {s.draw(k)["setpoint_delay_s"] for k in range(20)} == {0.01, 0.025}


@pytest.mark.parametrize("grid", [["lead=0.1"], ["alpha"], ["lam=x"], []])
def test_bad_grids_exit_naming_the_item(grid):
    with pytest.raises(SystemExit):
        tune.build_spec(POLYGON, grid, runs=1, spread=None, delays=None)
