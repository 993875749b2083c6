"""YAML mission file -> validated :class:`Mission`, with one clear error per mistake.

Every error is a :class:`uam_offboard.errors.MissionError` naming the file, the dotted key
(``segments[2].speed_m_s``), the line where known and what was expected. Checked: the file
(missing, YAML syntax), every key (type, unknown, NaN/inf, range, missing), and the content
as a whole (polygons with < 3 or collinear corners, zero-length legs, counts that do not
match, a reference faster than ``safety.max_speed_m_s``, steeper than ``safety.max_tilt_deg``,
leaving the geofence or going below ``safety.min_altitude_m``, inconsistent safety timings,
the controller's gains via the control library).

Layering: defaults -> file -> ``overrides`` (e.g. ``{"sim.wind_gear": 2}`` from ``--wind``).
The file must be valid on its own; errors caused by an override name it.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uam_offboard.config import LineMap, from_mapping, load_yaml
from uam_offboard.errors import ConfigError, MissionError
from uam_offboard.mission.mission import ControllerChoice, Mission
from uam_offboard.mission.plan import Plan, SegmentPlan, sample_path, tilt_needed_deg
from uam_offboard.mission.schema import (
    ARM_KEYS,
    GEOFENCE_KEYS,
    MAX_MISSION_S,
    MIN_DURATION_S,
    SEGMENT_TYPES,
    HoldSpec,
    MissionFile,
    PolygonSpec,
    SpiralSpec,
    StepsSpec,
    WaypointsSpec,
)
from uam_offboard.mission.trajectory import (
    HoldPiece,
    LinePiece,
    MinJerk,
    PaperSwing,
    PiecewisePath,
    SmoothTrapezoid,
    SpiralPiece,
)
from uam_offboard.mission.vehicle import THRUST_MARGIN, VehicleLimits

__all__ = ["load_mission", "check_thrust_margin", "MAX_PIECES"]

MAX_PIECES = 10_000      # pieces of the compiled reference (legs, holds, moves) per mission

_SAME_POINT_M = 1e-6     # [m] closer than this: the same point
_JUMP_TOL = 1e-6         # position [m], velocity [m/s], acceleration [m/s^2] step reported
_LIMIT_TOL = 1e-9        # relative slack when comparing a figure with its limit


def load_mission(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                 vehicle: VehicleLimits | None = None) -> Mission:
    """Read, validate and compile a mission file.

    ``overrides`` maps dotted keys (``"sim.wind_gear"``) or nested mappings to values laid
    over the file. ``vehicle`` is what the thrust limits are checked against (default: the
    paper's vehicle at hover thrust 0.5; see :mod:`uam_offboard.mission.vehicle`).
    Raises :class:`MissionError` (a ConfigError) with one clear message.

    The file is read by the bounded safe loader of :mod:`uam_offboard.config` (size, depth,
    node count after alias expansion, number length, duplicate keys).
    """
    file = str(path)
    vehicle = vehicle or VehicleLimits.paper()
    try:
        data, lines = load_yaml(path)
    except ConfigError as exc:
        raise _as_mission_error(exc) from None
    mission = _build(data, lines, file, file, vehicle)
    if overrides:
        merged, keys = _apply_overrides(data, overrides)
        kept = {k: v for k, v in lines.items()
                if not any(k == o or k.startswith((o + ".", o + "[")) for o in keys)}
        mission = _build(merged, kept, f"{file} (overrides: {', '.join(keys)})", file, vehicle)
    return mission


def _build(data: Any, lines: LineMap, file: str, source: str,
           vehicle: VehicleLimits) -> Mission:
    try:
        return _Builder(data, lines, file, source, vehicle).build()
    except ConfigError as exc:
        raise _as_mission_error(exc) from None


def check_thrust_margin(mission: Mission, vehicle: VehicleLimits) -> None:
    """Check an already loaded mission's thrust limits against ``vehicle`` (e.g. with the
    hover thrust read from the real vehicle's MPC_THR_HOVER before flight). Raises the same
    MissionError as load_mission would (key safety.thrust_max_norm / thrust_min_norm)."""
    b = _Builder({}, {}, mission.source_file, mission.source_file, vehicle)
    b.check_thrust(mission.safety, sample_path(mission.path))


# --------------------------------------------------------------------------- helpers
def _as_mission_error(exc: ConfigError) -> MissionError:
    """The same message and fields, as a MissionError."""
    if isinstance(exc, MissionError):
        return exc
    err = MissionError.__new__(MissionError)
    err.args = exc.args
    err.__dict__.update(exc.__dict__)
    return err


def _flatten(overrides: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in overrides.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping) and v:
            out.extend(_flatten(v, key))
        else:
            out.append((key, v))
    return out


def _apply_overrides(data: Any, overrides: Mapping[str, Any]) -> tuple[dict, list[str]]:
    merged = copy.deepcopy(data) if isinstance(data, Mapping) else {}
    keys = []
    for dotted, value in _flatten(overrides):
        if "[" in dotted or not all(dotted.split(".")):
            raise MissionError("<overrides>", dotted, "expected a dotted key of mappings "
                               "(e.g. sim.wind_gear); list items cannot be overridden",
                               has_got=False)
        parts = dotted.split(".")
        node = merged
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                raise MissionError("<overrides>", dotted, f"{'.'.join(parts[:i + 1])} is not "
                                   "a mapping in the file", has_got=False)
            node = nxt
        node[parts[-1]] = value
        keys.append(dotted)
    sim = merged.get("sim")
    if "sim.wind_gear" in keys and isinstance(sim, dict) and not any(
            k.startswith("sim.wind_schedule") for k in keys):
        sim.pop("wind_schedule", None)      # a constant gear given on top replaces a schedule
    return merged, keys


def _vec(p) -> list[float]:
    return [round(float(x), 4) + 0.0 for x in p]


def _parent(key: str) -> str | None:
    if key.endswith("]"):
        return key[:key.rindex("[")] or None
    if "." in key:
        return key[:key.rindex(".")]
    return None


# --------------------------------------------------------------------------- the builder
class _Builder:
    """One pass over a parsed file (``data`` + ``lines``) producing a Mission."""

    def __init__(self, data: Any, lines: LineMap, file: str, source: str,
                 vehicle: VehicleLimits):
        self.data = data
        self.lines = lines
        self.file = file
        self.source = source
        self.vehicle = vehicle

    # ----------------------------------------------------------------- errors
    def line_of(self, key: str | None) -> int | None:
        while key:
            if key in self.lines:
                return self.lines[key]
            key = _parent(key)
        return None

    def fail(self, key: str | None, expected: str, got: Any = None, *, has_got: bool = True):
        raise MissionError(self.file, key, expected, got, self.line_of(key), has_got=has_got)

    def raw(self, *path: str | int) -> Any:
        node = self.data
        for p in path:
            if isinstance(p, int):
                node = node[p] if isinstance(node, (list, tuple)) and p < len(node) else None
            else:
                node = node.get(p) if isinstance(node, Mapping) else None
        return node

    def given(self, key: str, *path: str | int) -> bool:
        node = self.raw(*path)
        return isinstance(node, Mapping) and key in node

    # ----------------------------------------------------------------- build
    def build(self) -> Mission:
        spec: MissionFile = from_mapping(MissionFile, self.data, file=self.file,
                                         lines=self.lines)
        self.check_safety(spec)
        self.max_speed_m_s = spec.safety.max_speed_m_s
        if not spec.segments:
            self.fail("segments", "expected a list of at least one segment", [])
        segments, pieces = [], []
        current = np.zeros(3)
        total_s = 0.0
        for i, raw in enumerate(spec.segments):
            seg = self.segment_spec(i, raw)
            new = self.compile_segment(i, seg, current)
            segments.append(seg)
            pieces.extend(new)
            if len(pieces) > MAX_PIECES:
                self.fail(f"segments[{i}]", f"the reference has more than {MAX_PIECES} pieces "
                          "(legs, holds, moves) by the end of this segment; expected fewer",
                          has_got=False)
            total_s += sum(p.duration_s for p in new)
            if not total_s <= MAX_MISSION_S:
                self.fail(f"segments[{i}]", f"the mission lasts {total_s:.6g} s by the end of "
                          f"this segment; expected at most {MAX_MISSION_S:g} s (the longest "
                          "tracking phase, docs/missions.md)", has_got=False)
            current = new[-1].end_pos
        path = PiecewisePath(pieces)
        seg_starts = []
        for p, t0 in zip(path.pieces, path.starts, strict=True):
            if p.segment == len(seg_starts):
                seg_starts.append(t0)
        arm_profile, arm_text = self.arm_profile(spec, path.duration_s)
        controller = self.controller(spec)
        start = np.array((*spec.takeoff.start_offset_m, spec.takeoff.altitude_m))
        samples = sample_path(path)
        self.check_finite(segments, path, samples)
        self.check_reference(spec, segments, path, samples, start)
        self.check_thrust(spec.safety, samples)
        plan = self.plan(spec, segments, path, samples, start, arm_profile, arm_text,
                         seg_starts)
        start.setflags(write=False)
        return Mission(
            name=spec.name or Path(self.source).stem, description=spec.description,
            source_file=self.source, start_pos_m=start, duration_s=path.duration_s,
            yaw_rad=spec.yaw_rad, loop_rate_hz=spec.loop_rate_hz, segments=tuple(segments),
            segment_starts_s=tuple(seg_starts), controller=controller, safety=spec.safety,
            takeoff=spec.takeoff, sim=spec.sim, arm=spec.arm, path=path,
            arm_profile=arm_profile, _plan=plan)

    # ----------------------------------------------------------------- sections
    def check_safety(self, spec: MissionFile) -> None:
        s, fence = spec.safety, spec.safety.geofence
        for shape, keys in GEOFENCE_KEYS.items():
            if shape == fence.shape:
                continue
            for k in keys:
                if self.given(k, "safety", "geofence"):
                    self.fail(f"safety.geofence.{k}", f"used only with shape '{shape}' "
                              f"(safety.geofence.shape is '{fence.shape}')", has_got=False)
        if fence.shape == "box":
            for k in ("min_m", "max_m"):
                if getattr(fence, k) is None:
                    self.fail(f"safety.geofence.{k}", "missing required key (shape 'box' needs "
                              "min_m and max_m, [x, y, z] from home)", has_got=False)
            for ax, (lo, hi) in enumerate(zip(fence.min_m, fence.max_m, strict=True)):
                if not lo < hi:
                    self.fail(f"safety.geofence.max_m[{ax}]", f"expected > min_m[{ax}] = {lo:g}",
                              hi)
            if fence.min_m[2] < 0.0:
                self.fail("safety.geofence.min_m[2]", "expected >= 0 m (the ground, where home "
                          "is): a fence below the ground is not a limit", fence.min_m[2])
        if not s.thrust_min_norm < s.thrust_max_norm:
            self.fail("safety.thrust_max_norm", f"expected > safety.thrust_min_norm = "
                      f"{s.thrust_min_norm:g}", s.thrust_max_norm)
        if s.link_lost_s < s.stale_telemetry_s:
            self.fail("safety.link_lost_s", f"expected >= safety.stale_telemetry_s = "
                      f"{s.stale_telemetry_s:g} s (telemetry goes stale before the link is lost)",
                      s.link_lost_s)
        two_periods = 2.0 / spec.loop_rate_hz
        if s.watchdog_timeout_s < two_periods:
            self.fail("safety.watchdog_timeout_s", f"expected >= 2 control periods "
                      f"({two_periods:.3g} s at loop_rate_hz = {spec.loop_rate_hz:g})",
                      s.watchdog_timeout_s)

    def controller(self, spec: MissionFile) -> ControllerChoice:
        from uam_offboard.control.config import gains_from_mapping

        c = spec.controller
        config = gains_from_mapping(c.name, dict(c.gains), file=self.file,
                                    prefix="controller.gains", lines=self.lines)
        return ControllerChoice(name=c.name, gains=dict(c.gains), config=config,
                                handover=c.handover, attitude_lead_s=c.attitude_lead_s)

    def arm_profile(self, spec: MissionFile, duration_s: float):
        arm = spec.arm
        for profile, keys in ARM_KEYS.items():
            if profile == arm.profile:
                continue
            for k in keys:
                if self.given(k, "arm"):
                    self.fail(f"arm.{k}", f"used only with profile '{profile}' "
                              f"(arm.profile is '{arm.profile}')", has_got=False)
        if arm.profile == "fixed":
            q = arm.angles_rad
            text = f"fixed at [{q[0]:g}, {q[1]:g}] rad"
            return PiecewisePath([HoldPiece(q, duration_s)], dim=2), text
        if arm.profile == "paper_swing":
            (a1, a2), (l1, l2), om = arm.amplitude_rad, arm.limits_rad, arm.omega_rad_s
            clips = a1 > l1 or a2 > l2
            text = (f"swing phi1 = {a1:g} sin({om:g} t) within +-{l1:.4g}, phi2 = {a2:g} "
                    f"cos({om:g} t) within +-{l2:.4g} rad"
                    + (" (joint rate steps at the clip points)" if clips else ""))
            return PaperSwing(arm.amplitude_rad, om, arm.limits_rad, duration_s), text
        # keyframes
        for k in ("times_s", "keyframes_rad"):
            if getattr(arm, k) is None:
                self.fail(f"arm.{k}", "missing required key (profile 'keyframes' needs "
                          "times_s and keyframes_rad)", has_got=False)
        times, frames = arm.times_s, arm.keyframes_rad
        if len(frames) != len(times):
            self.fail("arm.keyframes_rad", f"expected {len(times)} keyframes (one per "
                      "arm.times_s entry)", len(frames))
        for j, f in enumerate(frames):
            if len(f) != 2:
                self.fail(f"arm.keyframes_rad[{j}]", "expected a list of 2 joint angles "
                          "[phi1, phi2] [rad]", list(f))
        for j in range(1, len(times)):
            if not times[j] >= times[j - 1] + MIN_DURATION_S:
                self.fail(f"arm.times_s[{j}]", f"expected >= the previous time "
                          f"{times[j - 1]:g} s + {MIN_DURATION_S:g} s (increasing)", times[j])
        if times[-1] > duration_s + _LIMIT_TOL:
            self.fail(f"arm.times_s[{len(times) - 1}]", f"expected <= the mission's duration "
                      f"{duration_s:g} s", times[-1])
        pieces = []
        if times[0] > 0.0:
            pieces.append(HoldPiece(frames[0], times[0]))
        for j in range(1, len(times)):
            dt = times[j] - times[j - 1]
            if np.allclose(frames[j], frames[j - 1], atol=1e-12, rtol=0.0):
                pieces.append(HoldPiece(frames[j], dt))
            else:
                pieces.append(LinePiece(frames[j - 1], frames[j], MinJerk(dt)))
        if not pieces:
            pieces.append(HoldPiece(frames[0], duration_s))
        text = f"{len(times)} keyframes {times[0]:g}..{times[-1]:g} s (minimum-jerk)"
        return PiecewisePath(pieces, dim=2), text

    # ----------------------------------------------------------------- segments
    def segment_spec(self, i: int, raw: dict):
        key = f"segments[{i}]"
        kind = raw.get("type")
        if kind is not None and not isinstance(kind, str):
            self.fail(f"{key}.type", f"expected a segment name, one of "
                      f"{sorted(SEGMENT_TYPES)}", kind)
        if kind is None:
            self.fail(f"{key}.type", f"missing required key; expected one of "
                      f"{sorted(SEGMENT_TYPES)}", has_got=False)
        if kind not in SEGMENT_TYPES:
            self.fail(f"{key}.type", f"expected one of {sorted(SEGMENT_TYPES)}", kind)
        return from_mapping(SEGMENT_TYPES[kind], raw, file=self.file, prefix=key,
                            lines=self.lines)

    def points(self, key: str, values, at_least: int) -> list[np.ndarray]:
        if len(values) < at_least:
            self.fail(key, f"expected at least {at_least} point{'s' * (at_least > 1)} "
                      "[x, y, z] [m]", [list(v) for v in values])
        out = []
        for j, v in enumerate(values):
            if len(v) != 3:
                self.fail(f"{key}[{j}]", "expected a list of 3 numbers [x, y, z] [m]", list(v))
            out.append(np.array(v, dtype=float))
        return out

    def pace(self, i: int, seg, n_legs: int) -> str:
        """Check speed_m_s xor durations_s; return which one."""
        key = f"segments[{i}]"
        has_speed, has_dur = seg.speed_m_s is not None, seg.durations_s is not None
        if has_speed and has_dur:
            self.fail(f"{key}.durations_s", "give speed_m_s or durations_s, not both",
                      has_got=False)
        if not (has_speed or has_dur):
            self.fail(key, "missing required key: speed_m_s (cruise speed) or durations_s "
                      "(one per leg)", has_got=False)
        if has_dur:
            if self.given("accel_m_s2", "segments", i):
                self.fail(f"{key}.accel_m_s2", "used only with speed_m_s (durations_s legs "
                          "are minimum-jerk)", has_got=False)
            if len(seg.durations_s) != n_legs:
                self.fail(f"{key}.durations_s", f"expected {n_legs} durations (one per leg)",
                          list(seg.durations_s))
            return "durations"
        limit = self.max_speed_m_s
        if seg.speed_m_s > limit:
            self.fail(f"{key}.speed_m_s", f"expected <= safety.max_speed_m_s = {limit:g} m/s "
                      "(the mission's own limit)", seg.speed_m_s)
        return "speed"

    def leg(self, seg, mode: str, j: int, p0, p1, i: int) -> LinePiece:
        if mode == "speed":
            profile = SmoothTrapezoid.for_leg(float(np.linalg.norm(p1 - p0)), seg.speed_m_s,
                                              seg.accel_m_s2)
        else:
            profile = MinJerk(seg.durations_s[j % len(seg.durations_s)])
        return LinePiece(p0, p1, profile, segment=i)

    def compile_segment(self, i: int, seg, current: np.ndarray) -> list:
        key = f"segments[{i}]"
        for name in ("smoothing_s", "ramp_s"):
            value = getattr(seg, name, 0.0)
            if 0.0 < value < MIN_DURATION_S:
                self.fail(f"{key}.{name}", f"expected 0 (none) or >= {MIN_DURATION_S:g} s",
                          value)
        if isinstance(seg, HoldSpec):
            target = current if seg.position_m is None else np.array(seg.position_m)
            if seg.smoothing_s > seg.duration_s:
                self.fail(f"{key}.smoothing_s", f"expected <= duration_s = {seg.duration_s:g}"
                          " s", seg.smoothing_s)
            return self.step_to(current, target, seg.duration_s, seg.smoothing_s, i)

        if isinstance(seg, StepsSpec):
            sps = self.points(f"{key}.setpoints_m", seg.setpoints_m, 1)
            if len(seg.durations_s) != len(sps):
                self.fail(f"{key}.durations_s", f"expected {len(sps)} durations (one per "
                          "set-point)", list(seg.durations_s))
            out, prev = [], current
            for j, (sp, dur) in enumerate(zip(sps, seg.durations_s, strict=True)):
                if seg.smoothing_s > dur and np.linalg.norm(sp - prev) >= _SAME_POINT_M:
                    self.fail(f"{key}.smoothing_s", f"expected <= durations_s[{j}] = {dur:g} s "
                              f"(the move to setpoints_m[{j}] must end before the next step)",
                              seg.smoothing_s)
                out.extend(self.step_to(prev, sp, dur, seg.smoothing_s, i))
                prev = sp
            return out

        if isinstance(seg, WaypointsSpec):
            verts = self.points(f"{key}.vertices_m", seg.vertices_m, 1)
            mode = self.pace(i, seg, len(verts))
            out, prev = [], current
            for j, v in enumerate(verts):
                if np.linalg.norm(v - prev) < _SAME_POINT_M:
                    what = "the previous vertex" if j else "where the segment starts " \
                        f"({_vec(prev)} m from the start point)"
                    self.fail(f"{key}.vertices_m[{j}]", f"zero-length leg: this point repeats "
                              f"{what}; expected a different point", list(seg.vertices_m[j]))
                out.append(self.leg(seg, mode, j, prev, v, i))
                prev = v
            return out

        if isinstance(seg, PolygonSpec):
            verts = self.points(f"{key}.vertices_m", seg.vertices_m, 3)
            n = len(verts)
            rel = np.array(verts) - verts[0]
            sv = np.linalg.svd(rel, compute_uv=False)
            if sv.size < 2 or sv[1] < 1e-6 * max(sv[0], 1.0):
                self.fail(f"{key}.vertices_m", "the vertices are collinear; expected a "
                          "polygon (>= 3 corners not on one line)", has_got=False)
            for j in range(n):
                if np.linalg.norm(verts[(j + 1) % n] - verts[j]) < _SAME_POINT_M:
                    k = (j + 1) % n
                    self.fail(f"{key}.vertices_m[{k}]", f"zero-length side: this vertex repeats "
                              f"vertices_m[{j}]; expected a different point",
                              list(seg.vertices_m[k]))
            mode = self.pace(i, seg, n)
            if seg.laps * n + 1 > MAX_PIECES:
                self.fail(f"{key}.laps", f"{seg.laps} laps of {n} sides is more than "
                          f"{MAX_PIECES} legs; expected fewer", seg.laps)
            out = []
            if np.linalg.norm(verts[0] - current) >= _SAME_POINT_M:
                if mode == "durations":
                    self.fail(f"{key}.vertices_m[0]", f"with durations_s the polygon must start "
                              f"where the previous segment ends ({_vec(current)} m from the "
                              f"start point); use speed_m_s for an entry leg",
                              list(seg.vertices_m[0]))
                out.append(self.leg(seg, mode, 0, current, verts[0], i))
            for _lap in range(seg.laps):
                for j in range(n):
                    out.append(self.leg(seg, mode, j, verts[j], verts[(j + 1) % n], i))
            return out

        if isinstance(seg, SpiralSpec):
            if 2.0 * seg.ramp_s > seg.duration_s:
                self.fail(f"{key}.ramp_s", f"expected <= duration_s / 2 = "
                          f"{seg.duration_s / 2:g} s (a ramp at each end)", seg.ramp_s)
            if seg.omega_rad_s == 0.0 and seg.climb_m_s == 0.0:
                self.fail(key, "the spiral does not move: expected omega_rad_s or climb_m_s "
                          "!= 0", has_got=False)
            if seg.center_m is None:
                ph = seg.phase_rad
                center = current - seg.radius_m * np.array((math.sin(ph), math.cos(ph), 0.0))
            else:
                center = np.array(seg.center_m)
            return [SpiralPiece(center, seg.radius_m, seg.omega_rad_s, seg.climb_m_s,
                                seg.phase_rad, seg.duration_s, seg.ramp_s, segment=i)]
        raise TypeError(f"no compiler for segment spec {type(seg).__name__}")

    def step_to(self, prev, target, duration_s: float, smoothing_s: float, i: int) -> list:
        """Set-point ``target`` held for ``duration_s``, reached from ``prev`` by a step or,
        with smoothing_s > 0, by a minimum-jerk move of that duration."""
        if smoothing_s > 0.0 and np.linalg.norm(target - prev) >= _SAME_POINT_M:
            out = [LinePiece(prev, target, MinJerk(smoothing_s), segment=i)]
            if duration_s > smoothing_s:
                out.append(HoldPiece(target, duration_s - smoothing_s, segment=i))
            return out
        return [HoldPiece(target, duration_s, segment=i)]

    # ----------------------------------------------------------------- content checks
    def pace_key(self, i: int, seg) -> str:
        key = f"segments[{i}]"
        if isinstance(seg, (WaypointsSpec, PolygonSpec)):
            return f"{key}.speed_m_s" if seg.speed_m_s is not None else f"{key}.durations_s"
        if isinstance(seg, (StepsSpec, HoldSpec)):
            return f"{key}.smoothing_s"
        return key

    def check_finite(self, segments, path, samples) -> None:
        """The last line of defence behind the ranges: a reference that overflowed (inf/NaN
        from extreme but individually valid numbers) is refused, naming its segment."""
        bad = ~(np.isfinite(samples.pos_m).all(axis=1) & np.isfinite(samples.vel_m_s).all(axis=1)
                & np.isfinite(samples.acc_m_s2).all(axis=1))
        if np.any(bad):
            k = int(np.argmax(bad))
            i = int(path.pieces[samples.piece[k]].segment)
            self.fail(f"segments[{i}]", f"the reference is not finite at t = "
                      f"{samples.t_s[k]:.6g} s (numbers too large or too small to fly); "
                      "expected moderate distances, speeds and durations", has_got=False)

    def check_thrust(self, s, samples) -> None:
        """Thrust limits against the vehicle (rule in mission/vehicle.py, docs/missions.md)."""
        v = self.vehicle
        model = v.thrust
        g = model.gravity_m_s2
        force = samples.acc_m_s2 + np.array((0.0, 0.0, g))    # specific thrust [m/s^2]
        need = np.linalg.norm(force, axis=1)
        mass = model.mass_kg
        ceiling_norm = min(s.thrust_max_norm, v.max_thrust_norm)
        ceiling_n = model.thrust_n(ceiling_norm)
        need_n = (1.0 + THRUST_MARGIN) * mass * float(need.max())
        if ceiling_n < need_n:
            capped = (f" (capped by the vehicle's own {v.max_thrust_norm:g})"
                      if v.max_thrust_norm < s.thrust_max_norm else "")
            need_norm = model.thrust_norm(need_n)
            fix = (f"expected >= {need_norm:.3g}" if need_n <= model.thrust_n(v.max_thrust_norm)
                   else "the vehicle cannot give it at all")
            self.fail("safety.thrust_max_norm", f"the thrust ceiling {ceiling_norm:g}"
                      f"{capped} gives {ceiling_n:.3g} N but holding {mass:g} kg on this "
                      f"reference needs {need_n:.3g} N ({mass:g} kg x peak "
                      f"{float(need.max()):.3g} m/s^2 x (1 + {THRUST_MARGIN:g} margin); "
                      f"{v.source}); {fix}", s.thrust_max_norm)
        floor_n = model.thrust_n(s.thrust_min_norm)
        low_n = (1.0 - THRUST_MARGIN) * mass * float(need.min())
        if floor_n > low_n:
            self.fail("safety.thrust_min_norm", f"the thrust floor {s.thrust_min_norm:g} gives "
                      f"{floor_n:.3g} N, more than {low_n:.3g} N ({mass:g} kg x lowest "
                      f"{float(need.min()):.3g} m/s^2 x (1 - {THRUST_MARGIN:g} margin); "
                      f"{v.source}): the vehicle could not descend; expected <= "
                      f"{model.thrust_norm(low_n):.3g}", s.thrust_min_norm)

    def check_reference(self, spec: MissionFile, segments, path, samples, start) -> None:
        s = spec.safety
        fence = s.geofence
        if not fence.contains(start):
            self.fail("takeoff.altitude_m", f"the start point {_vec(start)} m from home is "
                      f"outside the geofence ({fence.describe()})", spec.takeoff.altitude_m)
        if start[2] < s.min_altitude_m:
            self.fail("takeoff.altitude_m", f"expected >= safety.min_altitude_m = "
                      f"{s.min_altitude_m:g} m", spec.takeoff.altitude_m)
        seg_of = np.array([p.segment for p in path.pieces])[samples.piece]
        speed = np.linalg.norm(samples.vel_m_s, axis=1)
        tilt = tilt_needed_deg(samples.acc_m_s2)
        pos = samples.pos_m + start
        bounds = _segment_bounds(seg_of, len(segments))
        for i, seg in enumerate(segments):
            a, b = bounds[i], bounds[i + 1]
            if a == b:
                continue
            k = a + int(np.argmax(speed[a:b]))
            if speed[k] > s.max_speed_m_s * (1 + _LIMIT_TOL):
                key = self.pace_key(i, seg)
                got = getattr(seg, key.rsplit(".", 1)[1], None) if "." in key else None
                self.fail(key, f"the reference needs {speed[k]:.3f} m/s at t = "
                          f"{samples.t_s[k]:.2f} s; expected <= safety.max_speed_m_s = "
                          f"{s.max_speed_m_s:g} m/s", _jsonable(got), has_got=got is not None)
            k = a + int(np.argmax(tilt[a:b]))
            if tilt[k] > s.max_tilt_deg * (1 + _LIMIT_TOL):
                key = self.pace_key(i, seg)
                got = getattr(seg, key.rsplit(".", 1)[1], None) if "." in key else None
                self.fail(key, f"the reference needs a tilt of {tilt[k]:.1f} deg at t = "
                          f"{samples.t_s[k]:.2f} s; expected <= safety.max_tilt_deg = "
                          f"{s.max_tilt_deg:g} deg (move more gently)", _jsonable(got),
                          has_got=got is not None)
        if fence.shape == "box":
            outside = np.any((pos < np.array(fence.min_m)) | (pos > np.array(fence.max_m)), axis=1)
        else:
            outside = ((np.hypot(pos[:, 0], pos[:, 1]) > fence.radius_m)
                       | (pos[:, 2] > fence.max_altitude_m))
        if np.any(outside):
            k = int(np.argmax(outside))
            self.fail(f"segments[{seg_of[k]}]", f"the reference leaves the geofence "
                      f"({fence.describe()}) at t = {samples.t_s[k]:.2f} s, at {_vec(pos[k])} m "
                      "from home; expected it to stay inside", has_got=False)
        k = int(np.argmin(pos[:, 2]))
        if pos[k, 2] < s.min_altitude_m - 1e-9:   # the lowest point of the reference
            self.fail(f"segments[{seg_of[k]}]", f"the reference goes down to "
                      f"{pos[k, 2]:.2f} m above home at t = {samples.t_s[k]:.2f} s; expected "
                      f">= safety.min_altitude_m = {s.min_altitude_m:g} m", has_got=False)

    # ----------------------------------------------------------------- plan
    def plan(self, spec: MissionFile, segments, path, samples, start, arm_profile, arm_text,
             seg_starts) -> Plan:
        seg_of_piece = np.array([p.segment for p in path.pieces])
        seg_of = seg_of_piece[samples.piece]
        P, V, A = samples.pos_m, samples.vel_m_s, samples.acc_m_s2
        # path length: speed integrated (trapezoid) inside each piece, plus every jump between
        # pieces (and from the start point into the first one)
        speed = np.linalg.norm(V, axis=1)
        same = samples.piece[1:] == samples.piece[:-1]
        chord = np.linalg.norm(np.diff(P, axis=0), axis=1)
        arc = 0.5 * (speed[1:] + speed[:-1]) * np.diff(samples.t_s)
        steps = np.concatenate(([np.linalg.norm(P[0])], np.where(same, arc, chord)))
        accn = np.linalg.norm(A, axis=1)
        tilt = tilt_needed_deg(A)
        seg_plans = []
        ends = list(seg_starts[1:]) + [path.duration_s]
        bounds = _segment_bounds(seg_of, len(segments))
        for i, seg in enumerate(segments):
            m = slice(bounds[i], bounds[i + 1])
            seg_plans.append(SegmentPlan(
                index=i, type=seg.type, start_s=float(seg_starts[i]), end_s=float(ends[i]),
                path_length_m=float(steps[m].sum()), peak_speed_m_s=float(speed[m].max()),
                peak_acc_m_s2=float(accn[m].max()), peak_tilt_deg=float(tilt[m].max()),
                detail=_detail(seg, path, i)))
        q, qd, _ = arm_profile.many(samples.t_s)
        home = P + start
        safety = dataclasses.asdict(spec.safety)
        safety["geofence"] = spec.safety.geofence.describe()
        return Plan(
            name=spec.name or Path(self.source).stem, source_file=self.source,
            description=spec.description, duration_s=float(path.duration_s),
            path_length_m=float(steps.sum()), peak_speed_m_s=float(speed.max()),
            peak_acc_m_s2=float(accn.max()), peak_jerk_m_s3=float(samples.jerk_m_s3.max()),
            peak_tilt_deg=float(tilt.max()), start_pos_m=tuple(float(x) for x in start),
            altitude_range_m=(float(home[:, 2].min()), float(home[:, 2].max())),
            max_distance_from_home_m=float(np.hypot(home[:, 0], home[:, 1]).max()),
            peak_arm_rate_rad_s=float(np.abs(qd).max()), arm=arm_text,
            segments=tuple(seg_plans), discontinuities=tuple(_jumps(path, segments)),
            controller=spec.controller.name, gains=_jsonable(dict(spec.controller.gains)),
            loop_rate_hz=spec.loop_rate_hz, safety=safety,
            takeoff=dataclasses.asdict(spec.takeoff), sim=dataclasses.asdict(spec.sim))


def _segment_bounds(seg_of: np.ndarray, n: int) -> np.ndarray:
    """Sample index ranges of each segment: segment i is samples[b[i]:b[i + 1]] (the samples
    are in time order, so every segment's are contiguous); O(N) for any number of segments."""
    return np.searchsorted(seg_of, np.arange(n + 1), side="left")


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _detail(seg, path, i: int) -> str:
    if isinstance(seg, HoldSpec):
        txt = f"{seg.duration_s:g} s"
        if seg.position_m is not None:
            txt += f" at {list(seg.position_m)} m"
            if seg.smoothing_s:
                txt += f", reached in {seg.smoothing_s:g} s (minimum-jerk)"
        return txt
    if isinstance(seg, StepsSpec):
        how = (f"smoothed: {seg.smoothing_s:g} s minimum-jerk moves" if seg.smoothing_s
               else "true steps")
        return f"{len(seg.setpoints_m)} set-points, {how}"
    if isinstance(seg, (WaypointsSpec, PolygonSpec)):
        pace = (f"{seg.speed_m_s:g} m/s cruise, ramps <= {seg.accel_m_s2:g} m/s^2"
                if seg.speed_m_s is not None else "durations_s, minimum-jerk legs")
        if isinstance(seg, PolygonSpec):
            verts = np.array(seg.vertices_m)
            perim = float(np.linalg.norm(np.roll(verts, -1, axis=0) - verts, axis=1).sum())
            return (f"{len(verts)} sides x {seg.laps} lap{'s' * (seg.laps > 1)}, perimeter "
                    f"{perim:.3f} m, {pace}")
        return f"{len(seg.vertices_m)} legs, {pace}"
    if isinstance(seg, SpiralSpec):
        ramp = f", {seg.ramp_s:g} s ramps" if seg.ramp_s else ", no ramps (starts moving)"
        return (f"r {seg.radius_m:g} m, omega {seg.omega_rad_s:g} rad/s, climb "
                f"{seg.climb_m_s:g} m/s{ramp}")
    return ""


def _jumps(path, segments) -> list[str]:
    """Where position, velocity or acceleration of the reference step."""
    out = []
    zero = np.zeros(3)
    states = [(p.at(0.0), p.at(p.duration_s)) for p in path.pieces]
    prev_end, prev_t = (zero, zero, zero), 0.0
    for k, (piece, t0) in enumerate(zip(path.pieces, path.starts, strict=True)):
        start_state = states[k][0]
        _report(out, t0, piece.segment, segments, prev_end, start_state)
        prev_end = states[k][1]
        prev_t = t0 + piece.duration_s
    _report(out, prev_t, path.pieces[-1].segment, segments, prev_end,
            (prev_end[0], zero, zero), at_end=True)
    return out


def _report(out, t, seg_index, segments, before, after, at_end=False) -> None:
    names = ("position", "velocity", "acceleration")
    units = ("m", "m/s", "m/s^2")
    what = []
    for name, unit, b, a in zip(names, units, before, after, strict=True):
        d = float(np.linalg.norm(np.asarray(a) - np.asarray(b)))
        if d > _JUMP_TOL:
            what.append(f"{name} steps by {d:.3g} {unit}")
    if what:
        where = "at the end, " if at_end else ""
        out.append(f"t = {t:.2f} s ({where}segments[{seg_index}] "
                   f"{segments[seg_index].type}): {', '.join(what)}")
