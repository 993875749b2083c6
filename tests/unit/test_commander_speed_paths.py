"""Issue 13 item 5, the simulator side of an offline tick (branch ``commander``): each
faster path of the commander, the setpoint rules, the battery and the offline loop gives
the same numbers as the path it replaced, to the last bit.

Every pin is a computed comparison: the replaced path is still callable (the vehicle's
checked ``command_attitude``, the MAVLink message path, the parameter store's lookups) or
rebuilt here from the code it replaced, and both are run on the same inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.model.params import UamParams
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import SimVehicle


def _same(a, b) -> bool:
    """Equal to the last bit, NaN where NaN, signs of zero included."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return (a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b))
            and np.array_equal(np.signbit(a), np.signbit(b))
            and np.array_equal(np.nan_to_num(a), np.nan_to_num(b)))


def _vehicle() -> SimVehicle:
    v = SimVehicle(UamParams.paper(), PropulsionParams(), seed=2)
    v.reset((0.0, 0.0, -1.0), yaw_rad=0.3)
    return v


def _quats(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    unit = rng.standard_normal((n, 4))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    qs = list(unit * rng.uniform(0.51, 3.0, (n, 1)))       # norms 0.51 .. 3
    qs += list(unit * (1.0 + rng.standard_normal((n, 1)) * 1e-9))   # nearly unit
    qs += [np.array(v, dtype=float) for v in ([1.0, 0.0, 0.0, 0.0], [-0.0, 1.0, -0.0, 0.0],
                                                [0.0, 0.0, 0.0, -1.0], [0.5, 0.5, 0.5, 0.5])]
    return qs


# ----------------------------------------------------------------------- the vehicle entry
def test_the_unchecked_attitude_command_writes_what_the_checked_one_writes():
    """SimVehicle.command_attitude_unchecked (the commander's checks guard it) against
    command_attitude: the same setpoint array and mode, for unit and non-unit quaternions,
    signed zeros and thrusts outside 0..1 (clipped both ways)."""
    a, b = _vehicle(), _vehicle()
    thrusts = [0.5, -0.0, 0.0, -0.3, 1.0, 1.7, 1e-300, 0.999999999]
    for i, q in enumerate(_quats(3000)):
        u = thrusts[i % len(thrusts)]
        a.command_rates(np.array([0.1, -0.2, 0.3]), 0.4)    # leaves rates in the array
        b.command_rates(np.array([0.1, -0.2, 0.3]), 0.4)
        a.command_attitude(q.copy(), u)
        b.command_attitude_unchecked(*q.tolist(), u)
        assert _same(a._sp, b._sp), (q, u)
        assert a._mode == b._mode
    assert a.invalid_commands == b.invalid_commands == 0
