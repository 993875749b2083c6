"""Integration tests start the simulator (and the app) as child processes. On a fresh
install numba compiles their kernels on first use (~15 s); doing it once here, in the test
process, writes numba's on-disk cache so every child loads it in milliseconds and no test's
READY or health timeout pays for compilation."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _warm_numba_cache():
    from uam_offboard.control import Reference, UamController, VehicleState, default_config
    from uam_offboard.model.params import UamParams
    from uam_offboard.sim.server import SimConfig, warm_kernels
    from uam_offboard.sim.vehicle import PropulsionParams

    params = UamParams.paper()
    warm_kernels(SimConfig(), params, PropulsionParams())
    ctl = UamController(default_config("cngftsm", "underactuated"), params, attitude_loop=False)
    ctl.step(0.0, VehicleState(), Reference(), 0.01)
