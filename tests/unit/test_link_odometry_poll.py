"""ODOMETRY polled at the snapshot (TelemetryCache.use_odometry_poll): a sample the poll finds
new is stored once, with the midpoint of the previous poll and this one as its receive time;
a poll finding nothing new changes nothing but the ages; the velocity in body FRD is rotated
as on the callback path; the first poll takes its own time."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from uam_offboard.link.odometry import rotate_frd_to_ned
from uam_offboard.link.telemetry import TelemetryCache


def _sample(k: float, q=(1.0, 0.0, 0.0, 0.0)):
    return NS(position_body=NS(x_m=k, y_m=2 * k, z_m=-k),
              velocity_body=NS(x_m_s=0.1 * k, y_m_s=0.2, z_m_s=-0.3),
              q=NS(w=q[0], x=q[1], y=q[2], z=q[3]),
              angular_velocity_body=NS(roll_rad_s=0.01, pitch_rad_s=0.02, yaw_rad_s=k))


class FakePoller:
    def __init__(self):
        self.next = None
        self.polls = 0

    def poll(self):
        self.polls += 1
        o, self.next = self.next, None
        return o


def _cache(now, *, velocity_ned=True):
    c = TelemetryCache(clock=lambda: now[0])
    c.use_odometry(velocity_ned=velocity_ned)
    p = FakePoller()
    c.use_odometry_poll(p)
    return c, p


def test_a_new_sample_is_stored_once_at_the_midpoint_of_the_two_polls():
    now = [10.0]
    c, p = _cache(now)
    p.next = _sample(1.0)
    s = c.snapshot(now_s=10.0)                   # the first poll: its own time
    assert s.pos_ned_m.tolist() == [1.0, 2.0, -1.0] and s.age_posvel_s == 0.0
    seq = s.posvel_seq
    s = c.snapshot(now_s=10.004)                 # nothing new: only older
    assert s.posvel_seq == seq and s.age_posvel_s == pytest.approx(0.004)
    p.next = _sample(2.0)
    s = c.snapshot(now_s=10.008)                 # came within (10.004, 10.008]
    assert s.posvel_seq == seq + 1 and s.pos_ned_m.tolist() == [2.0, 4.0, -2.0]
    assert s.age_posvel_s == pytest.approx(0.002) and s.age_attitude_s == s.age_posvel_s
    assert s.omega_frd_rad_s.tolist() == [0.01, 0.02, 2.0]
    assert c.last_rx_s == pytest.approx(10.006) and c.state_source == "ODOMETRY"
    assert p.polls == 3


def test_after_a_gap_the_midpoint_is_of_the_last_poll_not_the_last_sample():
    now = [0.0]
    c, p = _cache(now)
    p.next = _sample(1.0)
    c.snapshot(now_s=1.0)
    for k in range(1, 50):                       # 49 polls, nothing new (0.2 s)
        s = c.snapshot(now_s=1.0 + 0.004 * k)
    assert s.age_posvel_s == pytest.approx(0.196)
    p.next = _sample(3.0)
    s = c.snapshot(now_s=1.2)
    assert s.age_posvel_s == pytest.approx(0.002)


def test_body_frame_velocity_is_rotated_as_on_the_callback_path():
    now = [0.0]
    c, p = _cache(now, velocity_ned=False)
    q = (0.8660254037844387, 0.0, 0.0, 0.5)      # 60 deg yaw
    p.next = _sample(1.0, q)
    s = c.snapshot(now_s=1.0)
    assert s.vel_ned_m_s.tolist() == list(rotate_frd_to_ned(*q, 0.1, 0.2, -0.3))
    ref = TelemetryCache(clock=lambda: 1.0)
    ref.use_odometry(velocity_ned=False)
    ref.on_odometry(_sample(1.0, q))
    assert ref.snapshot(now_s=1.0).vel_ned_m_s.tolist() == s.vel_ned_m_s.tolist()
