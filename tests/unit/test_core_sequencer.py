"""``Sequencer.step``'s common case (armed, in a commanded mode: no takeover check) and its
phase table, Given/When/Then, and against the step it replaced (``_check_takeover`` on
every step, the update found by name) on random observation sequences."""

from __future__ import annotations

import math
import random
from functools import cache
from pathlib import Path

import numpy as np

from uam_offboard.flight.sequencer import (
    _FAILSAFE_TEXT,
    Act,
    Observation,
    Sequencer,
    Step,
)
from uam_offboard.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]


@cache
def _mission():
    return load_mission(ROOT / "missions" / "hover.yaml",
                        {"takeoff.settle_s": 0.5,
                         "segments": [{"type": "hold", "duration_s": 2.0}]})


def _tracking(m=None) -> tuple[Sequencer, Observation]:
    """Given: a machine tracking, armed, OFFBOARD commanded (what the flight core sees)."""
    s = Sequencer(m or _mission())
    s.step_, s.streaming, s.engaged, s.adapt = Step.TRACKING, True, True, True
    s._armed_seen = s._expect_armed = True
    s._expect({"OFFBOARD"}, t_s=0.0)
    s.t_track_s = 0.0
    obs = Observation(armed=True, flight_mode="OFFBOARD", landed_state="IN_AIR", in_air=True,
                      height_m=1.0, pos_m=np.array([0.0, 0.0, 1.0]), vel_m_s=np.zeros(3))
    return s, obs


def test_given_tracking_in_offboard_when_a_step_sees_offboard_then_no_takeover_grace_over():
    s, obs = _tracking()
    assert s._grace_until == 3.0                 # the commanded change's grace is open
    out = s.step(0.1, obs)
    assert out == [] and s.step_ is Step.TRACKING and s.takeover is None
    assert s._grace_until == -math.inf           # a commanded mode showed: grace over


def test_given_tracking_when_the_mode_changes_then_the_pilot_has_it():
    s, obs = _tracking()
    s.step(0.1, obs)
    obs.flight_mode = "POSCTL"
    out = s.step(0.2, obs)
    assert [a.kind for a in out] == [Act.STOP_STREAM, Act.YIELD_TO_PILOT]
    assert s.step_ is Step.PILOT and s.takeover["kind"] == "pilot_takeover"


def test_given_unknown_among_the_accepted_modes_when_unknown_shows_then_the_grace_stays():
    s, obs = _tracking()
    s._expect({"OFFBOARD", "UNKNOWN"}, t_s=0.0)
    obs.flight_mode = "UNKNOWN"                  # a disarmed-like report: no verdict, no grace
    assert s.step(0.1, obs) == [] and s._grace_until > 0.0


def test_given_tracking_when_its_time_is_up_then_it_lands():
    s, obs = _tracking()
    out = s.step(_mission().duration_s, obs)
    assert s.tracking_done and s.step_ is Step.LANDING
    assert Act.LAND in [a.kind for a in out]


def _old_step(self: Sequencer, t_s: float, obs: Observation):
    """The step before the common case: _check_takeover every time, the update by name."""
    self._last_t = t_s
    self._obs = obs
    self._last_mode = obs.flight_mode
    self._last_height = obs.height_m
    for text in obs.texts:
        if _FAILSAFE_TEXT.search(text):
            self._failsafe_text_t = t_s
    if self.step_ in (Step.PREFLIGHT, Step.DONE):
        return []
    out = self._check_takeover(t_s, obs)
    if out is not None:
        return out
    return getattr(self, "_update_" + self.step_.value[0])(t_s, obs)


def _snapshot(s: Sequencer) -> dict:
    keep = {}
    for k, v in vars(s).items():
        if k in ("mission", "options", "_obs", "reference", "handover", "_approach"):
            continue
        keep[k] = list(v) if hasattr(v, "__iter__") and not isinstance(v, str) else v
    return keep


def test_the_step_is_the_old_step_on_random_sequences():
    rng = random.Random(3)
    modes = ["OFFBOARD", "HOLD", "LAND", "POSCTL", "UNKNOWN", "TAKEOFF", "READY"]
    for trial in range(300):
        a, oa = _tracking()
        b, ob = _tracking()
        if trial % 3 == 1:                       # the accepted modes of other phases
            allowed = set(rng.sample(modes, rng.randint(1, 3)))
            a._expect(allowed, t_s=0.0)
            b._expect(allowed, t_s=0.0)
        t = 0.0
        for _ in range(40):
            t += rng.choice((0.004, 0.01, 0.5, 1.0))
            change = dict(armed=rng.random() > 0.1, link_ok=rng.random() > 0.05,
                          flight_mode=rng.choice(modes) if rng.random() < 0.2
                          else oa.flight_mode,
                          texts=("Failsafe activated",) if rng.random() < 0.05 else ())
            for o in (oa, ob):
                for k, v in change.items():
                    setattr(o, k, v)
            ra = a.step(t, oa)
            rb = _old_step(b, t, ob)
            assert [(x.kind, x.text) for x in ra] == [(x.kind, x.text) for x in rb]
            assert _snapshot(a) == _snapshot(b), (trial, t)
            if a.step_ is Step.DONE:
                break
