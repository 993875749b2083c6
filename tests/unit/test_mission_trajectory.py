"""Reference primitives: closed forms, derivatives by finite differences, scalar == vector."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.mission.trajectory import (
    MIN_JERK_PEAK_ACC,
    MIN_JERK_PEAK_JERK,
    MIN_JERK_PEAK_SPEED,
    HoldPiece,
    LinePiece,
    MinJerk,
    PaperSwing,
    PiecewisePath,
    SmoothTrapezoid,
    SpiralPiece,
)

H = 1e-5  # [s] finite-difference step


def _fd_check(fn, taus, tol_v=1e-6, tol_a=1e-5):
    """vel and acc returned by fn are the derivatives of pos (central differences)."""
    for tau in taus:
        p_m, v_m, _ = fn(tau - H)
        p_p, v_p, _ = fn(tau + H)
        _, v, a = fn(tau)
        np.testing.assert_allclose((np.asarray(p_p) - p_m) / (2 * H), v, atol=tol_v,
                                   err_msg=f"velocity at tau={tau}")
        np.testing.assert_allclose((np.asarray(v_p) - v_m) / (2 * H), a, atol=tol_a,
                                   err_msg=f"acceleration at tau={tau}")


def _profile_fn(prof):
    return lambda t: prof.at(t)


# --------------------------------------------------------------------------- profiles
def test_min_jerk_closed_form_peaks_and_rest_at_both_ends():
    T = 2.0
    mj = MinJerk(T)
    assert mj.at(0.0) == (0.0, 0.0, 0.0)
    assert mj.at(T) == (1.0, 0.0, 0.0)
    assert mj.at(-1.0) == (0.0, 0.0, 0.0) and mj.at(T + 1.0) == (1.0, 0.0, 0.0)
    s, sd, sdd = mj.at(T / 2)
    assert s == pytest.approx(0.5) and sd == pytest.approx(MIN_JERK_PEAK_SPEED / T)
    assert sdd == pytest.approx(0.0, abs=1e-12)
    t_acc = T * (0.5 - math.sqrt(3) / 6)  # where the quintic's acceleration peaks
    assert mj.at(t_acc)[2] == pytest.approx(MIN_JERK_PEAK_ACC / T**2)
    # jerk at the start: 60 / T^3 (by differences of the acceleration)
    assert mj.at(1e-6)[2] / 1e-6 == pytest.approx(MIN_JERK_PEAK_JERK / T**3, rel=1e-4)
    _fd_check(_profile_fn(mj), np.linspace(0.01, T - 0.01, 17))


def test_smooth_trapezoid_cruise_ramps_and_continuity():
    prof = SmoothTrapezoid(ramp_s=1.0, cruise_s=2.0)
    assert prof.duration_s == 4.0
    V = prof.rate
    assert V == pytest.approx(1.0 / 3.0)        # fraction 1 = V (ramp + cruise)
    assert prof.at(2.0)[1] == pytest.approx(V) and prof.at(2.0)[2] == 0.0
    assert prof.at(0.5)[2] == pytest.approx(1.5 * V / 1.0)  # peak ramp acceleration 1.5 V/Ta
    assert prof.at(4.0) == (1.0, 0.0, 0.0)
    # the joins (ramp/cruise) are continuous in s, sd and sdd
    for tj in (1.0, 3.0):
        lo, hi = prof.at(tj - 1e-9), prof.at(tj + 1e-9)
        np.testing.assert_allclose(lo, hi, atol=1e-7)
    _fd_check(_profile_fn(prof), [0.2, 0.7, 1.0, 1.5, 2.9, 3.0, 3.4, 3.95])


def test_smooth_trapezoid_for_leg_long_and_short():
    long_ = SmoothTrapezoid.for_leg(1.0, 0.5, 0.5)      # Ta = 1.5 V/a = 1.5 s
    assert long_.ramp_s == pytest.approx(1.5)
    assert long_.cruise_s == pytest.approx((1.0 - 0.5 * 1.5) / 0.5)
    short = SmoothTrapezoid.for_leg(0.2, 0.5, 0.5)      # cannot reach 0.5 m/s
    v = math.sqrt(0.2 * 0.5 / 1.5)
    assert short.cruise_s == 0.0
    assert short.ramp_s == pytest.approx(1.5 * v / 0.5)
    # peak speed v (in m/s: fraction rate * length) and peak acceleration still 0.5
    assert short.rate * 0.2 == pytest.approx(v)
    assert short.at(short.ramp_s / 2)[2] * 0.2 == pytest.approx(0.5)


def test_profiles_scalar_equals_vector():
    rng = np.random.default_rng(3)
    for prof in (MinJerk(1.7), SmoothTrapezoid(0.8, 1.3), SmoothTrapezoid(0.0, 2.0)):
        ts = np.concatenate((rng.uniform(-0.5, prof.duration_s + 0.5, 200),
                             [0.0, prof.duration_s]))
        vec = prof.many(ts)
        for k, t in enumerate(ts):
            np.testing.assert_allclose([x[k] for x in vec], prof.at(float(t)), atol=1e-12)


# --------------------------------------------------------------------------- pieces
def test_spiral_piece_matches_the_paper_formula():
    """Section 5.3: x = 0.5 sin t, y = 0.5 cos t, z = 0.5 t (no ramp, centre at the origin)."""
    sp = SpiralPiece((0, 0, 0), 0.5, 1.0, 0.5, 0.0, 30.0, ramp_s=0.0)
    for t in np.linspace(0.0, 30.0, 61):
        p, v, a = sp.at(t)
        np.testing.assert_allclose(p, [0.5 * math.sin(t), 0.5 * math.cos(t), 0.5 * t], atol=1e-12)
        np.testing.assert_allclose(v, [0.5 * math.cos(t), -0.5 * math.sin(t), 0.5], atol=1e-12)
        np.testing.assert_allclose(a, [-0.5 * math.sin(t), -0.5 * math.cos(t), 0.0], atol=1e-12)


def test_spiral_piece_with_ramps_starts_and_ends_at_rest_and_is_the_same_curve():
    sp = SpiralPiece((1.0, 2.0, 3.0), 0.5, 1.0, 0.5, 0.3, 10.0, ramp_s=2.0)
    for tau in (0.0, 10.0):
        _, v, a = sp.at(tau)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    # between the ramps the clock runs at rate 1, lagging by ramp_s / 2
    for tau in (2.0, 5.0, 8.0):
        w = tau - 1.0
        p, v, _ = sp.at(tau)
        np.testing.assert_allclose(p, [1 + 0.5 * math.sin(w + 0.3), 2 + 0.5 * math.cos(w + 0.3),
                                       3 + 0.5 * w], atol=1e-12)
        assert np.linalg.norm(v) == pytest.approx(math.hypot(0.5, 0.5))
    _fd_check(sp.at, [0.1, 1.0, 1.99, 2.0, 2.01, 5.0, 8.5, 9.9])


def test_line_piece_any_dimension_and_hold():
    line = LinePiece([0.0, 0.0], [1.0, -2.0], MinJerk(3.0))
    p, v, a = line.at(1.5)
    np.testing.assert_allclose(p, [0.5, -1.0])
    np.testing.assert_allclose(v, np.array([1.0, -2.0]) * MIN_JERK_PEAK_SPEED / 3.0)
    _fd_check(line.at, [0.3, 1.1, 2.9])
    hold = HoldPiece([1.0, 2.0, 3.0], 4.0)
    p, v, a = hold.at(2.0)
    p[0] = 99.0  # the caller owns what it gets
    np.testing.assert_allclose(hold.at(2.0)[0], [1.0, 2.0, 3.0])
    assert not np.any(v) and not np.any(a)


def test_pieces_scalar_equals_vector():
    rng = np.random.default_rng(7)
    pieces = [LinePiece([0, 0, 0], [1, 2, 3], SmoothTrapezoid.for_leg(3.74, 0.5, 0.4)),
              SpiralPiece((0, 0, 0), 0.7, -1.3, 0.2, 1.0, 9.0, ramp_s=1.5),
              HoldPiece([1, 1, 1], 2.0)]
    for piece in pieces:
        ts = rng.uniform(0.0, piece.duration_s, 100)
        P, V, A = piece.many(ts)
        for k, t in enumerate(ts):
            p, v, a = piece.at(float(t))
            np.testing.assert_allclose(p, P[k], atol=1e-12)
            np.testing.assert_allclose(v, V[k], atol=1e-12)
            np.testing.assert_allclose(a, A[k], atol=1e-12)


# --------------------------------------------------------------------------- paths
def test_path_boundary_instant_belongs_to_the_earlier_piece_and_rest_outside():
    path = PiecewisePath([HoldPiece([0, 0, 0], 5.0), HoldPiece([0, 0, 5], 5.0)])
    assert path.at(5.0)[0][2] == 0.0               # "(0, 0, 0) for t <= 5" (Eq. 41)
    assert path.at(5.0 + 1e-9)[0][2] == 5.0
    assert path.index_at(5.0) == 0 and path.index_at(5.0 + 1e-9) == 1
    assert path.at(-3.0)[0][2] == 0.0 and path.at(99.0)[0][2] == 5.0
    P, _, _ = path.many(np.array([-1.0, 0.0, 5.0, 5.000001, 10.0, 11.0]))
    np.testing.assert_allclose(P[:, 2], [0, 0, 0, 5, 5, 5])


def test_path_outside_its_time_is_at_rest_even_if_a_piece_moves_at_its_ends():
    path = PiecewisePath([SpiralPiece((0, 0, 0), 0.5, 1.0, 0.5, 0.0, 4.0)])
    p, v, a = path.at(-0.1)
    np.testing.assert_allclose(p, [0.0, 0.5, 0.0])
    assert not np.any(v) and not np.any(a)
    p, v, a = path.at(4.1)
    np.testing.assert_allclose(p, [0.5 * math.sin(4.0), 0.5 * math.cos(4.0), 2.0])
    assert not np.any(v) and not np.any(a)
    assert np.any(path.at(0.0)[1])                  # at t = 0 the paper's spiral moves


# --------------------------------------------------------------------------- arm
def test_paper_swing_formula_clip_and_rest_outside():
    sw = PaperSwing((1.0, 1.0), 0.5, (math.pi / 3, math.pi / 6), 30.0)
    for t in np.linspace(0.0, 30.0, 301):
        q, qd, qdd = sw.at(float(t))
        # phi1 = sin(0.5 t): |sin| <= 1 < pi/3, never clipped
        assert q[0] == pytest.approx(math.sin(0.5 * t))
        assert qd[0] == pytest.approx(0.5 * math.cos(0.5 * t))
        assert qdd[0] == pytest.approx(-0.25 * math.sin(0.5 * t))
        c = math.cos(0.5 * t)
        if abs(c) < math.pi / 6:
            assert q[1] == pytest.approx(c) and qd[1] == pytest.approx(-0.5 * math.sin(0.5 * t))
        else:
            assert q[1] == pytest.approx(math.copysign(math.pi / 6, c)) and qd[1] == 0.0
    q, qd, qdd = sw.at(-1.0)
    np.testing.assert_allclose(q, [0.0, math.pi / 6])
    assert not np.any(qd) and not np.any(qdd)
    Q, QD, _ = sw.many(np.linspace(-1, 31, 97))
    for k, t in enumerate(np.linspace(-1, 31, 97)):
        np.testing.assert_allclose(sw.at(float(t))[0], Q[k], atol=1e-12)
        np.testing.assert_allclose(sw.at(float(t))[1], QD[k], atol=1e-12)
