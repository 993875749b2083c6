"""The SM and SMPID baselines as the app flies them (issue 15, the baselines in flight).

A mission's ``controller.gains.position`` tunes the NGFTSM surface for PX4's attitude loop;
the baselines must get the linear equivalent of that tuning (config.baselines_follow_surface),
not the study's cascade gains (Kp 100 s^-2), which PX4's slower attitude loop cannot follow.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.control import default_config, gains_from_mapping
from uam_offboard.control import kernels as K
from uam_offboard.control.config import SMPID_KI_PER_KP2
from uam_offboard.control.layout import pack_gains
from uam_offboard.errors import ConfigError
from uam_offboard.mission import load_mission

POLYGON = Path(__file__).resolve().parents[2] / "missions" / "polygon_1m8.yaml"
TUNED = {"position": {"alpha": [3.0, 3.0, 3.0], "lam": [3.0, 3.0, 3.0], "boundary_layer": 0.02},
         "rbf_position": {"delta": 0.3, "width": 2.0}}


# ------------------------------------------------------------------------ closed form
def test_a_tuned_surface_reaches_the_baselines_gains():
    sm = gains_from_mapping("sm", TUNED)
    assert sm.sm_position.c == (3.0, 3.0, 3.0) and sm.sm_position.k == (3.0, 3.0, 3.0)
    assert sm.sm_position.boundary_layer == 0.02 and sm.sm_position.eps == sm.position.eta
    pid = gains_from_mapping("smpid", TUNED)
    assert pid.smpid_position.kp == (3.0, 3.0, 3.0) and pid.smpid_position.k == (3.0, 3.0, 3.0)
    assert pid.smpid_position.ki == pytest.approx((SMPID_KI_PER_KP2 * 9.0,) * 3)
    # the attitude loop was not retuned: its baselines keep their defaults
    d = default_config("sm", "underactuated")
    assert sm.sm_attitude == d.sm_attitude and pid.smpid_attitude == d.smpid_attitude


def test_the_rule_reproduces_the_shipped_underactuated_baselines():
    """The untouched defaults already obey the rule (only the law differs between them)."""
    for name in ("sm", "smpid"):
        d = default_config(name, "underactuated")
        again = gains_from_mapping(name, {"position": {}, "attitude": {}})
        assert again == d


def test_explicit_baseline_keys_win_field_by_field():
    cfg = gains_from_mapping("sm", {**TUNED, "sm_position": {"eps": [0.2, 0.2, 0.2]}})
    assert cfg.sm_position.eps == (0.2, 0.2, 0.2)
    assert cfg.sm_position.c == (3.0, 3.0, 3.0)          # still from the surface
    with pytest.raises(ConfigError, match=r"controller\.gains\.position\.alpah"):
        gains_from_mapping("sm", {"position": {"alpah": 1}})


@pytest.mark.parametrize("name", ["sm", "smpid"])
def test_baseline_law_is_the_surface_linear_part(name):
    """channel_law in closed form: SM u = (c + k) edot + c k e equals the NGFTSM surface's
    linear part alpha edot + lam (edot + alpha e) with the same tuning (SMPID: plus
    ki e + k ki int(e))."""
    cfg = gains_from_mapping(name, TUNED)
    g = pack_gains(cfg)
    base = K.GLOBAL.pos
    kind = int(g[K.GLOBAL.kind])
    rng = np.random.default_rng(3)
    # the linear part only: beyond |e| = approach_accel / slope^2 the surface is shaped
    # (kernels.approach_term; tested in test_control.py and test_mutants_approach.py)
    e_lin = min(0.4, 0.95 * cfg.position.approach_accel / 3.0 ** 2)
    assert e_lin > 0.3                    # still a wide range of errors, not a vacuous test
    for _ in range(200):
        ed, ie = rng.uniform(-0.4, 0.4, 2)
        e = rng.uniform(-e_lin, e_lin)
        s, u = K.channel_law(kind, g, base, 0, e, ed, ie)
        a, lam = 3.0, 3.0
        if name == "sm":
            assert s == pytest.approx(ed + a * e, abs=1e-12)
            # the switching term sat(s / 0.02) eps is the only other term
            sw = cfg.sm_position.eps[0] * np.clip(s / 0.02, -1.0, 1.0)
            assert u == pytest.approx(a * ed + lam * (ed + a * e) + sw, abs=1e-12)
        else:
            ki = SMPID_KI_PER_KP2 * a * a
            assert s == pytest.approx(ed + a * e + ki * ie, abs=1e-12)
            sw = cfg.smpid_position.eps[0] * np.clip(s / 0.02, -1.0, 1.0)
            assert u == pytest.approx(a * ed + ki * e + lam * s + sw, abs=1e-12)


# ------------------------------------------------------------------- offline flight
@cache
def _polygon(law: str) -> dict:
    # the surface the fix was measured on (alpha = lam = 3, the baselines' shipped surface in
    # campaigns/robustness.yaml); the polygon's own CNGFTSM surface is softer since 2026-12-16
    m = load_mission(POLYGON, {"controller.name": law,
                               "controller.gains.position.alpha": [3.0, 3.0, 3.0],
                               "controller.gains.position.lam": [3.0, 3.0, 3.0]})
    return fly_offline(m, options=OfflineOptions(wind_gear=0, keep_trace=True))


@pytest.mark.parametrize("law", ["sm", "smpid"])
def test_baseline_flies_the_polygon_in_calm_air(law):
    """Before the fix both tripped the 1 m/s speed rule 7 s in, swinging +-0.25 m in y at
    ~1 Hz (the study's Kp 100 s^-2 against PX4's attitude loop); now they complete within
    a few millimetres, as NGFTSM with the same surface does."""
    doc = _polygon(law)
    assert doc["completed"] is True and not doc["failsafes"]
    tr = doc["trace"]
    e = np.abs(tr["e_m"][np.array(tr["phase"]) == "tracking"])
    assert len(e) > 1000
    assert e.mean(axis=0).max() < 0.004
    assert e.max() < 0.012
    assert np.nanmax(tr["tilt_sp_deg"]) < 6.0
