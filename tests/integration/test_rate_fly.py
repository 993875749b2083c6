"""A short hover flown by the app against the sim with this branch's telemetry (issue 14
item 6): the truth side channel reaches the log at its 10 Hz, the arm joints come from the
DEBUG_FLOAT_ARRAY (the log's joint columns are the sim's, not NaN), and no telemetry request
was refused. Real MAVSDK against the sim child on free ports; everything started ends."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from test_fly_support import write_mission

from uam_offboard.app.runner import FlightRunner, FlyOptions
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.records import Phase, read_flight_log
from uam_offboard.sim.endpoint import SIDE_CHANNEL_MAX_HZ
from uam_offboard.sim.launch import free_udp_port, run_sim_process

pytestmark = pytest.mark.integration


def test_hover_logs_the_truth_at_its_rate_and_flies_on_the_arm_array(tmp_path):
    mission = write_mission(tmp_path, "polygon_1m8", "rate-hover",
                            takeoff={"altitude_m": 1.0, "settle_s": 0.5},
                            segments=[{"type": "hold", "duration_s": 4.0}])
    m = load_mission(mission)
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs, args=["--wind", "0"]):
        runner = FlightRunner(m, FlyOptions(connect=f"udpin://127.0.0.1:{port}",
                                            log_dir=str(tmp_path), quiet=True,
                                            handle_sigint=False),
                              params=UamParams.paper())
        s = asyncio.run(runner.run())
    assert s["completed"] is True, s["failsafes"]
    assert runner.link.stream_results == {"ODOMETRY": "accepted",
                                          "LOCAL_POSITION_NED": "accepted",
                                          "ATTITUDE_QUATERNION": "accepted",
                                          "ATTITUDE": "accepted"}
    log = read_flight_log(runner.flight_log.paths["csv"])
    assert not [e for e in log.events if e.text.startswith("telemetry:")]
    # the truth: one row per complete sample, at the sim's 10 Hz (sim time ~ wall time)
    tt = log.truth["t_s"]
    span = float(tt[-1] - tt[0])
    assert span > 5.0
    assert abs((len(tt) - 1) / span - SIDE_CHANNEL_MAX_HZ) < 1.5
    # the arm joints the app flew on came from the array (finite, fresh, both joints)
    track = log["phase"] == int(Phase.TRACKING)
    arm = log["arm_rad"][track]
    assert arm.shape[0] > 100 and np.all(np.isfinite(arm))
