"""Reference trajectories r(t): smooth pieces precomputed at load time, evaluated cheaply.

Pure: numbers in, numbers out; no clock. A :class:`PiecewisePath` is a list of pieces laid
end to end in time. Each piece has a scalar evaluator ``at(tau)`` (the hot path of the
control loop: plain float math, three small arrays out) and a vectorised ``many(tau)`` (for
the plan, validation and tests). Both return ``(pos, vel, acc)``; tests pin that they agree
and that vel/acc are the derivatives of pos.

Motion along a straight leg is ``p0 + d * sigma(tau)`` with a *fraction profile* sigma going
0 -> 1: :class:`MinJerk` (the quintic rest-to-rest profile) or :class:`SmoothTrapezoid`
(cruise at constant speed between two smooth ramps whose acceleration is a parabola,
continuous and zero at both ends, so velocity and acceleration are continuous where legs
join and the jerk is bounded).

Time convention at piece boundaries: an instant ``t`` equal to a boundary belongs to the
earlier piece, i.e. pieces cover half-open intervals ``(t_i, t_i+1]`` like the paper's
Eq. (41) ("(0, 0, 5) for 5 < t <= 10").
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from uam_offboard import _numba_cache

__all__ = [
    "MinJerk",
    "SmoothTrapezoid",
    "HoldPiece",
    "LinePiece",
    "SpiralPiece",
    "PiecewisePath",
    "PaperSwing",
    "MIN_JERK_PEAK_SPEED",
    "MIN_JERK_PEAK_ACC",
    "MIN_JERK_PEAK_JERK",
    "path_table",
    "path_at_into",
]

# Closed-form peaks of the quintic 10u^3 - 15u^4 + 6u^5 over a distance D in a time T:
# speed 1.875 D/T (at u = 1/2), acceleration 10/sqrt(3) D/T^2 (at u = 1/2 -+ sqrt(3)/6),
# jerk 60 D/T^3 (at u = 0 and 1).
MIN_JERK_PEAK_SPEED = 1.875
MIN_JERK_PEAK_ACC = 10.0 / math.sqrt(3.0)
MIN_JERK_PEAK_JERK = 60.0

# SmoothTrapezoid ramps: the speed rises as 3u^2 - 2u^3 over the ramp time Ta, so the peak
# acceleration is 1.5 V/Ta (at mid-ramp) and the distance covered by a ramp is V Ta / 2.
RAMP_PEAK_ACC = 1.5


# --------------------------------------------------------------------------- profiles
class MinJerk:
    """Fraction profile sigma: 0 -> 1 in ``duration_s``, starting and ending at rest with zero
    acceleration (the minimum-jerk quintic)."""

    __slots__ = ("duration_s", "_inv_t", "_inv_t2")

    def __init__(self, duration_s: float):
        if not duration_s > 0.0:
            raise ValueError(f"MinJerk needs a duration > 0 s, got {duration_s!r}")
        self.duration_s = float(duration_s)
        self._inv_t = 1.0 / self.duration_s
        self._inv_t2 = self._inv_t * self._inv_t

    def at(self, t: float) -> tuple[float, float, float]:
        u = t * self._inv_t
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        if u >= 1.0:
            return 1.0, 0.0, 0.0
        u2 = u * u
        s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
        sd = u2 * (30.0 + u * (-60.0 + 30.0 * u)) * self._inv_t
        sdd = u * (60.0 + u * (-180.0 + 120.0 * u)) * self._inv_t2
        return s, sd, sdd

    def many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = np.clip(np.asarray(t, dtype=float) * self._inv_t, 0.0, 1.0)
        u2 = u * u
        s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
        sd = u2 * (30.0 + u * (-60.0 + 30.0 * u)) * self._inv_t
        sdd = u * (60.0 + u * (-180.0 + 120.0 * u)) * self._inv_t2
        return s, sd, sdd


class SmoothTrapezoid:
    """Fraction profile sigma: 0 -> 1 with a smooth ramp up (``ramp_s``), a cruise at constant
    rate (``cruise_s``) and a mirrored ramp down; duration 2 ramp_s + cruise_s.

    During a ramp the rate is ``V (3u^2 - 2u^3)`` (u = time into the ramp / ramp_s), so the
    acceleration ``6V u (1 - u) / ramp_s`` is continuous and zero at both ends of the ramp,
    and the jerk is bounded by ``6V / ramp_s^2``. ``ramp_s = 0`` is a constant rate (moving
    already at t = 0 and still at t = duration_s); outside [0, duration_s] it is at rest.
    """

    __slots__ = ("ramp_s", "cruise_s", "duration_s", "rate", "_inv_ta", "_t_down")

    def __init__(self, ramp_s: float, cruise_s: float):
        if ramp_s < 0.0 or cruise_s < 0.0 or not ramp_s + cruise_s > 0.0:
            raise ValueError(f"SmoothTrapezoid needs ramp_s, cruise_s >= 0 and not both 0, "
                             f"got {ramp_s!r}, {cruise_s!r}")
        self.ramp_s = float(ramp_s)
        self.cruise_s = float(cruise_s)
        self.duration_s = 2.0 * self.ramp_s + self.cruise_s
        self.rate = 1.0 / (self.ramp_s + self.cruise_s)  # fraction per second while cruising
        self._inv_ta = 1.0 / self.ramp_s if self.ramp_s > 0.0 else 0.0
        self._t_down = self.ramp_s + self.cruise_s

    def at(self, t: float) -> tuple[float, float, float]:
        V, Ta = self.rate, self.ramp_s
        if t < 0.0:
            return 0.0, 0.0, 0.0
        if t > self.duration_s:
            return 1.0, 0.0, 0.0
        if t < Ta:
            u = t * self._inv_ta
            return (V * Ta * u * u * u * (1.0 - 0.5 * u), V * u * u * (3.0 - 2.0 * u),
                    6.0 * V * u * (1.0 - u) * self._inv_ta)
        if t <= self._t_down:
            return V * (t - 0.5 * Ta), V, 0.0
        u = (self.duration_s - t) * self._inv_ta
        return (1.0 - V * Ta * u * u * u * (1.0 - 0.5 * u), V * u * u * (3.0 - 2.0 * u),
                -6.0 * V * u * (1.0 - u) * self._inv_ta)

    def many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        V, Ta = self.rate, self.ramp_s
        t = np.asarray(t, dtype=float)
        before, after = t < 0.0, t > self.duration_s
        t = np.clip(t, 0.0, self.duration_s)
        up = t < Ta
        down = t > self._t_down
        s = V * (t - 0.5 * Ta)
        sd = np.full_like(t, V)
        sdd = np.zeros_like(t)
        if Ta > 0.0:
            u = t[up] * self._inv_ta
            s[up] = V * Ta * u ** 3 * (1.0 - 0.5 * u)
            sd[up] = V * u * u * (3.0 - 2.0 * u)
            sdd[up] = 6.0 * V * u * (1.0 - u) * self._inv_ta
            u = (self.duration_s - t[down]) * self._inv_ta
            s[down] = 1.0 - V * Ta * u ** 3 * (1.0 - 0.5 * u)
            sd[down] = V * u * u * (3.0 - 2.0 * u)
            sdd[down] = -6.0 * V * u * (1.0 - u) * self._inv_ta
        # at rest outside [0, duration] (with ramp_s = 0 the rate is V up to both ends)
        sd[before | after] = 0.0
        sdd[before | after] = 0.0
        s[before] = 0.0
        s[after] = 1.0
        return s, sd, sdd

    @classmethod
    def for_leg(cls, length_m: float, speed_m_s: float, accel_m_s2: float) -> SmoothTrapezoid:
        """Profile covering ``length_m`` at a cruise of ``speed_m_s`` with peak acceleration
        ``accel_m_s2``; a leg too short to reach the cruise speed peaks lower (same accel)."""
        ramp_s = RAMP_PEAK_ACC * speed_m_s / accel_m_s2
        if length_m >= speed_m_s * ramp_s:
            return cls(ramp_s, (length_m - speed_m_s * ramp_s) / speed_m_s)
        v = math.sqrt(length_m * accel_m_s2 / RAMP_PEAK_ACC)  # v * ramp = length
        return cls(RAMP_PEAK_ACC * v / accel_m_s2, 0.0)


# --------------------------------------------------------------------------- pieces
class HoldPiece:
    """Stay at ``pos`` (any dimension) for ``duration_s``, at rest."""

    __slots__ = ("duration_s", "pos", "_zero", "segment")

    def __init__(self, pos: Sequence[float], duration_s: float, segment: int = -1):
        self.pos = np.array(pos, dtype=float)
        self.duration_s = float(duration_s)
        self._zero = np.zeros_like(self.pos)
        self.segment = segment

    @property
    def start_pos(self) -> np.ndarray:
        return self.pos

    @property
    def end_pos(self) -> np.ndarray:
        return self.pos

    def at(self, tau: float):
        return self.pos.copy(), self._zero.copy(), self._zero.copy()

    def many(self, tau: np.ndarray):
        n = np.asarray(tau).shape[0]
        return (np.tile(self.pos, (n, 1)), np.zeros((n, self.pos.size)),
                np.zeros((n, self.pos.size)))


class LinePiece:
    """Straight move ``p0 -> p1`` (any dimension) following a fraction profile."""

    __slots__ = ("duration_s", "p0", "p1", "d", "profile", "segment")

    def __init__(self, p0: Sequence[float], p1: Sequence[float], profile, segment: int = -1):
        self.p0 = np.array(p0, dtype=float)
        self.p1 = np.array(p1, dtype=float)
        self.d = self.p1 - self.p0
        self.profile = profile
        self.duration_s = profile.duration_s
        self.segment = segment

    @property
    def start_pos(self) -> np.ndarray:
        return self.p0

    @property
    def end_pos(self) -> np.ndarray:
        return self.p1

    def at(self, tau: float):
        s, sd, sdd = self.profile.at(tau)
        d = self.d
        return self.p0 + d * s, d * sd, d * sdd

    def many(self, tau: np.ndarray):
        s, sd, sdd = self.profile.many(tau)
        d = self.d
        return self.p0 + np.multiply.outer(s, d), np.multiply.outer(sd, d), \
            np.multiply.outer(sdd, d)


class SpiralPiece:
    """The paper's spiral (Section 5.3): x = c_x + r sin(theta), y = c_y + r cos(theta),
    z = c_z + climb * w, theta = omega * w + phase, in the z-up world frame.

    ``w(tau)`` is the spiral's own clock: w = tau without ramps (the paper's x = 0.5 sin t,
    y = 0.5 cos t, z = 0.5 t for r = 0.5, omega = 1, climb = 0.5, phase = 0). With
    ``ramp_s > 0`` its rate rises smoothly 0 -> 1 over ramp_s and falls back to 0 over the
    last ramp_s (a :class:`SmoothTrapezoid` scaled to w), so the spiral starts and ends at rest.
    """

    __slots__ = ("duration_s", "center", "radius", "omega", "climb", "phase", "ramp_s",
                 "_warp", "_w_total", "segment")

    def __init__(self, center: Sequence[float], radius_m: float, omega_rad_s: float,
                 climb_m_s: float, phase_rad: float, duration_s: float, ramp_s: float = 0.0,
                 segment: int = -1):
        self.center = np.array(center, dtype=float)
        self.radius = float(radius_m)
        self.omega = float(omega_rad_s)
        self.climb = float(climb_m_s)
        self.phase = float(phase_rad)
        self.duration_s = float(duration_s)
        self.ramp_s = float(ramp_s)
        self._warp = SmoothTrapezoid(self.ramp_s, self.duration_s - 2.0 * self.ramp_s)
        self._w_total = self.duration_s - self.ramp_s  # w at the end = W * sigma(T) = W
        self.segment = segment

    def clock(self, tau):
        """(w, w', w'') of the spiral's own clock at tau (scalar)."""
        s, sd, sdd = self._warp.at(tau)
        W = self._w_total
        return W * s, W * sd, W * sdd

    def _eval(self, w, wd, wdd, sin, cos):
        r, om = self.radius, self.omega
        th = om * w + self.phase
        sn, cs = sin(th), cos(th)
        thd = om * wd
        thdd = om * wdd
        pos = (r * sn, r * cs, self.climb * w)
        vel = (r * cs * thd, -r * sn * thd, self.climb * wd)
        acc = (r * (cs * thdd - sn * thd * thd), -r * (sn * thdd + cs * thd * thd),
               self.climb * wdd)
        return pos, vel, acc

    def at(self, tau: float):
        w, wd, wdd = self.clock(tau)
        pos, vel, acc = self._eval(w, wd, wdd, math.sin, math.cos)
        return self.center + np.array(pos), np.array(vel), np.array(acc)

    def many(self, tau: np.ndarray):
        s, sd, sdd = self._warp.many(tau)
        W = self._w_total
        pos, vel, acc = self._eval(W * s, W * sd, W * sdd, np.sin, np.cos)
        return self.center + np.stack(pos, axis=-1), np.stack(vel, axis=-1), \
            np.stack(acc, axis=-1)

    @property
    def start_pos(self) -> np.ndarray:
        return self.at(0.0)[0]

    @property
    def end_pos(self) -> np.ndarray:
        return self.at(self.duration_s)[0]


# --------------------------------------------------------------------------- paths
class PiecewisePath:
    """Pieces laid end to end; ``at(t)`` for t in [0, duration_s]. Before 0 it returns the
    start point at rest, after the end the final point at rest.

    A boundary instant belongs to the earlier piece (half-open intervals (t_i, t_i+1]).
    """

    __slots__ = ("pieces", "starts", "duration_s", "_start", "_end", "_zero")

    def __init__(self, pieces: Sequence, dim: int = 3):
        if not pieces:
            raise ValueError("PiecewisePath needs at least one piece")
        self.pieces = tuple(pieces)
        starts, t = [], 0.0
        for p in self.pieces:
            starts.append(t)
            t += p.duration_s
        self.starts = starts
        self.duration_s = t
        self._start = np.array(self.pieces[0].start_pos, dtype=float)
        self._end = np.array(self.pieces[-1].end_pos, dtype=float)
        self._zero = np.zeros(dim)

    def index_at(self, t: float) -> int:
        """Index of the piece active at t (0 before the start, the last after the end)."""
        i = bisect.bisect_left(self.starts, t) - 1
        return 0 if i < 0 else i

    def at(self, t: float):
        if t < 0.0:
            return self._start.copy(), self._zero.copy(), self._zero.copy()
        if t > self.duration_s:
            return self._end.copy(), self._zero.copy(), self._zero.copy()
        i = bisect.bisect_left(self.starts, t) - 1
        if i < 0:
            i = 0
        return self.pieces[i].at(t - self.starts[i])

    def many(self, t: np.ndarray):
        t = np.asarray(t, dtype=float)
        n = t.shape[0]
        dim = self._zero.size
        P, V, A = np.zeros((n, dim)), np.zeros((n, dim)), np.zeros((n, dim))
        idx = np.searchsorted(np.asarray(self.starts), t, side="left") - 1
        idx = np.clip(idx, 0, len(self.pieces) - 1)
        for i in np.unique(idx):
            m = idx == i
            P[m], V[m], A[m] = self.pieces[i].many(t[m] - self.starts[i])
        before, after = t < 0.0, t > self.duration_s
        P[before], P[after] = self._start, self._end
        V[before | after] = 0.0
        A[before | after] = 0.0
        return P, V, A


class PaperSwing:
    """The paper's arm swing (Section 5): phi1 = sin(0.5 t) clipped to +-pi/3 and
    phi2 = cos(0.5 t) clipped to +-pi/6, generalised to ``amplitude * (sin, cos)(omega t)``
    clipped to +-limits. Inside a clip the joint is at rest; its rate steps at each clip point.
    """

    __slots__ = ("amplitude", "omega", "limits", "duration_s")

    def __init__(self, amplitude_rad: Sequence[float], omega_rad_s: float,
                 limits_rad: Sequence[float], duration_s: float):
        self.amplitude = (float(amplitude_rad[0]), float(amplitude_rad[1]))
        self.omega = float(omega_rad_s)
        self.limits = (float(limits_rad[0]), float(limits_rad[1]))
        self.duration_s = float(duration_s)

    def at(self, t: float):
        rest = t < 0.0 or t > self.duration_s
        t = min(max(t, 0.0), self.duration_s)
        (A1, A2), om = self.amplitude, self.omega
        sn, cs = math.sin(om * t), math.cos(om * t)
        q1, q2 = A1 * sn, A2 * cs
        qd1, qd2 = A1 * om * cs, -A2 * om * sn
        qdd1, qdd2 = -A1 * om * om * sn, -A2 * om * om * cs
        L1, L2 = self.limits
        if not abs(q1) < L1:
            q1, qd1, qdd1 = math.copysign(L1, q1), 0.0, 0.0
        if not abs(q2) < L2:
            q2, qd2, qdd2 = math.copysign(L2, q2), 0.0, 0.0
        if rest:
            qd1 = qd2 = qdd1 = qdd2 = 0.0
        return np.array((q1, q2)), np.array((qd1, qd2)), np.array((qdd1, qdd2))

    def many(self, t: np.ndarray):
        t = np.asarray(t, dtype=float)
        rest = (t < 0.0) | (t > self.duration_s)
        tc = np.clip(t, 0.0, self.duration_s)
        om = self.omega
        A = np.array(self.amplitude)
        L = np.array(self.limits)
        sn, cs = np.sin(om * tc), np.cos(om * tc)
        q = np.stack((A[0] * sn, A[1] * cs), axis=-1)
        qd = np.stack((A[0] * om * cs, -A[1] * om * sn), axis=-1)
        qdd = np.stack((-A[0] * om * om * sn, -A[1] * om * om * cs), axis=-1)
        clipped = ~(np.abs(q) < L)
        q = np.where(clipped, np.copysign(L, q), q)
        qd = np.where(clipped, 0.0, qd)
        qdd = np.where(clipped, 0.0, qdd)
        qd[rest] = 0.0
        qdd[rest] = 0.0
        return q, qd, qdd


# --------------------------------------------------------------------------- compiled r(t)
# A PiecewisePath (and the arm's PaperSwing) as a table of numbers that ``path_at_into``
# evaluates in compiled code with the same operations, in the same order, as the pieces'
# scalar ``at`` (tests/unit/test_core_reference.py pins them to the last bit). One row per
# piece; the columns (PT_*) by kind. Paths whose pieces or profiles are of other types have
# no table (``path_table`` returns None) and stay on the Python evaluators.
PK_HOLD, PK_LINE_MINJERK, PK_LINE_TRAPEZOID, PK_SPIRAL, PK_SWING = 0, 1, 2, 3, 4
PT_KIND, PT_START, PT_DUR = 0, 1, 2       # every row: kind, start time in the path, duration
PT_P = 3                                  # hold: pos; line: p0; spiral: center (3 columns)
PT_D = 6                                  # line: d = p1 - p0 (dim columns)
PT_PROF = 9                               # line: the profile; spiral: radius, omega, ...
PT_NCOL = 16
# the header of one table: rows, dim, duration, the start and end points (3 each, NaN-padded)
PH_ROWS, PH_DIM, PH_DUR, PH_START, PH_END, PH_SIZE = 0, 1, 2, 3, 6, 9


def _trapezoid_cols(prof: SmoothTrapezoid) -> list[float]:
    return [prof.ramp_s, prof.duration_s, prof.rate, prof._inv_ta, prof._t_down]


def path_table(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(header (PH_SIZE,), rows (n, PT_NCOL)) of a :class:`PiecewisePath` of Hold, Line
    (MinJerk or SmoothTrapezoid) and Spiral pieces, or of a :class:`PaperSwing`; None for
    anything else. The numbers are the objects' own (no recomputation)."""
    if isinstance(path, PaperSwing):
        row = np.zeros(PT_NCOL)
        row[PT_KIND], row[PT_DUR] = PK_SWING, path.duration_s
        row[PT_P:PT_P + 5] = (*path.amplitude, path.omega, *path.limits)
        hdr = np.full(PH_SIZE, np.nan)
        hdr[PH_ROWS], hdr[PH_DIM], hdr[PH_DUR] = 1, 2, path.duration_s
        return hdr, row[None, :]
    if not isinstance(path, PiecewisePath):
        return None
    dim = int(path._zero.size)
    if dim not in (2, 3):
        return None
    rows = np.zeros((len(path.pieces), PT_NCOL))
    for i, (pc, t0) in enumerate(zip(path.pieces, path.starts, strict=True)):
        if type(pc) in (HoldPiece, LinePiece) and (pc.start_pos.size != dim
                                                   or pc.end_pos.size != dim):
            return None
        r = rows[i]
        r[PT_START], r[PT_DUR] = t0, pc.duration_s
        if type(pc) is HoldPiece:
            r[PT_KIND] = PK_HOLD
            r[PT_P:PT_P + dim] = pc.pos
        elif type(pc) is LinePiece and type(pc.profile) is MinJerk:
            r[PT_KIND] = PK_LINE_MINJERK
            r[PT_P:PT_P + dim], r[PT_D:PT_D + dim] = pc.p0, pc.d
            r[PT_PROF:PT_PROF + 2] = pc.profile._inv_t, pc.profile._inv_t2
        elif type(pc) is LinePiece and type(pc.profile) is SmoothTrapezoid:
            r[PT_KIND] = PK_LINE_TRAPEZOID
            r[PT_P:PT_P + dim], r[PT_D:PT_D + dim] = pc.p0, pc.d
            r[PT_PROF:PT_PROF + 5] = _trapezoid_cols(pc.profile)
        elif type(pc) is SpiralPiece and dim == 3:
            r[PT_KIND] = PK_SPIRAL
            r[PT_P:PT_P + 3] = pc.center
            r[PT_D:PT_D + 5] = pc.radius, pc.omega, pc.climb, pc.phase, pc._w_total
            r[PT_D + 5:PT_D + 10] = _trapezoid_cols(pc._warp)
        else:
            return None
    hdr = np.full(PH_SIZE, np.nan)
    hdr[PH_ROWS], hdr[PH_DIM], hdr[PH_DUR] = len(path.pieces), dim, path.duration_s
    hdr[PH_START:PH_START + dim] = path._start
    hdr[PH_END:PH_END + dim] = path._end
    return hdr, rows


def _py_max(a, b):
    """Python's ``max(a, b)`` for floats (NaN in ``a`` stays: ``b`` only when b > a)."""
    return b if b > a else a


def _py_min(a, b):
    """Python's ``min(a, b)`` for floats (``b`` only when b < a)."""
    return b if b < a else a


_numba_cache.install()
_py_max = njit(cache=True, nogil=True, inline="always")(_py_max)
_py_min = njit(cache=True, nogil=True, inline="always")(_py_min)


@njit(cache=True, nogil=True)
def _minjerk_at(t, inv_t, inv_t2):
    """``MinJerk.at``: the same expressions."""
    u = t * inv_t
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    sd = u2 * (30.0 + u * (-60.0 + 30.0 * u)) * inv_t
    sdd = u * (60.0 + u * (-180.0 + 120.0 * u)) * inv_t2
    return s, sd, sdd


@njit(cache=True, nogil=True)
def _trapezoid_at(t, row, o):
    """``SmoothTrapezoid.at`` of the profile in ``row[o:o + 5]`` (_trapezoid_cols)."""
    Ta, dur, V, inv_ta, t_down = row[o], row[o + 1], row[o + 2], row[o + 3], row[o + 4]
    if t < 0.0:
        return 0.0, 0.0, 0.0
    if t > dur:
        return 1.0, 0.0, 0.0
    if t < Ta:
        u = t * inv_ta
        return (V * Ta * u * u * u * (1.0 - 0.5 * u), V * u * u * (3.0 - 2.0 * u),
                6.0 * V * u * (1.0 - u) * inv_ta)
    if t <= t_down:
        return V * (t - 0.5 * Ta), V, 0.0
    u = (dur - t) * inv_ta
    return (1.0 - V * Ta * u * u * u * (1.0 - 0.5 * u), V * u * u * (3.0 - 2.0 * u),
            -6.0 * V * u * (1.0 - u) * inv_ta)


@njit(cache=True, nogil=True)
def path_at_into(t, hdr, tab, row0, p, v, a):
    """``PiecewisePath.at(t)`` (or ``PaperSwing.at(t)``) of the table ``hdr``/``tab``
    (rows from ``row0``) into ``p``, ``v``, ``a`` (dim each), the same operations as the
    Python evaluators."""
    dim = int(hdr[PH_DIM])
    r0 = tab[row0]
    if r0[PT_KIND] == PK_SWING:
        dur = r0[PT_DUR]
        rest = t < 0.0 or t > dur
        tc = _py_min(_py_max(t, 0.0), dur)
        A1, A2, om, L1, L2 = r0[PT_P], r0[PT_P + 1], r0[PT_P + 2], r0[PT_P + 3], r0[PT_P + 4]
        sn, cs = math.sin(om * tc), math.cos(om * tc)
        q1, q2 = A1 * sn, A2 * cs
        qd1, qd2 = A1 * om * cs, -A2 * om * sn
        qdd1, qdd2 = -A1 * om * om * sn, -A2 * om * om * cs
        if not abs(q1) < L1:
            q1, qd1, qdd1 = math.copysign(L1, q1), 0.0, 0.0
        if not abs(q2) < L2:
            q2, qd2, qdd2 = math.copysign(L2, q2), 0.0, 0.0
        if rest:
            qd1 = qd2 = qdd1 = qdd2 = 0.0
        p[0], p[1], v[0], v[1], a[0], a[1] = q1, q2, qd1, qd2, qdd1, qdd2
        return
    if t < 0.0 or t > hdr[PH_DUR]:
        o = PH_START if t < 0.0 else PH_END
        for k in range(dim):
            p[k] = hdr[o + k]
            v[k] = 0.0
            a[k] = 0.0
        return
    lo, hi = 0, int(hdr[PH_ROWS])          # bisect.bisect_left(starts, t)
    while lo < hi:
        mid = (lo + hi) // 2
        if tab[row0 + mid, PT_START] < t:
            lo = mid + 1
        else:
            hi = mid
    i = lo - 1 if lo > 0 else 0
    r = tab[row0 + i]
    tau = t - r[PT_START]
    kind = r[PT_KIND]
    if kind == PK_HOLD:
        for k in range(dim):
            p[k] = r[PT_P + k]
            v[k] = 0.0
            a[k] = 0.0
    elif kind == PK_LINE_MINJERK or kind == PK_LINE_TRAPEZOID:
        if kind == PK_LINE_MINJERK:
            s, sd, sdd = _minjerk_at(tau, r[PT_PROF], r[PT_PROF + 1])
        else:
            s, sd, sdd = _trapezoid_at(tau, r, PT_PROF)
        for k in range(dim):
            d = r[PT_D + k]
            p[k] = r[PT_P + k] + d * s
            v[k] = d * sd
            a[k] = d * sdd
    else:                                    # PK_SPIRAL
        s, sd, sdd = _trapezoid_at(tau, r, PT_D + 5)
        rad, om, climb, phase, W = (r[PT_D], r[PT_D + 1], r[PT_D + 2], r[PT_D + 3],
                                    r[PT_D + 4])
        w, wd, wdd = W * s, W * sd, W * sdd
        th = om * w + phase
        sn, cs = math.sin(th), math.cos(th)
        thd = om * wd
        thdd = om * wdd
        p[0] = r[PT_P] + rad * sn
        p[1] = r[PT_P + 1] + rad * cs
        p[2] = r[PT_P + 2] + climb * w
        v[0] = rad * cs * thd
        v[1] = -rad * sn * thd
        v[2] = climb * wd
        a[0] = rad * (cs * thdd - sn * thd * thd)
        a[1] = -rad * (sn * thdd + cs * thd * thd)
        a[2] = climb * wdd
