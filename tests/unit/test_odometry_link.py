"""Flying on ODOMETRY (issue 14 item 6, round 4): the verdict on the vehicle's frames, the
body-to-NED rotation, the cache's one-sample snapshot (one receive time, one sequence number
for position, velocity, attitude and rates), the requests, and the sim's ODOMETRY as PX4
sends it. Real MAVSDK against the sim: tests/integration/test_link_odometry.py."""

from __future__ import annotations

import json
import math
import os
from types import SimpleNamespace as NS

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.link.odometry import (  # noqa: E402
    CROSSCHECK_ATT_DEG,
    CROSSCHECK_POS_M,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    PROBE_SAMPLES,
    odometry_verdict,
    rotate_frd_to_ned,
)
from uam_offboard.link.streams import (  # noqa: E402
    FALLBACK_HZ,
    MSG_ODOMETRY,
    odometry_request,
    stream_requests,
)
from uam_offboard.link.telemetry import TelemetryCache  # noqa: E402
from uam_offboard.rotations import euler_zyx_to_quat, quat_to_R  # noqa: E402


class Clock:
    def __init__(self):
        self.t = 50.0

    def __call__(self):
        return self.t


def _q(roll, pitch, yaw):
    return [float(c) for c in euler_zyx_to_quat(roll, pitch, yaw)]


# ------------------------------------------------------------------ the rotation
def test_rotation_is_the_quaternions_matrix_applied_to_the_body_vector():
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        got = rotate_frd_to_ned(*q.tolist(), *v.tolist())
        assert got == pytest.approx(quat_to_R(q) @ v, abs=1e-12)


def test_rotation_signs_yaw_90_forward_is_east_and_pitch_up_forward_climbs():
    assert rotate_frd_to_ned(*_q(0.0, 0.0, math.pi / 2), 1.0, 0.0, 0.0) == pytest.approx(
        (0.0, 1.0, 0.0), abs=1e-12)
    # nose up 90 deg: body forward points up (NED -z)
    assert rotate_frd_to_ned(*_q(0.0, math.pi / 2, 0.0), 1.0, 0.0, 0.0) == pytest.approx(
        (0.0, 0.0, -1.0), abs=1e-12)


