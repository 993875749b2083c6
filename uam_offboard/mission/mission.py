"""A validated, compiled mission: the reference r(t) of the tracking phase, its plan, and
the settings the flying app and the simulator read.

Built only by :func:`uam_offboard.mission.load_mission`. Pure: ``reference(t_s)`` depends on
its argument alone (no clock, no state), precomputed at load time; it is called at up to
250 Hz inside the control loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from uam_offboard import _numba_cache
from uam_offboard.control.layout import REF
from uam_offboard.control.types import Reference
from uam_offboard.mission.schema import ArmSpec, SafetySpec, SimSpec, TakeoffSpec
from uam_offboard.mission.trajectory import (
    MIN_JERK_PEAK_ACC,
    MIN_JERK_PEAK_SPEED,
    HoldPiece,
    LinePiece,
    MinJerk,
    PiecewisePath,
    path_at_into,
    path_table,
)

__all__ = ["Mission", "ControllerChoice", "Approach", "reference_into", "position_at",
           "RT_YAW", "RT_START", "RT_ARM", "RT_SIZE"]

_NAN3 = (float("nan"),) * 3


@dataclass(frozen=True, eq=False)
class ControllerChoice:
    """The mission's control law: ``name``, the ``gains`` as written (a plain dict) and the
    ``config`` object the control library built and validated from them."""

    name: str
    gains: Mapping[str, Any]
    config: Any = field(repr=False)
    handover: str = "estimate"         # 'estimate' or 'zero' (schema.ControllerSpec)
    attitude_lead_s: float = 0.0       # schema.ControllerSpec


@dataclass(frozen=True, eq=False)
class Mission:
    """A mission ready to fly. Positions are z-up world (x north, y west, z up) in metres
    relative to home; ``reference(t_s)`` covers the tracking phase, t_s = 0 at its start."""

    name: str
    description: str
    source_file: str
    start_pos_m: np.ndarray            # (3,) start point of the tracking phase, from home
    duration_s: float                  # tracking phase
    yaw_rad: float
    loop_rate_hz: float
    segments: tuple                    # the segment specs (schema.*Spec), in order
    segment_starts_s: tuple[float, ...]
    controller: ControllerChoice
    safety: SafetySpec
    takeoff: TakeoffSpec
    sim: SimSpec
    arm: ArmSpec
    path: PiecewisePath = field(repr=False)   # relative to start_pos_m
    arm_profile: Any = field(repr=False)      # .at(t) -> (q, qd, qdd), (2,) each
    _plan: Any = field(repr=False, default=None)

    # ----------------------------------------------------------------- hot path
    def reference(self, t_s: float) -> Reference:
        """r(t) at ``t_s`` seconds into the tracking phase.

        Before 0: the start point at rest; after ``duration_s``: the final point at rest.
        A NaN time gives a NaN reference (the controller reports it invalid).
        """
        if t_s != t_s:
            return Reference(pos_m=np.array(_NAN3), vel_m_s=np.array(_NAN3),
                             acc_m_s2=np.array(_NAN3), yaw_rad=self.yaw_rad,
                             arm_rad=np.full(2, np.nan), arm_rate_rad_s=np.full(2, np.nan),
                             arm_acc_rad_s2=np.full(2, np.nan))
        p, v, a = self.path.at(t_s)
        q, qd, qdd = self.arm_profile.at(t_s)
        p += self.start_pos_m
        return Reference(pos_m=p, vel_m_s=v, acc_m_s2=a, yaw_rad=self.yaw_rad,
                         yaw_rate_rad_s=0.0, arm_rad=q, arm_rate_rad_s=qd, arm_acc_rad_s2=qdd)

    def reference_table(self) -> tuple[np.ndarray, np.ndarray] | None:
        """r(t) as numbers for the compiled evaluators :func:`reference_into` and
        :func:`position_at`: (header (RT_SIZE,), rows), built once; None when the path or
        the arm profile has a piece the tables do not know (then r(t) is
        :meth:`reference`'s alone). Both give :meth:`reference`'s numbers to the last bit
        (tests/unit/test_core_reference.py)."""
        try:
            return self.__dict__["_reference_table"]
        except KeyError:
            pass
        tp, ta = path_table(self.path), path_table(self.arm_profile)
        out = None
        if tp is not None and ta is not None and ta[0][1] == 2:
            hdr = np.full(RT_SIZE, np.nan)
            hdr[:RT_ARM] = tp[0]
            hdr[RT_ARM:RT_ARM + ta[0].size] = ta[0]
            hdr[RT_START:RT_START + 3] = self.start_pos_m
            hdr[RT_YAW] = self.yaw_rad
            hdr[RT_ARM_ROW0] = tp[1].shape[0]
            out = (hdr, np.ascontiguousarray(np.vstack((tp[1], ta[1]))))
        object.__setattr__(self, "_reference_table", out)    # a cache, not a field
        return out

    def segment_at(self, t_s: float) -> int:
        """Index into ``segments`` of the segment active at ``t_s`` (clamped to the ends)."""
        return self.path.pieces[self.path.index_at(t_s)].segment

    # ----------------------------------------------------------------- the rest
    def plan(self):
        """The mission's figures (:class:`uam_offboard.mission.plan.Plan`), computed at load."""
        return self._plan

    def approach(self, from_pos_m, from_vel_m_s=None) -> Approach:
        """A smooth reference from ``from_pos_m`` (home-relative, z-up) to the start point:
        one minimum-jerk straight move peaking at ``takeoff.climb_speed_m_s``, arm at its
        t = 0 pose, heading ``yaw_rad``. With ``from_vel_m_s`` (the vehicle's velocity at the
        hand-over) the reference starts at that velocity and blends it out (see
        :class:`Approach`), so taking over a drifting vehicle is not a velocity step.
        For the hand-over from PX4's hold, ``takeoff.method: offboard`` and for returning
        to the start point."""
        v0 = None if from_vel_m_s is None else np.asarray(from_vel_m_s, dtype=float).reshape(3)
        return Approach(self, np.asarray(from_pos_m, dtype=float).reshape(3), v0)


# the header of Mission.reference_table: the path's table header, the arm's, the start point,
# the yaw, the arm's first row
RT_ARM = 9
RT_START = 18
RT_YAW = 21
RT_ARM_ROW0 = 22
RT_SIZE = 23

_numba_cache.install()


@njit(cache=True, nogil=True)
def reference_into(tau, hdr, tab, refv):
    """``Mission.reference(tau)`` into the controller's reference vector ``refv`` (layout
    control/layout.py REF) from :meth:`Mission.reference_table`: the path + the start
    point, the arm profile, the yaw, a yaw rate of 0; NaN time: NaN everywhere but the yaw.
    The same operations as :meth:`Mission.reference`."""
    refv[REF.yaw_rad] = hdr[RT_YAW]
    refv[REF.yaw_rate_rad_s] = 0.0
    if tau != tau:
        for k in range(3):
            refv[REF.pos_m + k] = math.nan
            refv[REF.vel_m_s + k] = math.nan
            refv[REF.acc_m_s2 + k] = math.nan
        for k in range(2):
            refv[REF.arm_rad + k] = math.nan
            refv[REF.arm_rate_rad_s + k] = math.nan
            refv[REF.arm_acc_rad_s2 + k] = math.nan
        return
    path_at_into(tau, hdr[:RT_ARM], tab, 0, refv[REF.pos_m:REF.pos_m + 3],
                 refv[REF.vel_m_s:REF.vel_m_s + 3], refv[REF.acc_m_s2:REF.acc_m_s2 + 3])
    for k in range(3):
        refv[REF.pos_m + k] += hdr[RT_START + k]
    path_at_into(tau, hdr[RT_ARM:RT_START], tab, int(hdr[RT_ARM_ROW0]),
                 refv[REF.arm_rad:REF.arm_rad + 2], refv[REF.arm_rate_rad_s:REF.arm_rate_rad_s + 2],
                 refv[REF.arm_acc_rad_s2:REF.arm_acc_rad_s2 + 2])


@njit(cache=True, nogil=True)
def position_at(tau, hdr, tab, p, scratch):
    """``Mission.reference(tau).pos_m`` into ``p`` (3,), ``scratch`` (6,) for the rest."""
    if tau != tau:
        for k in range(3):
            p[k] = math.nan
        return
    path_at_into(tau, hdr[:RT_ARM], tab, 0, p, scratch[0:3], scratch[3:6])
    for k in range(3):
        p[k] += hdr[RT_START + k]


# peak |b''(u)| of the velocity blend b(u) = u - 6u^3 + 8u^4 - 3u^5, at u = (192 - sqrt(10944))/360
BLEND_PEAK_ACCEL = 3.9403     # (3.94023... rounded up)


class Approach:
    """Reference from a point to the mission's start point (see :meth:`Mission.approach`).

    With a start velocity v0 the minimum-jerk line gets the blend v0 T b(t/T),
    b(u) = u - 6u^3 + 8u^4 - 3u^5 (the quintic Hermite basis of an initial velocity:
    b(0) = b(1) = 0, b'(0) = 1, b'(1) = 0, b'' = 0 at both ends), so the reference starts
    at (p0, v0, 0) and ends at rest at the start point. Its displacement peaks at 0.2 |v0| T
    and its acceleration at 3.9 |v0| / T.

    The duration T is the longest of: the line's peak speed (minimum jerk: 1.875 D / T <=
    ``takeoff.climb_speed_m_s``), the sum of the line's and the blend's peak accelerations
    (5.77 D / T^2 + 3.94 |v0| / T <= ``takeoff.approach_accel_m_s2``: their peaks nearly
    coincide, at u = 0.21 and 0.24, so the sum is what bounds the approach's) and
    ``BLEND_MIN_S`` when there is a blend.
    """

    BLEND_MIN_S = 0.5
    __slots__ = ("duration_s", "_path", "_q0", "_yaw", "_v0")

    def __init__(self, mission: Mission, from_pos_m: np.ndarray,
                 from_vel_m_s: np.ndarray | None = None):
        if not np.all(np.isfinite(from_pos_m)):
            raise ValueError(f"approach needs a finite start position, got {from_pos_m!r}")
        if from_vel_m_s is not None and not np.all(np.isfinite(from_vel_m_s)):
            raise ValueError(f"approach needs a finite start velocity, got {from_vel_m_s!r}")
        goal = mission.start_pos_m
        dist = float(np.linalg.norm(goal - from_pos_m))
        speed0 = 0.0 if from_vel_m_s is None else float(np.linalg.norm(from_vel_m_s))
        self._v0 = None if speed0 < 1e-6 else np.array(from_vel_m_s, dtype=float)
        # minimum-jerk peak speed = 1.875 D / T  ->  T = 1.875 D / v_peak
        acc = mission.takeoff.approach_accel_m_s2
        # a T^2 - kb |v0| T - kl D >= 0  <=>  kl D / T^2 + kb |v0| / T <= a
        bv = BLEND_PEAK_ACCEL * speed0
        t_acc = (bv + math.sqrt(bv * bv + 4.0 * acc * MIN_JERK_PEAK_ACC * dist)) / (2.0 * acc)
        duration = max(MIN_JERK_PEAK_SPEED * dist / mission.takeoff.climb_speed_m_s, t_acc)
        if self._v0 is not None:
            duration = max(duration, self.BLEND_MIN_S)
        if dist < 1e-9:
            piece = HoldPiece(goal, duration)
        else:
            piece = LinePiece(from_pos_m, goal, MinJerk(duration))
        self._path = PiecewisePath([piece])
        self.duration_s = self._path.duration_s
        self._q0 = mission.arm_profile.at(0.0)[0]
        self._yaw = mission.yaw_rad

    def reference(self, t_s: float) -> Reference:
        p, v, a = self._path.at(t_s)
        T = self.duration_s
        if self._v0 is not None and 0.0 <= t_s < T:
            u = t_s / T
            u2 = u * u
            b = u - 6.0 * u2 * u + 8.0 * u2 * u2 - 3.0 * u2 * u2 * u
            db = 1.0 - 18.0 * u2 + 32.0 * u2 * u - 15.0 * u2 * u2
            ddb = (-36.0 * u + 96.0 * u2 - 60.0 * u2 * u) / T
            p = p + self._v0 * (T * b)
            v = v + self._v0 * db
            a = a + self._v0 * ddb
        return Reference(pos_m=p, vel_m_s=v, acc_m_s2=a, yaw_rad=self._yaw,
                         yaw_rate_rad_s=0.0, arm_rad=self._q0.copy(),
                         arm_rate_rad_s=np.zeros(2), arm_acc_rad_s2=np.zeros(2))
