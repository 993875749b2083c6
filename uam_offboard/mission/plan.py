"""What a mission asks of the vehicle: duration, path length, peak speed, acceleration, jerk
and the tilt needed to follow it, per segment and overall; where the reference jumps.

The tilt needed to produce a horizontal acceleration a_h while accelerating vertically by
a_z is ``atan(|a_h| / (g + a_z))`` (thrust along the body z axis, g = 9.81 m/s^2).
Figures come from sampling the precomputed reference densely (every 5 ms, piece ends
included); the closed forms they must match are pinned by the tests.
"""

from __future__ import annotations

import io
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

    def __rich__(self):
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        head = Text()
        head.append(f"{self.name}", style="bold")
        head.append(f"  ({self.source_file})")
        if self.description:
            head.append(f"\n{self.description}")

        figs = Table(title="plan of the tracking phase", show_header=False, box=None,
                     pad_edge=False)
        figs.add_column("figure", style="cyan")
        figs.add_column("value")
        figs.add_row("duration", f"{self.duration_s:.2f} s")
        figs.add_row("path length", f"{self.path_length_m:.3f} m")
        figs.add_row("peak speed", f"{self.peak_speed_m_s:.3f} m/s")
        figs.add_row("peak acceleration", f"{self.peak_acc_m_s2:.3f} m/s^2")
        figs.add_row("peak jerk", f"{self.peak_jerk_m_s3:.3f} m/s^3")
        figs.add_row("peak tilt needed", f"{self.peak_tilt_deg:.2f} deg "
                     f"(limit {self.safety['max_tilt_deg']:g} deg)")
        figs.add_row("start point", f"{list(self.start_pos_m)} m from home (z up)")
        figs.add_row("altitude range", f"{self.altitude_range_m[0]:.2f} .. "
                     f"{self.altitude_range_m[1]:.2f} m")
        figs.add_row("farthest from home", f"{self.max_distance_from_home_m:.2f} m horizontally")
        figs.add_row("arm", f"{self.arm}; peak joint rate {self.peak_arm_rate_rad_s:.3f} rad/s")
        gains = ", ".join(f"{k}={v}" for k, v in self.gains.items()) or "defaults"
        figs.add_row("controller", f"{self.controller} (gains: {gains})")
        figs.add_row("loop rate", f"{self.loop_rate_hz:g} Hz")
        s = self.safety
        figs.add_row("safety", f"geofence {s['geofence']}; min altitude {s['min_altitude_m']:g}"
                     f" m; max speed {s['max_speed_m_s']:g} m/s; tilt <= {s['max_tilt_deg']:g}"
                     f" deg; thrust {s['thrust_min_norm']:g}..{s['thrust_max_norm']:g}; stale "
                     f"telemetry {s['stale_telemetry_s']:g} s; watchdog "
                     f"{s['watchdog_timeout_s']:g} s; link lost {s['link_lost_s']:g} s")
        k = self.takeoff
        figs.add_row("takeoff", f"{k['method']} to {k['altitude_m']:g} m, climb "
                     f"{k['climb_speed_m_s']:g} m/s, settle {k['settle_s']:g} s")
        m = self.sim
        figs.add_row("sim only", f"wind gear {m['wind_gear']}, disturbance {m['disturbance']},"
                     f" turbulence {'on' if m['turbulence'] else 'off'}, seed {m['seed']}")

        segs = Table(title="segments (peaks per segment)")
        for col, just in (("#", "right"), ("type", "left"), ("t0 s", "right"),
                          ("t1 s", "right"), ("len m", "right"), ("v m/s", "right"),
                          ("a m/s^2", "right"), ("tilt°", "right")):
            segs.add_column(col, justify=just, no_wrap=True)
        segs.add_column("what", justify="left")
        for sp in self.segments:
            segs.add_row(str(sp.index), sp.type, f"{sp.start_s:.2f}", f"{sp.end_s:.2f}",
                         f"{sp.path_length_m:.3f}", f"{sp.peak_speed_m_s:.3f}",
                         f"{sp.peak_acc_m_s2:.3f}", f"{sp.peak_tilt_deg:.2f}", sp.detail)
        parts = [head, figs, segs]
        if self.discontinuities:
            warn = Text("the reference jumps (not flyable as is):\n", style="yellow")
            warn.append("\n".join(f"  - {d}" for d in self.discontinuities))
            parts.append(warn)
        return Group(*parts)

    def __str__(self) -> str:
        from rich.console import Console

        buf = io.StringIO()
        Console(file=buf, width=110, color_system=None, force_terminal=False).print(self)
        return buf.getvalue()
