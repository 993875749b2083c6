"""A campaign draw that ended in the takeoff before the home fix now flies (gps_outdoor).

Draw 0 of campaigns/robustness_gps.yaml: with the GNSS estimator the estimate on the ground is
tenths of a metre off the truth. The app takes home from the estimate before arming (as against
PX4); the sim's commander used to keep home at the local origin and climb MIS_TAKEOFF_ALT above
it, so the app timed out waiting for 1.8 m above *its* home (45 of the 200 draws did). Now the
commander sets home from the estimate at arming, as PX4's Commander::arm ->
HomePosition::setHomePosition, and the takeoff ends 1.8 m above it in the estimate's frame.
In process (app/offline.py), faster than real time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import uam_offboard.app.offline as offline
from uam_offboard.campaign.adapter import fly_run
from uam_offboard.campaign.spec import load_spec
from uam_offboard.sim.commander import Commander

SPEC = Path(__file__).resolve().parents[2] / "campaigns" / "robustness_gps.yaml"
DRAW = 0          # failed in the takeoff before the fix (both controllers)


class RecordingCommander(Commander):
    """The sim's commander, noting home and the true position at each arming and where the
    takeoff handed over to Hold."""

    made: list = []

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.armings: list = []
        self.takeoff_done_ned_m = None
        RecordingCommander.made.append(self)

    def _arm(self, t_s):
        out = super()._arm(t_s)
        if self.armed and not self.armings:
            self.armings.append((self.home_ned_m.copy(),
                                 np.array(self.vehicle.truth_pos_ned_m, dtype=float)))
        return out

    def update(self, t_s):
        was = self.mode.name
        out = super().update(t_s)
        if was == "TAKEOFF" and self.mode.name == "HOLD" and self.takeoff_done_ned_m is None:
            self.takeoff_done_ned_m = np.array(self.vehicle.pos_ned_m, dtype=float)
        return out


@pytest.fixture
def recording(monkeypatch):
    RecordingCommander.made = []
    monkeypatch.setattr(offline, "Commander", RecordingCommander)
    return RecordingCommander.made


def test_gps_outdoor_draw_that_timed_out_in_the_takeoff_now_flies(recording):
    spec = load_spec(str(SPEC))
    (run,) = [r for r in spec.runs_for(DRAW) if r.controller.label == "cngftsm"]
    assert run.factors["estimator_profile"] == "gps_outdoor"
    rec = fly_run(run)
    assert rec["error"] is None, rec["error"]
    assert rec["completed"] and not rec["diverged"], rec.get("divergence_reason")
    assert rec["tracking_samples"] > 0 and rec["max_error_m"] < 0.5
    (cmd,) = recording
    home, truth = cmd.armings[0]
    # the situation of the bug: home (the estimate at arming) is well off the truth ...
    assert abs(home[2] - truth[2]) > 0.3
    # ... and the takeoff ended 1.8 m above that home, in the estimate's frame
    assert cmd.takeoff_done_ned_m is not None
    assert home[2] - cmd.takeoff_done_ned_m[2] == pytest.approx(1.8, abs=0.2)
