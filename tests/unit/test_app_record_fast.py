"""``fill_record_fast`` writes the row ``fill_record`` + ``fill_control_terms`` write, to the
last bit (NaN, signed zeros and infinities included), for a tick with a reference, a setpoint
and an attitude; it declines (writes nothing) for any other tick, and the recorder then takes
the Python fill."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from uam_offboard.app.tick_io import fill_control_terms, fill_record, fill_record_fast
from uam_offboard.control import Reference
from uam_offboard.control.layout import OUT_LAYOUT
from uam_offboard.flight.setpoint import Setpoint
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.records import FlightRecord

SPECIALS = (0.0, -0.0, math.nan, -math.inf, math.inf, 1e-300, -5e-324)


def _vec(rng, n, specials):
    x = rng.normal(size=n) * 10.0 ** rng.integers(-6, 4, size=n)
    if specials:
        k = rng.integers(0, n)
        x[k] = SPECIALS[rng.integers(0, len(SPECIALS))]
    return x


def _tick(rng, specials: bool):
    snap = TelemetrySnapshot()
    for a in (snap.pos_ned_m, snap.vel_ned_m_s, snap.q_ned, snap.omega_frd_rad_s,
              snap.arm_rad, snap.arm_rate_rad_s):
        a[:] = _vec(rng, a.size, specials)
    snap.attitude_seq = int(rng.integers(1, 1000))
    snap.age_posvel_s = float(rng.choice([rng.uniform(0, 0.05), math.inf]))
    ref = Reference(pos_m=_vec(rng, 3, specials), vel_m_s=_vec(rng, 3, specials),
                    acc_m_s2=_vec(rng, 3, specials), yaw_rad=float(_vec(rng, 1, specials)[0]),
                    arm_rad=_vec(rng, 2, specials))
    sp = Setpoint(valid=bool(rng.integers(0, 2)), thrust_norm=float(rng.uniform(0, 1)),
                  euler_ned_rad=_vec(rng, 3, specials), q_ned=_vec(rng, 4, specials))
    out = NS(setpoint=sp, ref=ref)
    tick = NS(lateness_s=float(rng.uniform(0, 1e-3)), period_s=float(rng.uniform(3e-3, 5e-3)))
    ctl_out = _vec(rng, OUT_LAYOUT.size, specials)
    kw = dict(t_s=float(rng.uniform(0, 100)), now_s=float(rng.uniform(1e3, 1e6)), snap=snap,
              tick=tick, out=out, home_ned_m=_vec(rng, 3, specials),
              overruns=int(rng.integers(0, 50)), euler_zup_rad=_vec(rng, 3, specials))
    return kw, ctl_out


@pytest.mark.parametrize("specials", [False, True])
@pytest.mark.parametrize("with_ctl", [True, False])
def test_the_compiled_fill_writes_the_python_fills_row_bit_for_bit(specials, with_ctl):
    rng = np.random.default_rng(7 + specials + 2 * with_ctl)
    for _ in range(300):
        kw, ctl_out = _tick(rng, specials)
        a, b = FlightRecord(), FlightRecord()
        a.values[:] = b.values[:] = rng.normal(size=a.values.size)     # the last tick's row
        with np.errstate(invalid="ignore", over="ignore"):    # inf - inf: NaN, no warning
            fill_record(a, **kw)
        if with_ctl:
            fill_control_terms(a, NS(controller=NS(out=ctl_out)))
        assert fill_record_fast(b, **kw, ctl_out=ctl_out if with_ctl else None)
        assert a.values.tobytes() == b.values.tobytes()


def test_it_declines_a_tick_it_does_not_cover_and_writes_nothing():
    rng = np.random.default_rng(3)
    kw, ctl_out = _tick(rng, False)
    cases = [dict(kw, out=NS(setpoint=None, ref=kw["out"].ref)),
             dict(kw, out=NS(setpoint=kw["out"].setpoint, ref=None)),
             dict(kw, euler_zup_rad=None)]
    snap = TelemetrySnapshot()
    snap.attitude_seq = 0
    cases.append(dict(kw, snap=snap))
    for case in cases:
        r = FlightRecord()
        before = r.values.tobytes()
        assert fill_record_fast(r, **case, ctl_out=ctl_out) is False
        assert r.values.tobytes() == before


def test_arguments_numba_refuses_are_declined_not_raised():
    rng = np.random.default_rng(5)
    kw, ctl_out = _tick(rng, False)
    kw["snap"].pos_ned_m = [0.1, 0.2, 0.3]       # a list, not an array (a test's snapshot)
    r = FlightRecord()
    before = r.values.tobytes()
    assert fill_record_fast(r, **kw, ctl_out=ctl_out) is False
    assert r.values.tobytes() == before
