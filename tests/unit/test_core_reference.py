"""The compiled r(t) (mission/trajectory.py ``path_table`` + ``path_at_into``,
mission/mission.py ``reference_into`` / ``position_at``) against ``Mission.reference``: the
same numbers to the last bit (int64 views: signed zeros and NaN included), for every
shipped mission and for missions that use every piece kind (waypoints with durations:
minimum-jerk lines; with a speed: smooth trapezoids; steps with smoothing; a spiral with and
without ramps; the arm fixed, swinging with clips, on keyframes); at dense times, at every
piece boundary and one ulp either side, before the start, after the end, -0.0 and NaN.
A path with a piece the tables do not know has no table (the Python path flies it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from uam_offboard.control.layout import N_REF, pack_reference
from uam_offboard.mission import load_mission
from uam_offboard.mission.mission import position_at, reference_into
from uam_offboard.mission.trajectory import PiecewisePath, path_table

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))


def _variant(tmp_path: Path, name: str, segments, arm) -> Path:
    data = yaml.safe_load((ROOT / "missions" / "polygon_1m8.yaml").read_text())
    data.update(name=name, segments=segments, arm=arm)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


VARIANTS = {
    "waypoints_durations_keyframes": (
        [{"type": "hold", "duration_s": 1.0},
         {"type": "waypoints", "vertices_m": [[0.4, 0.1, 0.2], [0.1, -0.3, 0.1]],
          "durations_s": [2.0, 1.5]}],
        {"profile": "keyframes", "times_s": [0.5, 1.5, 3.0, 4.0],
         "keyframes_rad": [[0.0, 0.0], [0.4, -0.2], [0.4, -0.2], [-0.3, 0.1]]}),
    "waypoints_speed_swing_clipped": (
        [{"type": "waypoints", "vertices_m": [[0.6, 0, 0], [0.6, 0.05, 0]],
          "speed_m_s": 0.3, "accel_m_s2": 0.4},
         {"type": "steps", "setpoints_m": [[0.2, 0.2, 0.1], [0, 0, 0]],
          "durations_s": [2.0, 2.2], "smoothing_s": 1.5}],
        {"profile": "paper_swing", "amplitude_rad": [1.2, 0.8], "omega_rad_s": 1.3,
         "limits_rad": [0.9, 0.5]}),
    "spiral_ramped_and_not": (
        [{"type": "spiral", "duration_s": 6.0, "radius_m": 0.3, "omega_rad_s": -1.5,
          "climb_m_s": 0.1, "phase_rad": 0.7, "ramp_s": 1.5},
         {"type": "spiral", "duration_s": 3.0, "radius_m": 0.2, "omega_rad_s": 2.0,
          "climb_m_s": -0.05}],
        {"profile": "fixed", "angles_rad": [0.2, -0.1]}),
}


def _missions(tmp_path):
    out = [load_mission(p) for p in MISSIONS]
    for name, (segs, arm) in VARIANTS.items():
        out.append(load_mission(_variant(tmp_path, name, segs, arm)))
    return out


def _times(m) -> np.ndarray:
    starts = np.concatenate((np.asarray(m.path.starts), [m.path.duration_s, 0.0]))
    arm = m.arm_profile
    if isinstance(arm, PiecewisePath):
        starts = np.concatenate((starts, arm.starts, [arm.duration_s]))
    t = np.concatenate((np.linspace(-0.5, m.duration_s + 0.5, 3001), starts,
                        np.nextafter(starts, np.inf), np.nextafter(starts, -np.inf),
                        [-0.0, -1e-300, np.nan, 1e9, -1e9]))
    return t


def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.int64)


def test_every_shipped_and_variant_mission_has_a_table(tmp_path):
    for m in _missions(tmp_path):
        assert m.reference_table() is not None, m.name
        assert m.reference_table() is m.reference_table()          # built once


def test_compiled_reference_is_mission_reference_to_the_last_bit(tmp_path):
    rv, p, scratch = np.empty(N_REF), np.empty(3), np.empty(6)
    for m in _missions(tmp_path):
        hdr, tab = m.reference_table()
        for t in _times(m):
            t = float(t)
            want = pack_reference(m.reference(t))
            reference_into(t, hdr, tab, rv)
            assert np.array_equal(_bits(rv), _bits(want)), (m.name, t, rv - want)
            position_at(t, hdr, tab, p, scratch)
            assert np.array_equal(_bits(p), _bits(want[0:3])), (m.name, t)


def test_a_piece_the_tables_do_not_know_gives_no_table(tmp_path):
    class Odd:                                   # a piece type of someone else's
        duration_s, start_pos, end_pos = 1.0, np.zeros(3), np.zeros(3)

        def at(self, tau):
            return np.zeros(3), np.zeros(3), np.zeros(3)

    assert path_table(PiecewisePath([Odd()])) is None
    assert path_table(object()) is None
    m = load_mission(MISSIONS[0])
    object.__setattr__(m, "path", PiecewisePath([Odd()]))
    m.__dict__.pop("_reference_table", None)
    assert m.reference_table() is None


@pytest.mark.parametrize("dim_bad", [1, 4])
def test_a_path_of_another_dimension_gives_no_table(dim_bad):
    from uam_offboard.mission.trajectory import HoldPiece
    assert path_table(PiecewisePath([HoldPiece(np.zeros(dim_bad), 1.0)], dim=dim_bad)) is None
