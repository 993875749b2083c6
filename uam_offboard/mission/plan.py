"""What a mission asks of the vehicle: duration, path length, peak speed, acceleration, jerk
and the tilt needed to follow it, per segment and overall; where the reference jumps.

The tilt needed to produce a horizontal acceleration a_h while accelerating vertically by
a_z is ``atan(|a_h| / (g + a_z))`` (thrust along the body z axis, g = 9.81 m/s^2).
Figures come from sampling the precomputed reference densely (every 5 ms, piece ends
included); the closed forms they must match are pinned by the tests.

Pure data: rendering a plan for the terminal is the command line's job
(:func:`uam_offboard.mission.cli.format_plan`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["Plan", "SegmentPlan", "PathSamples", "sample_path", "tilt_needed_deg",
           "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.81
SAMPLE_DT_S = 0.005
_MAX_SAMPLES = 400_000
_JUMP_TOL = 1e-6


def tilt_needed_deg(acc_m_s2: np.ndarray) -> np.ndarray:
    """Tilt [deg] needed for accelerations ``acc_m_s2`` (..., 3) (z-up): the angle between
    the thrust g e_z + a and the vertical, atan(|a_h| / (g + a_z)) (> 90 deg if it must push
    down)."""
    a = np.asarray(acc_m_s2, dtype=float)
    return np.degrees(np.arctan2(np.hypot(a[..., 0], a[..., 1]), GRAVITY_M_S2 + a[..., 2]))


@dataclass(frozen=True)
class PathSamples:
    """Dense samples of a piecewise path: per piece, a uniform grid including both ends."""

    t_s: np.ndarray          # (N,)
    pos_m: np.ndarray        # (N, 3) relative to the path's origin
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    piece: np.ndarray        # (N,) index of the piece each sample belongs to
    jerk_m_s3: np.ndarray    # (N,) |d acc / dt| by differences inside each piece


def sample_path(path, dt_s: float = SAMPLE_DT_S) -> PathSamples:
    dt_s = max(dt_s, path.duration_s / _MAX_SAMPLES)
    ts, ps, vs, as_, ids, js = [], [], [], [], [], []
    for i, (piece, t0) in enumerate(zip(path.pieces, path.starts, strict=True)):
        n = max(int(math.ceil(piece.duration_s / dt_s)), 4) + 1
        tau = np.linspace(0.0, piece.duration_s, n)
        P, V, A = piece.many(tau)
        if piece.duration_s > 0.0:
            jerk = np.linalg.norm(np.diff(A, axis=0), axis=1) / (tau[1] - tau[0])
            jerk = np.concatenate((jerk, jerk[-1:]))
        else:
            jerk = np.zeros(n)
        ts.append(t0 + tau)
        ps.append(P)
        vs.append(V)
        as_.append(A)
        ids.append(np.full(n, i))
        js.append(jerk)
    return PathSamples(np.concatenate(ts), np.concatenate(ps), np.concatenate(vs),
                       np.concatenate(as_), np.concatenate(ids), np.concatenate(js))


@dataclass(frozen=True)
class SegmentPlan:
    index: int
    type: str
    start_s: float
    end_s: float
    path_length_m: float
    peak_speed_m_s: float
    peak_acc_m_s2: float
    peak_tilt_deg: float
    detail: str


@dataclass(frozen=True)
class Plan:
    """Figures of a mission's tracking phase (see the module docstring)."""

    name: str
    source_file: str
    description: str
    duration_s: float
    path_length_m: float
    peak_speed_m_s: float
    peak_acc_m_s2: float
    peak_jerk_m_s3: float
    peak_tilt_deg: float
    start_pos_m: tuple[float, float, float]
    altitude_range_m: tuple[float, float]      # lowest, highest z of the reference from home
    max_distance_from_home_m: float            # horizontal
    peak_arm_rate_rad_s: float
    arm: str
    segments: tuple[SegmentPlan, ...]
    discontinuities: tuple[str, ...]
    controller: str
    gains: dict
    loop_rate_hz: float
    safety: dict
    takeoff: dict
    sim: dict

    # ----------------------------------------------------------------- output
    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["segments"] = [asdict(s) for s in self.segments]
        d["discontinuities"] = list(self.discontinuities)
        return d
