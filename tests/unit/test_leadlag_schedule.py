"""The gain schedule from the inner loop (control/leadlag.scheduled_config, reached through
flight/setpoint.build_offboard_control(..., inner_loop=...)): a vehicle with a margin keeps
the mission's gains and lead exactly; a slow-inner-loop vehicle gets a slower RBF and a
smaller lead; and draw 143 of campaigns/robustness_missions.yaml, which limit-cycles into
the speed rule with the mission's gains, flies its hover with the scheduled ones."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from uam_offboard.control.leadlag import (
    MIN_INV_MS,
    InnerLoop,
    margins,
    outer_from_config,
    scheduled_config,
)
from uam_offboard.flight.setpoint import build_offboard_control
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
from leadlag_margin import inner_of_draw  # noqa: E402

HOVER = ROOT / "missions" / "hover.yaml"
SPEC = ROOT / "campaigns" / "robustness_missions.yaml"


def _draw(k: int) -> dict:
    from uam_offboard.campaign.spec import load_spec
    return load_spec(SPEC).draw(k)


def _control(mission, inner, f=None):
    kw = {} if f is None else dict(setpoint_delay_s=f["setpoint_delay_s"],
                                   telemetry_delay_s=f["telemetry_delay_s"])
    return build_offboard_control(mission, UamParams.paper(), hover_thrust_norm=0.5,
                                  thr_mdl_fac=0.0, inner_loop=inner, **kw)


def test_without_an_inner_loop_the_mission_flies_its_own_gains_and_lead():
    m = load_mission(HOVER)
    oc = _control(m, None)
    assert oc.attitude_lead_s == m.controller.attitude_lead_s == 0.1
    assert oc.controller.config.rbf_position == m.controller.config.rbf_position


@pytest.mark.parametrize("k", [0, 5, 11])
def test_given_a_vehicle_with_margin_then_the_schedule_changes_nothing(k):
    m = load_mission(HOVER)
    f = _draw(k)
    oc = _control(m, inner_of_draw(f), f)
    assert oc.attitude_lead_s == m.controller.attitude_lead_s
    assert oc.controller.config.rbf_position == m.controller.config.rbf_position
    assert oc.controller.config.position == m.controller.config.position


@pytest.mark.parametrize("k", [47, 129, 139, 143])
def test_given_a_slow_inner_loop_then_the_rbf_slows_and_the_lead_shrinks_to_keep_the_margin(k):
    m = load_mission(HOVER)
    f = _draw(k)
    inner = inner_of_draw(f)
    oc = _control(m, inner, f)
    cfg = oc.controller.config
    assert oc.attitude_lead_s < m.controller.attitude_lead_s
    assert cfg.rbf_position.delta >= m.controller.config.rbf_position.delta
    assert cfg.position == m.controller.config.position       # the surface is kept
    o = outer_from_config(cfg, rbf=True, lead_s=oc.attitude_lead_s, period_s=0.01,
                          setpoint_delay_s=f["setpoint_delay_s"],
                          telemetry_delay_s=f["telemetry_delay_s"])
    mg = margins(o, inner)
    assert mg.stable and 1.0 / mg.peak_sensitivity >= MIN_INV_MS
    # the mission's own loop on that vehicle did not have it
    o0 = outer_from_config(m.controller.config, rbf=True, lead_s=0.1, period_s=0.01,
                           setpoint_delay_s=f["setpoint_delay_s"],
                           telemetry_delay_s=f["telemetry_delay_s"])
    m0 = margins(o0, inner)
    assert not m0.stable or 1.0 / m0.peak_sensitivity < 0.1


def test_schedule_of_a_baseline_changes_only_its_lead():
    from uam_offboard.control.config import gains_from_mapping
    cfg = gains_from_mapping("smpid", {"position": {"alpha": [3.0] * 3, "lam": [2.0] * 3}})
    inner = InnerLoop(motor_time_constant_s=0.059).scaled(att_p=1.04, rate_p=0.8)
    c2, lead, _ = scheduled_config(cfg, 0.1, inner, period_s=0.01, setpoint_delay_s=0.01,
                                   telemetry_delay_s=0.007)
    assert c2 == cfg and 0.0 <= lead <= 0.3


def _fly_draw(k: int, mission_path: Path, scheduled: bool) -> dict:
    """Draw k of the campaign through the campaign's own in-process flight
    (campaign/adapter._fly: the truth's PX4 gains, motors, link, wind), CNGFTSM with the
    mission's gains or with what build_offboard_control schedules for that vehicle."""
    from uam_offboard.campaign import adapter
    m = load_mission(mission_path)
    f = dict(_draw(k))
    gains = json.loads(json.dumps(dict(m.controller.gains)))
    if scheduled:
        oc = _control(m, inner_of_draw(f), f)
        gains.setdefault("rbf_position", {})["delta"] = oc.controller.config.rbf_position.delta
        f["attitude_lead_s"] = oc.attitude_lead_s
        assert oc.controller.config.position == m.controller.config.position
    return adapter._fly(str(mission_path), "cngftsm", json.dumps(gains, sort_keys=True), f,
                        _sim_seed(k), False)


def _sim_seed(k: int) -> int:
    from uam_offboard.campaign.spec import load_spec
    return load_spec(SPEC).sim_seed(k)


def test_draw_143_limit_cycles_with_the_missions_gains_and_flies_with_the_schedule():
    before = _fly_draw(143, HOVER, scheduled=False)
    assert not before["completed"]
    assert any("speed" in str(fs) for fs in before.get("failsafes") or [])
    after = _fly_draw(143, HOVER, scheduled=True)
    assert after["completed"] and not after.get("failsafes")
    assert max(after["max_abs_error_m"]) < 0.5
    assert max(after["mean_abs_error_m"]) < 0.08


@pytest.mark.parametrize("name", ["polygon_1m8", "hover", "square", "spiral"])
def test_the_nominal_vehicle_keeps_every_shipped_missions_gains_and_lead(name):
    # PX4's defaults, 30 ms motors, the 10 ms / 2 ms link of `fly --sim`: the nominal
    # flights cannot change when the schedule is switched on
    m = load_mission(ROOT / "missions" / f"{name}.yaml")
    oc = _control(m, InnerLoop(), {"setpoint_delay_s": 0.01, "telemetry_delay_s": 0.002})
    assert oc.attitude_lead_s == m.controller.attitude_lead_s
    assert oc.controller.config.rbf_position == m.controller.config.rbf_position
