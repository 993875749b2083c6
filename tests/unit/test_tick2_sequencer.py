"""Sequencer.step's tracking common case (branch tick2): the end of the tracking is decided
by the same comparison as ``_update_tracking``'s, ``t >= t_track_s + duration - 1e-9``, to
the last bit, however the tracking's start was set."""

from __future__ import annotations

import numpy as np
import pytest
from test_core_sequencer import _mission, _tracking

from uam_offboard.flight.sequencer import Act, Step


@pytest.mark.parametrize("t0", [0.0, 3.7, 12.345678901])
def test_given_tracking_when_the_end_threshold_passes_then_it_lands_on_that_step(t0):
    s, obs = _tracking()
    s.t_track_s = t0                                  # set directly, as tests and drivers do
    end = t0 + _mission().duration_s - 1e-9           # _update_tracking's threshold
    before = np.nextafter(end, -np.inf)
    assert s.step(before, obs) == [] and s.step_ is Step.TRACKING and not s.tracking_done
    out = s.step(end, obs)
    assert s.step_ is Step.LANDING and s.tracking_done and s.t_track_end_s == end
    assert Act.LAND in [a.kind for a in out]


def test_given_the_machine_enters_tracking_then_its_end_follows_the_entry_time():
    s, obs = _tracking()
    s.step_ = Step.SETTLE
    s._enter(Step.TRACKING, 5.0)
    assert s.t_track_s == 5.0 and s.reference.t0_s == 5.0
    end = 5.0 + _mission().duration_s - 1e-9
    assert s.step(np.nextafter(end, -np.inf), obs) == [] and s.step_ is Step.TRACKING
    s.step(end, obs)
    assert s.step_ is Step.LANDING


def test_given_tracking_when_the_time_is_nan_then_it_keeps_tracking():
    s, obs = _tracking()
    assert s.step(float("nan"), obs) == [] and s.step_ is Step.TRACKING