# ------------------------------------------------------------------ the verdict
def _fields(*, frame=MAV_FRAME_LOCAL_NED, child=MAV_FRAME_LOCAL_NED, est=8, reset=0,
            pos=(1.0, 2.0, -3.0), q=(1.0, 0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
            rates=(0.0, 0.0, 0.0)):
    return {"frame_id": frame, "child_frame_id": child, "estimator_type": est,
            "reset_counter": reset, "x": pos[0], "y": pos[1], "z": pos[2], "q": list(q),
            "vx": vel[0], "vy": vel[1], "vz": vel[2], "rollspeed": rates[0],
            "pitchspeed": rates[1], "yawspeed": rates[2]}


def _samples(n=PROBE_SAMPLES, pv=(1.0, 2.0, -3.0, 0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
             **kw):
    return [(_fields(**kw), pv, quat) for _ in range(n)]


def test_px4_frames_are_usable_with_ned_velocity():
    v = odometry_verdict(_samples())
    assert v.usable and v.velocity_ned
    assert v.why == "pose MAV_FRAME_LOCAL_NED, velocity MAV_FRAME_LOCAL_NED"


def test_px4_1_13_body_velocity_is_usable_and_marked_for_rotation():
    q = _q(0.0, 0.0, math.pi / 2)
    # 1 m/s north in NED is 1 m/s to the left (-y) in the body when facing east
    v = odometry_verdict(_samples(child=MAV_FRAME_BODY_FRD, q=q, quat=q, vel=(0.0, -1.0, 0.0),
                                  pv=(1.0, 2.0, -3.0, 1.0, 0.0, 0.0)))
    assert v.usable and not v.velocity_ned


def test_a_body_velocity_labelled_ned_fails_the_cross_check():
    q = _q(0.0, 0.0, math.pi / 2)
    v = odometry_verdict(_samples(child=MAV_FRAME_LOCAL_NED, q=q, quat=q,
                                  vel=(0.0, -1.0, 0.0), pv=(1.0, 2.0, -3.0, 1.0, 0.0, 0.0)))
    assert not v.usable and v.why.startswith("its velocity differs")


@pytest.mark.parametrize("kw, why", [
    ({"frame": MAV_FRAME_LOCAL_FRD, "child": MAV_FRAME_LOCAL_FRD},
     "pose in MAV_FRAME_LOCAL_FRD: no heading reference"),
    ({"frame": 18}, "pose in MAV_FRAME_ESTIM_NED, not MAV_FRAME_LOCAL_NED"),
    ({"child": MAV_FRAME_LOCAL_FRD}, "velocity in MAV_FRAME_LOCAL_FRD"),
    ({"est": 2}, "estimator VISION, not the autopilot's"),
])
def test_frames_and_estimators_it_cannot_use(kw, why):
    v = odometry_verdict(_samples(**kw))
    assert not v.usable and v.why == why


def test_a_reset_during_the_check_is_not_switched_on():
    s = _samples()
    s[-1][0]["reset_counter"] = 1
    v = odometry_verdict(s)
    assert not v.usable and v.why == "estimate reset during the check (reset_counter 0 -> 1)"


def test_none_or_too_few_messages():
    assert odometry_verdict([]).why == "none arrived within 2 s"
    assert odometry_verdict(_samples(3)).why == f"3 of {PROBE_SAMPLES} messages within 2 s"


def test_non_finite_values_and_unreadable_messages():
    assert odometry_verdict(_samples(pos=(None, 0.0, 0.0))).why == "non-finite or non-unit values"
    assert odometry_verdict(_samples(q=(0.5, 0.0, 0.0, 0.0))).why == \
        "non-finite or non-unit values"
    bad = _samples()
    del bad[0][0]["vx"]
    assert odometry_verdict(bad).why == "unreadable message"


def test_cross_check_position_and_attitude_limits():
    off = CROSSCHECK_POS_M * 1.2
    v = odometry_verdict(_samples(pv=(1.0 + off, 2.0, -3.0, 0.0, 0.0, 0.0)))
    assert not v.usable and v.why.startswith("its position differs")
    v = odometry_verdict(_samples(pv=(1.0 + 0.8 * CROSSCHECK_POS_M, 2.0, -3.0, 0, 0, 0)))
    assert v.usable
    yaw = math.radians(CROSSCHECK_ATT_DEG * 1.5)
    v = odometry_verdict(_samples(quat=tuple(_q(0.0, 0.0, yaw))))
    assert not v.usable and v.why.startswith("its attitude differs")
    v = odometry_verdict(_samples(pv=None, quat=None))
    assert not v.usable and v.why.startswith("no LOCAL_POSITION_NED")


def test_the_median_tolerates_a_few_noisy_samples():
    s = _samples()
    for i in range(3):
        s[i] = (s[i][0], (9.0, 9.0, 9.0, 5.0, 5.0, 5.0), s[i][2])
    assert odometry_verdict(s).usable


# ------------------------------------------------------------------ the requests
def test_requests_on_odometry_and_without():
    assert odometry_request(250.0).msg_id == MSG_ODOMETRY
    assert odometry_request(250.0).rate_hz == 250.0
    on = {r.name: r.rate_hz for r in stream_requests(250.0, odometry=True)}
    assert on == {"LOCAL_POSITION_NED": FALLBACK_HZ, "ATTITUDE_QUATERNION": FALLBACK_HZ,
                  "ATTITUDE": 5.0}
    off = {r.name: r.rate_hz for r in stream_requests(250.0)}
    assert off == {"LOCAL_POSITION_NED": 250.0, "ATTITUDE_QUATERNION": 250.0, "ATTITUDE": 5.0}
    assert {r.name: r.rate_hz for r in stream_requests(4.0, odometry=True)}[
        "LOCAL_POSITION_NED"] == 4.0          # never faster than the loop


# ------------------------------------------------------------------ the cache
def _odo(pos=(1.0, 2.0, -3.0), q=(1.0, 0.0, 0.0, 0.0), vel=(0.1, 0.2, 0.3),
         rates=(0.01, 0.02, 0.03)):
    return NS(time_usec=1, position_body=NS(x_m=pos[0], y_m=pos[1], z_m=pos[2]),
              q=NS(w=q[0], x=q[1], y=q[2], z=q[3]),
              velocity_body=NS(x_m_s=vel[0], y_m_s=vel[1], z_m_s=vel[2]),
              angular_velocity_body=NS(roll_rad_s=rates[0], pitch_rad_s=rates[1],
                                       yaw_rad_s=rates[2]))


def _two_messages(c: TelemetryCache):
    c.on_position_velocity_ned(NS(position=NS(north_m=9.0, east_m=9.0, down_m=9.0),
                                  velocity=NS(north_m_s=9.0, east_m_s=9.0, down_m_s=9.0)))
    c.on_attitude_quaternion(NS(w=0.0, x=1.0, y=0.0, z=0.0))
    c.on_angular_velocity_body(NS(roll_rad_s=9.0, pitch_rad_s=9.0, yaw_rad_s=9.0))


def test_without_the_switch_odometry_changes_nothing():
    clk = Clock()
    c = TelemetryCache(clk)
    _two_messages(c)
    c.on_odometry(_odo())
    s = c.snapshot()
    assert s.pos_ned_m.tolist() == [9.0, 9.0, 9.0] and s.posvel_seq == 1
    assert c.state_source == "LOCAL_POSITION_NED+ATTITUDE_QUATERNION"


def test_on_odometry_one_sample_one_time_one_sequence_number():
    clk = Clock()
    c = TelemetryCache(clk)
    for _ in range(3):
        _two_messages(c)
    before = c.snapshot()
    c.use_odometry()
    s = c.snapshot()                       # no ODOMETRY yet: still the two messages
    assert s.pos_ned_m.tolist() == [9.0, 9.0, 9.0] and s.posvel_seq == 3
    clk.t = 51.0
    c.on_odometry(_odo())
    clk.t = 51.004
    _two_messages(c)                       # a later low-rate sample does not override it
    clk.t = 51.01
    s = c.snapshot()
    assert c.state_source == "ODOMETRY"
    assert s.pos_ned_m.tolist() == [1.0, 2.0, -3.0]
    assert s.vel_ned_m_s.tolist() == [0.1, 0.2, 0.3]
    assert s.q_ned.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert s.omega_frd_rad_s.tolist() == [0.01, 0.02, 0.03]
    assert s.age_posvel_s == s.age_attitude_s == s.age_rates_s == pytest.approx(0.01)
    assert s.posvel_rx_s == 51.0
    # the error sample's "new position sample" test: the number moved on, past the old one
    assert s.posvel_seq == s.attitude_seq and s.posvel_seq > before.posvel_seq
    seq = s.posvel_seq
    assert c.snapshot().posvel_seq == seq            # no new sample, same number
    c.on_odometry(_odo(pos=(1.5, 2.0, -3.0)))
    s = c.snapshot()
    assert s.posvel_seq == seq + 1 and s.pos_ned_m[0] == 1.5 and s.posvel_rx_s == 51.01


def test_stale_odometry_is_stale_even_with_fresh_fallback_messages():
    # no silent switch in flight: the staleness rules (hold, then land) apply to ODOMETRY
    clk = Clock()
    c = TelemetryCache(clk)
    c.use_odometry()
    c.on_odometry(_odo())
    clk.t += 1.0
    _two_messages(c)
    s = c.snapshot()
    assert s.state_age_s == pytest.approx(1.0) and s.pos_ned_m[0] == 1.0


def test_body_frd_velocity_is_rotated_to_ned_on_arrival():
    clk = Clock()
    c = TelemetryCache(clk)
    c.use_odometry(velocity_ned=False)
    q = _q(0.1, -0.2, 2.0)
    v_body = (0.4, -0.3, 0.2)
    c.on_odometry(_odo(q=q, vel=v_body))
    s = c.snapshot()
    assert s.vel_ned_m_s == pytest.approx(quat_to_R(np.array(q)) @ np.array(v_body), abs=1e-12)
    assert s.q_ned == pytest.approx(q)


def test_mavlink_direct_path_gives_the_same_numbers():
    clk = Clock()
    a, b = TelemetryCache(clk), TelemetryCache(clk)
    for c in (a, b):
        c.use_odometry(velocity_ned=False)
    q = _q(0.05, 0.1, -1.0)
    a.on_odometry(_odo(q=q, vel=(1.0, 0.5, -0.2)))
    b.on_odometry_direct(NS(fields_json=json.dumps(_fields(q=q, vel=(1.0, 0.5, -0.2),
                                                           pos=(1.0, 2.0, -3.0),
                                                           rates=(0.01, 0.02, 0.03)))))
    sa, sb = a.snapshot(), b.snapshot()
    for f in ("pos_ned_m", "vel_ned_m_s", "q_ned", "omega_frd_rad_s"):
        assert getattr(sa, f).tolist() == getattr(sb, f).tolist()


def test_garbage_is_counted_and_the_last_good_sample_kept():
    clk = Clock()
    c = TelemetryCache(clk)
    c.use_odometry()
    c.on_odometry(_odo())
    c.on_odometry(NS(position_body=None))
    c.on_odometry_direct(NS(fields_json="{not json"))
    c.on_odometry_direct(NS(fields_json=json.dumps({"x": 1.0})))
    assert c.bad_messages == 3 and c.odometry_seq == 1
    assert c.snapshot().pos_ned_m.tolist() == [1.0, 2.0, -3.0]


# ------------------------------------------------------------------ the sim
@pytest.fixture
def flying():
    from uam_offboard.model.params import UamParams
    from uam_offboard.sim.commander import Commander
    from uam_offboard.sim.endpoint import Home, Telemetry
    from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle

    veh = SimVehicle(UamParams(), PropulsionParams(), sensors="gps_outdoor")
    veh.command_position(np.array([2.0, 1.0, -3.0]), None, 0.8)
    veh.step(4000)
    return veh, Telemetry(veh, Commander(veh), home=Home(), sysid=1)


def test_sim_odometry_is_px4s_ned_pose_and_velocity_from_the_same_sample(flying):
    veh, tel = flying
    t = veh.t_s
    (od,) = tel.build(mavlink.MAVLINK_MSG_ID_ODOMETRY, t)
    (lp,) = tel.build(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, t)
    (aq,) = tel.build(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, t)
    assert (od.frame_id, od.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED,
                                                mavlink.MAV_FRAME_LOCAL_NED)
    assert od.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
    assert od.reset_counter == 0 and od.time_usec == int(round(t * 1e6))
    # the numbers of the other two messages of this instant (one estimate sample)
    assert (od.x, od.y, od.z, od.vx, od.vy, od.vz) == (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz)
    assert list(od.q) == [aq.q1, aq.q2, aq.q3, aq.q4]
    assert (od.rollspeed, od.pitchspeed, od.yawspeed) == (aq.rollspeed, aq.pitchspeed,
                                                          aq.yawspeed)
    assert np.linalg.norm(veh.vel_ned_m_s) > 0.05          # a moving vehicle: it matters


def test_sim_odometry_covariances_are_the_profiles_variances_on_the_diagonal(flying):
    veh, tel = flying
    (od,) = tel.build(mavlink.MAVLINK_MSG_ID_ODOMETRY, veh.t_s)
    e = veh.sensors
    diag = {0: e.pos_noise_m[0] ** 2 + e.pos_bias_m[0] ** 2,
            6: e.pos_noise_m[0] ** 2 + e.pos_bias_m[0] ** 2,
            11: e.pos_noise_m[1] ** 2 + e.pos_bias_m[1] ** 2,
            15: e.att_noise_rad[0] ** 2 + e.att_bias_rad[0] ** 2,
            18: e.att_noise_rad[0] ** 2 + e.att_bias_rad[0] ** 2,
            20: e.att_noise_rad[1] ** 2 + e.att_bias_rad[1] ** 2}
    for i, x in enumerate(od.pose_covariance):
        if i in diag:
            assert x == pytest.approx(diag[i], rel=1e-6) and x > 0
        else:
            assert math.isnan(x)
    vh = e.vel_noise_m_s[0] ** 2 + (e.pos_bias_m[0] / e.pos_bias_tau_s) ** 2
    assert od.velocity_covariance[0] == pytest.approx(vh, rel=1e-6)
    assert math.isnan(od.velocity_covariance[1]) and math.isnan(od.velocity_covariance[20])


def test_sim_odometry_modes(flying):
    veh, tel = flying
    tel.odometry = "local-frd"
    (od,) = tel.build(mavlink.MAVLINK_MSG_ID_ODOMETRY, veh.t_s)
    assert (od.frame_id, od.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_FRD,
                                                mavlink.MAV_FRAME_LOCAL_FRD)
    for mode in ("silent", "absent"):
        tel.odometry = mode
        assert tel.build(mavlink.MAVLINK_MSG_ID_ODOMETRY, veh.t_s + 1.0) == []
    from uam_offboard.sim.endpoint import Telemetry

    with pytest.raises(ValueError, match="odometry: expected one of px4, px4-1.13"):
        Telemetry(veh, None, home=None, sysid=1, odometry="ros")


def test_settings_file_odometry_key(tmp_path):
    from uam_offboard.errors import ConfigError
    from uam_offboard.sim.server import load_sim_settings

    p = tmp_path / "s.yaml"
    p.write_text("odometry: px4-1.13\n")
    assert load_sim_settings(p).odometry == "px4-1.13"
    p.write_text("odometry: ros\n")
    with pytest.raises(ConfigError, match="odometry"):
        load_sim_settings(p)
