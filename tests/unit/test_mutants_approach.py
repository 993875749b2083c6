"""Closed-form expectations for the approach shaping of control/kernels.py (issue 15 item 6:
the survivors of ``tools/mutation.py --function approach_term --function approach_edge
--function law_slope --function channel_law_held``; docs/mutation.md lists each one).

The shaping's own defining equations (kernels.channel_law_held's docstring, docs/control.md):
with a = approach_accel > 0 and the law's linear slope m (alpha for NGFTSM/CNGFTSM, c for SM,
kp for SMPID), beyond the edge e1 = a / m^2 the slope term becomes
sigma(e) = sgn(e) min(sqrt(sigma1^2 + 2 a (|e| - e1)), vmax), sigma1 = the unshaped term at
e1, so that on s = edot + sigma = 0 the error closes braking at exactly a; held (clamped)
errors make sigma constant. Each law is then the paper's reaching law on that surface:
NGFTSM Eq. (17)-(18), SM s = edot + c e, SMPID s = edot + kp e + ki int e.

Every loop, channel and law gets its own gains here, so a kernel that reads the wrong slot,
the wrong loop or the wrong law's gain gives a different number. The expectations are
written from the equations above, never from numbers the code produced. Runs in well under
a second under NUMBA_DISABLE_JIT=1 (how the mutation tool runs) and with the JIT.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uam_offboard.control import default_config
from uam_offboard.control import kernels as K
from uam_offboard.control.config import SmGains, SmpidGains, SurfaceGains
from uam_offboard.control.layout import KIND, pack_gains

LAWS = ("cngftsm", "ngftsm", "sm", "smpid")
LOOPS = (("position", K.GLOBAL.pos), ("attitude", K.GLOBAL.att))
A = {"position": 5.5, "attitude": 7.25}     # approach_accel per loop (both shaped here)


def _cfg(name, *, a=None, vmax=(0.0, 0.0), bl=(0.0, 0.0)):
    """A config whose every gain differs per loop, channel and law (and from the others)."""
    a = A if a is None else a
    pos = SurfaceGains(alpha=(3.0, 4.0, 5.0), beta=(50.0, 80.0, 120.0), lam=(6.0, 7.0, 8.5),
                       eta=(0.3, 0.45, 0.6), k=1, mu=5, nu=3, boundary_layer=bl[0],
                       approach_accel=a["position"], approach_speed=vmax[0])
    att = SurfaceGains(alpha=(11.0, 13.0, 17.0), beta=(30.0, 60.0, 90.0), lam=(9.0, 10.5, 12.0),
                       eta=(0.2, 0.35, 0.55), k=3, mu=7, nu=5, boundary_layer=bl[1],
                       approach_accel=a["attitude"], approach_speed=vmax[1])
    return dataclasses.replace(
        default_config(name, "underactuated"), position=pos, attitude=att,
        sm_position=SmGains(c=(2.0, 2.5, 3.5), k=(4.0, 4.5, 5.5), eps=(0.15, 0.25, 0.35),
                            boundary_layer=1.5 * bl[0]),
        sm_attitude=SmGains(c=(19.0, 23.0, 29.0), k=(14.0, 15.0, 16.0), eps=(0.05, 0.07, 0.09),
                            boundary_layer=1.5 * bl[1]),
        smpid_position=SmpidGains(kp=(1.5, 2.25, 2.75), ki=(0.6, 0.7, 0.8), k=(3.0, 3.5, 3.75),
                                  eps=(0.12, 0.22, 0.32), boundary_layer=2.0 * bl[0]),
        smpid_attitude=SmpidGains(kp=(31.0, 37.0, 41.0), ki=(40.0, 45.0, 55.0),
                                  k=(21.0, 22.0, 24.0), eps=(0.04, 0.06, 0.08),
                                  boundary_layer=2.0 * bl[1]))


def _gains(cfg, loop):
    """(surface gains, the law's own gains) of one loop."""
    return getattr(cfg, loop), {"sm": getattr(cfg, "sm_" + loop),
                                "smpid": getattr(cfg, "smpid_" + loop)}.get(cfg.name)


def _slope(cfg, loop, i):
    sf, own = _gains(cfg, loop)
    return {"sm": lambda: own.c[i], "smpid": lambda: own.kp[i]}.get(cfg.name, lambda: sf.alpha[i])()


def _sat(s, bl):
    if bl > 0.0:
        return max(-1.0, min(1.0, s / bl))
    return float(np.sign(s))


def _law(cfg, loop, i, e, ed, integ, held=False):
    """(s, u) from the defining equations (module docstring), written independently."""
    sf, own = _gains(cfg, loop)
    a, vmax = sf.approach_accel, sf.approach_speed
    m = _slope(cfg, loop, i)
    e1 = a / m ** 2 if a > 0.0 else 0.0
    munu = sf.mu / sf.nu
    if cfg.name in ("sm", "smpid"):
        term, dterm = m * e, m * ed                    # the unshaped slope term c e / kp e
        sig1 = m * e1
    else:
        term = sf.alpha[i] * e ** sf.k + math.copysign(abs(e) ** munu, e) / sf.beta[i]
        dterm = (sf.alpha[i] * sf.k * e ** (sf.k - 1) + munu * abs(e) ** (munu - 1) / sf.beta[i]) * ed
        sig1 = sf.alpha[i] * e1 ** sf.k + e1 ** munu / sf.beta[i]
    if a > 0.0 and abs(e) > e1:
        v = math.sqrt(sig1 ** 2 + 2.0 * a * (abs(e) - e1))
        dv = 0.0 if held else a / v * ed
        if vmax > 0.0 and v > vmax:
            v, dv = vmax, 0.0
        term, dterm = math.copysign(v, e), dv
    if cfg.name == "sm":
        s = ed + term
        return s, dterm + own.k[i] * s + own.eps[i] * _sat(s, own.boundary_layer)
    if cfg.name == "smpid":
        s = ed + term + own.ki[i] * integ
        return s, dterm + own.ki[i] * e + own.k[i] * s + own.eps[i] * _sat(s, own.boundary_layer)
    s = ed + term
    return s, dterm + sf.lam[i] * s + sf.eta[i] * _sat(s, sf.boundary_layer)


def _kernel(cfg, g, base, i, e, ed, integ, held=False):
    return K.channel_law_held(getattr(KIND, cfg.name.upper()), g, base, i, e, ed, integ, held)


# ------------------------------------------------------------------ law_slope / approach_edge
@pytest.mark.parametrize("name", LAWS)
def test_each_law_shapes_with_its_own_slope_and_edge_a_over_slope_squared(name):
    """law_slope is alpha (NGFTSM/CNGFTSM), c (SM) or kp (SMPID) of that loop and channel;
    the edge is e1 = a / slope^2, where sqrt(sigma1^2 + 2 a (|e| - e1)) meets the line."""
    cfg = _cfg(name)
    g = pack_gains(cfg)
    kind = getattr(KIND, name.upper())
    for loop, base in LOOPS:
        for i in range(3):
            m = _slope(cfg, loop, i)
            assert K.law_slope(kind, g, base, i) == m
            assert K.approach_edge(kind, g, base, i) == pytest.approx(A[loop] / m ** 2, rel=1e-14)


@pytest.mark.parametrize("a", [0.0, 0.4, 1.0])
def test_the_edge_is_zero_exactly_when_the_shaping_is_off(a):
    """approach_accel = 0 (the paper's law) gives e1 = 0; any a > 0, also below 1, gives
    a / slope^2 > 0 (the config admits a >= 0 only)."""
    for name in LAWS:
        cfg = _cfg(name, a={"position": a, "attitude": a})
        g = pack_gains(cfg)
        for loop, base in LOOPS:
            for i in range(3):
                e1 = K.approach_edge(getattr(KIND, name.upper()), g, base, i)
                m = _slope(cfg, loop, i)
                if a > 0.0:
                    assert e1 == pytest.approx(a / m ** 2, rel=1e-14) and e1 > 0.0
                else:
                    assert e1 == 0.0


def test_shaping_off_reads_no_slope_and_a_negative_speed_is_no_cap():
    """a <= 0 is off and vmax <= 0 is no cap, as the kernels state (`if a <= 0.0`,
    `if vmax > 0.0`). The mission/mapping loader rejects a < 0, vmax < 0 and slopes <= 0, but
    the dataclasses do not range-check, so a Python caller (dataclasses.replace, as the
    campaigns do) can hand them to the kernels: off must then not divide by the slope."""
    for name in LAWS:
        kind = getattr(KIND, name.upper())
        for a in (0.0, -0.5, -3.0):
            for slope in (0.0, 2.0):
                cfg = _cfg(name, a={"position": a, "attitude": a})
                cfg = dataclasses.replace(
                    cfg, position=dataclasses.replace(cfg.position, alpha=(slope,) * 3),
                    sm_position=dataclasses.replace(cfg.sm_position, c=(slope,) * 3),
                    smpid_position=dataclasses.replace(cfg.smpid_position, kp=(slope,) * 3))
                g = pack_gains(cfg)
                for i in range(3):
                    assert K.approach_edge(kind, g, K.GLOBAL.pos, i) == 0.0
    for vmax in (-0.1, -5.0):
        for x in (0.7, -0.7):
            v = math.sqrt(0.25 ** 2 + 2 * 5.0 * (0.7 - 0.05))
            sig, dsig = K.approach_term(0.25, 0.05, 5.0, vmax, x, -0.8)
            assert sig == pytest.approx(math.copysign(v, x), rel=1e-14)
            assert dsig == pytest.approx(5.0 / v * -0.8, rel=1e-14)


# ------------------------------------------------------------------ approach_term
def test_the_square_root_branch_joins_the_line_with_equal_value_and_slope():
    """At e1 = a / m^2, sigma1 = m e1: sqrt(sigma1^2) = m e1 and d sigma / de = a / sigma1 = m."""
    for m, a in ((3.0, 5.5), (0.75, 2.0), (12.0, 0.5)):
        e1 = a / m ** 2
        for sgn in (1.0, -1.0):
            v, dv = K.approach_term(m * e1, e1, a, 0.0, sgn * e1, 1.0)
            assert v == pytest.approx(sgn * m * e1, rel=1e-14)
            assert dv == pytest.approx(m, rel=1e-14)          # d sigma/dt = sigma'(e) edot, edot = 1


@pytest.mark.parametrize("e", [0.3, 0.61, 0.95, 2.5])
def test_on_the_surface_the_error_brakes_at_exactly_a_and_sigma_is_odd(e):
    """On s = edot + sigma = 0, d|sigma|/dt = -a; sigma(-e) = -sigma(e), also for |e| < 1."""
    sig1, e1, a = 0.5, 0.08, 4.0
    v, _ = K.approach_term(sig1, e1, a, 0.0, e, 0.0)
    assert v == pytest.approx(math.sqrt(sig1 ** 2 + 2 * a * (e - e1)), rel=1e-14)
    for x in (e, -e):
        sig, dsig = K.approach_term(sig1, e1, a, 0.0, x, -math.copysign(v, x))
        assert sig == pytest.approx(math.copysign(v, x), rel=1e-14)
        assert dsig == pytest.approx(-math.copysign(a, x), rel=1e-14)   # |sigma| falls at a


@pytest.mark.parametrize("vmax", [0.5, 1.7, 6.0])
def test_the_speed_bound_caps_sigma_only_above_vmax(vmax):
    """|sigma| <= vmax (> 0) with d sigma/dt = 0 on the cap; below it the braking branch is
    untouched; vmax = 0 means no cap."""
    sig1, e1, a = 0.25, 0.05, 5.0
    for e in (0.06, 0.2, 0.5, 1.3, 4.0, 40.0):
        v = math.sqrt(sig1 ** 2 + 2 * a * (e - e1))
        for x in (e, -e):
            sig, dsig = K.approach_term(sig1, e1, a, vmax, x, -0.8)
            if v > vmax:
                assert (sig, dsig) == (math.copysign(vmax, x), 0.0)
            else:
                assert sig == pytest.approx(math.copysign(v, x), rel=1e-14)
                assert dsig == pytest.approx(a / v * -0.8, rel=1e-14)
            free = K.approach_term(sig1, e1, a, 0.0, x, -0.8)
            assert free[0] == pytest.approx(math.copysign(v, x), rel=1e-14)


def test_at_each_corner_the_law_is_the_branch_the_approach_enters():
    """On the approach |e| shrinks, so at |sigma| = vmax exactly the error leaves the cap and
    starts braking (d sigma/dt = a/v edot, not 0), and at |e| = e1 exactly it enters the
    paper's law: the shaping acts strictly beyond e1 and the cap strictly above vmax."""
    # sqrt(2^2 + 2*4*(0.875 - 0.25)) = 3 exactly
    for x in (0.875, -0.875):
        sig, dsig = K.approach_term(2.0, 0.25, 4.0, 3.0, x, -1.5)
        assert sig == math.copysign(3.0, x) and dsig == pytest.approx(4.0 / 3.0 * -1.5, rel=1e-14)
    for name in LAWS:
        cfg = _cfg(name)
        off = _cfg(name, a={"position": 0.0, "attitude": 0.0})
        g, g_off = pack_gains(cfg), pack_gains(off)
        kind = getattr(KIND, name.upper())
        for _, base in LOOPS:
            for i in range(3):
                e1 = K.approach_edge(kind, g, base, i)
                for x in (e1, -e1):
                    assert _kernel(cfg, g, base, i, x, 0.7, 0.01) == _kernel(off, g_off, base, i, x, 0.7, 0.01)


# ------------------------------------------------------------------ channel_law_held
@pytest.mark.parametrize("name", LAWS)
@pytest.mark.parametrize("bl", [(0.0, 0.0), (0.4, 0.9)])
def test_every_law_loop_and_channel_is_its_closed_form_inside_and_beyond_the_edge(name, bl):
    """s and u of each law on the shaped surface, from the equations, with the boundary layer
    of that law and loop (sat(s / phi) within |s| < phi) or the paper's sgn(s)."""
    for vmax in ((0.0, 0.0), (1.1, 2.6)):
        cfg = _cfg(name, vmax=vmax, bl=bl)
        g = pack_gains(cfg)
        for loop, base in LOOPS:
            for i in range(3):
                e1 = A[loop] / _slope(cfg, loop, i) ** 2
                for e in (0.4 * e1, 0.97 * e1, 1.3 * e1, 3.0 * e1, 0.3, 0.8, 2.0, 9.0):
                    for x, ed, integ in ((e, -0.35, 0.02), (-e, 0.5, -0.04), (e, -e * 0.9, 0.0)):
                        want = _law(cfg, loop, i, x, ed, integ)
                        got = _kernel(cfg, g, base, i, x, ed, integ)
                        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12,
                                                   err_msg=f"{loop}[{i}] e={x} edot={ed}")


@pytest.mark.parametrize("name", LAWS)
def test_the_law_is_odd_in_the_error(name):
    """(e, edot, int e) -> -(e, edot, int e) flips (s, u): sgn, sat and sqrt branch are odd."""
    cfg = _cfg(name, vmax=(1.4, 3.0), bl=(0.3, 0.6))
    g = pack_gains(cfg)
    for _, base in LOOPS:
        for i in range(3):
            for e in (0.05, 0.35, 0.7, 0.99, 3.0):
                for ed, integ in ((0.2, 0.01), (-1.3, -0.05)):
                    s, u = _kernel(cfg, g, base, i, e, ed, integ)
                    sm, um = _kernel(cfg, g, base, i, -e, -ed, -integ)
                    assert sm == pytest.approx(-s, rel=1e-13, abs=1e-13)
                    assert um == pytest.approx(-u, rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("name", LAWS)
def test_a_held_error_beyond_the_edge_leaves_only_the_reaching_law(name):
    """Held at the clamp, e is constant: the shaped term's derivative is 0, so u is the
    reaching law of s alone (plus ki e, the integral's own term, for SMPID); s is unchanged."""
    cfg = _cfg(name, bl=(0.5, 0.5))
    g = pack_gains(cfg)
    for loop, base in LOOPS:
        for i in range(3):
            e1 = A[loop] / _slope(cfg, loop, i) ** 2
            for x in (1.5 * e1, -4.0 * e1, 1.05 * e1, -2.5 * e1):
                s_h, u_h = _kernel(cfg, g, base, i, x, -0.6, 0.03, True)
                s_f, u_f = _kernel(cfg, g, base, i, x, -0.6, 0.03, False)
                assert s_h == s_f
                sf, own = _gains(cfg, loop)
                if name == "sm":
                    reach = own.k[i] * s_h + own.eps[i] * _sat(s_h, own.boundary_layer)
                elif name == "smpid":
                    reach = own.ki[i] * x + own.k[i] * s_h + own.eps[i] * _sat(s_h, own.boundary_layer)
                else:
                    reach = sf.lam[i] * s_h + sf.eta[i] * _sat(s_h, sf.boundary_layer)
                assert u_h == pytest.approx(reach, rel=1e-13, abs=1e-13)
                np.testing.assert_allclose((s_h, u_h), _law(cfg, loop, i, x, -0.6, 0.03, True), rtol=1e-12)
