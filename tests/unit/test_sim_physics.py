"""Physics of the simulated vehicle (issue #5): thrust model, hover, attitude response,
position control, ground contact and landing, wind, Eq. (39)-(40), determinism, truth.

Conventions of every assertion: the vehicle's read-outs are NED/FRD (what PX4 sends), so
"up" is a negative z_ned and a positive NED roll tilts the thrust towards +y (east).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.errors import ConfigError
from uam_offboard.model import UamParams
from uam_offboard.model.dynamics import com_kernel
from uam_offboard.model.params import load_vehicle_file
from uam_offboard.rotations import euler_rates_matrix_Q, euler_zyx_to_quat
from uam_offboard.sim.propulsion import rel_thrust, thrust_norm_from_rel
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle, WindParams
from uam_offboard.study.disturbances import paper_disturbance

P = UamParams.paper()
M_TOT = P.total_mass_kg
G = P.gravity_m_s2
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def airborne(prop=None, **kw):
    v = SimVehicle(P, prop or PropulsionParams(), **kw)
    v.reset(pos_ned_m=(0.0, 0.0, -2.0))
    return v


def fly_to(v, pos_ned, t_end_s, every=100):
    """Position-control to pos_ned until t_end_s; returns the samples (t, pos)."""
    v.command_position(pos_ned, max_speed_m_s=1.5)
    ts, ps = [], []
    while v.t_s < t_end_s - 1e-9:
        v.step(every)
        ts.append(v.t_s)
        ps.append(v.pos_ned_m)
    return np.array(ts), np.array(ps)


# --------------------------------------------------------------------------- thrust model
@pytest.mark.parametrize("f", [0.0, 0.3, 1.0])
def test_rel_thrust_is_px4_thr_mdl_fac_curve_and_inverts(f):
    for u in np.linspace(0.0, 1.0, 11):
        assert rel_thrust(u, f) == pytest.approx(f * u * u + (1 - f) * u, abs=1e-15)
        assert thrust_norm_from_rel(rel_thrust(u, f), f) == pytest.approx(u, abs=1e-12)
    assert rel_thrust(1.7, f) == 1.0 and rel_thrust(-0.2, f) == 0.0


@pytest.mark.parametrize("hover,f", [(0.5, 0.0), (0.35, 0.4)])
def test_hover_thrust_norm_carries_body_and_arm(hover, f):
    prop = PropulsionParams(hover_thrust_norm=hover, thr_mdl_fac=f)
    v = airborne(prop)
    assert v.max_thrust_n * (f * hover ** 2 + (1 - f) * hover) == pytest.approx(M_TOT * G)
    v.command_attitude(LEVEL, hover)
    v.step(500)
    assert v.truth.thrust_n == pytest.approx(M_TOT * G, rel=1e-9)
    assert v.thrust_norm == pytest.approx(hover, rel=1e-9)


def test_hover_holds_altitude_for_5_s():
    for prop in (PropulsionParams(), PropulsionParams(hover_thrust_norm=0.35, thr_mdl_fac=0.4)):
        v = airborne(prop)
        v.command_attitude(LEVEL, prop.hover_thrust_norm)
        zs = []
        for _ in range(50):
            v.step(100)
            zs.append(v.pos_ned_m[2])
        assert np.max(np.abs(np.array(zs) + 2.0)) < 0.03
        assert not v.landed


@pytest.mark.parametrize("du", [0.05, -0.05])
def test_more_thrust_climbs_less_descends_at_the_model_acceleration(du):
    prop = PropulsionParams(hover_thrust_norm=0.45, thr_mdl_fac=0.3)
    no_drag = WindParams(cd_area_xy_m2=0.0, cd_area_z_m2=0.0, rotor_drag_s_m=0.0)
    v = SimVehicle(P, prop, wind=no_drag)
    v.reset(pos_ned_m=(0.0, 0.0, -20.0))
    u = prop.hover_thrust_norm + du
    v.command_attitude(LEVEL, u)
    v.step(2000)
    # after the motor lag settles: a_up = g (rel(u) / rel(u_hover) - 1)
    a_up = G * (rel_thrust(u, 0.3) / rel_thrust(0.45, 0.3) - 1.0)
    vz_expected_ned = -a_up * (2.0 - prop.motor_time_constant_s)
    assert math.copysign(1.0, -v.vel_ned_m_s[2]) == math.copysign(1.0, du)
    assert v.vel_ned_m_s[2] == pytest.approx(vz_expected_ned, rel=0.005)


# --------------------------------------------------------------------------- attitude
def test_roll_step_settles_within_half_a_second_without_steady_error():
    v = airborne()
    v.command_attitude(euler_zyx_to_quat(math.radians(10.0), 0.0, 0.0), 0.5)
    roll = []
    for _ in range(300):
        v.step(10)
        roll.append(math.degrees(v.euler_ned_rad[0]))
    roll = np.array(roll)
    t = np.arange(1, 301) * 0.01
    assert roll.max() < 12.0                                  # overshoot < 20 %
    assert np.all(np.abs(roll[t >= 0.5] - 10.0) < 1.0)        # within 1 deg from 0.5 s on
    assert abs(roll[-1] - 10.0) < 0.05                        # no steady error (3 s)
    # a positive NED roll tilts the thrust to the right: the vehicle accelerates east
    assert v.vel_ned_m_s[1] > 1.0
    assert abs(v.euler_ned_rad[1]) < 1e-3 and abs(v.euler_ned_rad[2]) < 1e-3


def test_yaw_step_converges_and_tilt_has_priority():
    v = airborne()
    q = euler_zyx_to_quat(math.radians(10.0), 0.0, math.radians(90.0))
    v.command_attitude(q, 0.5)
    v.step(300)
    # 0.3 s in: the tilt error has shrunk far more than the yaw error (MC_YAW_WEIGHT)
    q_now = v.q_ned
    tilt_now = math.degrees(math.acos(min(1.0, _body_z_ned(q_now) @ _body_z_ned(q))))
    yaw_now = math.degrees(v.euler_ned_rad[2])
    assert tilt_now / 10.0 < 0.5 * (90.0 - yaw_now) / 90.0
    v.step(4700)
    e = np.degrees(v.euler_ned_rad)
    np.testing.assert_allclose(e, [10.0, 0.0, 90.0], atol=0.6)


def _body_z_ned(q):
    w, x, y, z = q
    return np.array([2 * (w * y + x * z), 2 * (y * z - w * x), w * w - x * x - y * y + z * z])


def test_body_rate_command_follows_the_rate_frd():
    v = airborne()
    v.command_rates([0.0, 0.0, 1.0], 0.5)  # yaw right at 1 rad/s
    v.step(1500)
    np.testing.assert_allclose(v.omega_frd_rad_s, [0.0, 0.0, 1.0], atol=0.02)
    assert v.euler_ned_rad[2] > 0.8  # NED yaw grows clockwise seen from above


# --------------------------------------------------------------------------- position
def test_takeoff_to_2_m_holds_with_the_arm_swinging():
    v = SimVehicle(P, PropulsionParams(), arm_mode="swing")
    assert v.landed and v.on_ground
    ts, ps = fly_to(v, [0.0, 0.0, -2.0], 20.0)
    late = ps[ts >= 6.0]
    assert np.max(np.linalg.norm(late - [0.0, 0.0, -2.0], axis=1)) < 0.3
    assert np.ptp(v.arm_rad) > 0.0 and not v.landed
    assert np.max(np.abs(v.arm_rad - [0.0, 0.0])) > 0.4  # the arm really swings


def test_takeoff_and_landing_end_on_the_ground_without_sinking():
    v = SimVehicle(P, PropulsionParams())
    ts, ps = fly_to(v, [1.0, -0.5, -2.0], 10.0)
    assert np.linalg.norm(ps[-1] - [1.0, -0.5, -2.0]) < 0.3
    v.command_position([1.0, -0.5, np.nan], [np.nan, np.nan, 0.7])  # PX4 land: hold xy, 0.7 down
    z_max, vz_touch, landed_at = -np.inf, None, None
    while v.t_s < 25.0:
        vz = v.vel_ned_m_s[2]
        v.step(5)
        z_max = max(z_max, v.pos_ned_m[2])
        if vz_touch is None and v.pos_ned_m[2] > -1e-6:
            vz_touch = vz  # the last speed seen in the air
        if landed_at is None and v.landed:
            landed_at = v.t_s
    assert z_max <= 0.0                         # never below the ground (z_ned = home = 0)
    assert 0.4 < vz_touch < 0.9                 # touch-down at about MPC_LAND_SPEED: soft
    assert landed_at is not None and v.landed and v.on_ground
    assert v.thrust_setpoint_norm == 0.0
    np.testing.assert_allclose(v.pos_ned_m[0:2], [1.0, -0.5], atol=0.1)
    # landed and at rest: no bouncing, no sliding
    p = v.pos_ned_m
    v.step(2000)
    np.testing.assert_array_equal(v.pos_ned_m, p)


def test_disarmed_on_the_ground_stays_put_in_wind_and_disturbance():
    v = SimVehicle(P, PropulsionParams(), wind_gear=2, disturbance="paper", seed=3)
    v.command_idle()
    v.step(5000)
    assert v.landed and v.on_ground
    np.testing.assert_array_equal(v.pos_ned_m, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(v.euler_ned_rad, [0.0, 0.0, 0.0])
    assert np.linalg.norm(v.truth.force_ext_ned_n) > 1.0  # the forces were there


def test_lift_off_only_when_thrust_exceeds_weight():
    v = SimVehicle(P, PropulsionParams())
    v.command_attitude(LEVEL, 0.49)
    v.step(2000)
    assert v.on_ground and v.pos_ned_m[2] == 0.0
    v.command_attitude(LEVEL, 0.52)
    v.step(1000)
    assert not v.on_ground and v.pos_ned_m[2] < -0.05 and not v.landed


# --------------------------------------------------------------------------- wind
@pytest.mark.parametrize("azimuth_deg,axis", [(90.0, 1), (0.0, 0)])
def test_wind_gear_2_pushes_a_level_vehicle_downwind(azimuth_deg, axis):
    wind = WindParams(wind_to_azimuth_deg=azimuth_deg)
    v = airborne(wind=wind, wind_gear=2, seed=5)
    v.command_attitude(LEVEL, 0.5)
    v.step(3000)
    assert v.pos_ned_m[axis] > 1.0                       # downwind: towards the azimuth
    assert abs(v.pos_ned_m[1 - axis]) < 0.4 * v.pos_ned_m[axis]
    tr = v.truth
    assert tr.wind_ned_m_s[axis] > 2.0 and tr.drag_force_ned_n[axis] > 0.0


def test_position_controller_rejects_gear_2_wind_by_leaning_into_it():
    v = airborne(wind_gear=2, seed=5)
    v.command_position([0.0, 0.0, -2.0])
    errs, rolls = [], []
    while v.t_s < 15.0:
        v.step(100)
        if v.t_s > 5.0:
            errs.append(np.linalg.norm(v.pos_ned_m - [0.0, 0.0, -2.0]))
            rolls.append(v.euler_ned_rad[0])
    assert max(errs) < 0.3
    assert np.mean(rolls) < -math.radians(1.5)  # east wind: roll left (negative) into it


def test_gear_statistics_and_seeds():
    def wind_samples(seed, gear=1, n=2000):
        v = SimVehicle(P, PropulsionParams(), wind_gear=gear, seed=seed)
        out = []
        for _ in range(n):
            v.step(50)
            out.append(v.truth.wind_ned_m_s)
        return np.array(out)

    w = wind_samples(1)
    assert np.mean(w[:, 1]) == pytest.approx(2.0, abs=0.3)        # gear 1: 2 m/s to the east
    assert 0.2 < np.std(w[:, 1]) < 0.8                           # gusts
    assert np.array_equal(w, wind_samples(1))
    assert not np.allclose(w, wind_samples(2))
    calm = wind_samples(1, gear=0, n=50)
    assert np.all(calm == 0.0)


def test_gear_change_spins_the_fan_up():
    v = SimVehicle(P, PropulsionParams(), wind_gear=0, seed=1)
    v.set_wind_gear(2)
    v.step(100)
    assert 0.0 < np.linalg.norm(v.truth.wind_ned_m_s) < 1.0   # 0.1 s into a 2 s spin-up
    with pytest.raises(ValueError, match="wind gear: expected 0, 1 or 2, got 3"):
        v.set_wind_gear(3)


def test_dryden_vertical_turbulence_has_the_mil_spec_intensity():
    # at the ground h is clamped to 10 ft: sigma_w = 0.1 W20
    wind = WindParams(turbulence_w20_m_s=6.0)
    v = SimVehicle(P, PropulsionParams(), wind=wind, turbulence=True, seed=11)
    w = []
    for _ in range(3000):
        v.step(100)
        w.append(v.truth.wind_ned_m_s[2])
    assert np.std(w) == pytest.approx(0.6, rel=0.25)
    assert abs(np.mean(w)) < 0.2


# --------------------------------------------------------------------------- Eq. (39)-(40)
def test_paper_profile_is_applied_at_the_sample_times():
    rows = {
        5.0: ([5, 5, 5], [0.5 * math.sin(5), 0.5 * math.cos(5), -0.5 * math.sin(5)]),
        15.0: ([5 * math.sin(15), -5 * math.cos(15), 5 * math.cos(15)],
               [-0.5 * math.cos(15), 0.5 * math.sin(15), 0.5 * math.cos(15)]),
        25.0: ([-5 * math.cos(25), 5 * math.sin(25), -5 * math.sin(25)],
               [0.5 * math.sin(25), -0.5 * math.cos(25), 0.5 * math.sin(25)]),
        31.0: ([0, 0, 0], [0, 0, 0]),
    }
    v = SimVehicle(P, PropulsionParams(), disturbance="paper")
    v.command_idle()
    for t, (fp, fphi) in rows.items():
        np.testing.assert_allclose(paper_disturbance(t)[0:6], [*fp, *fphi], atol=1e-12)
        v.step(int(round(t / v.dt_s)) - int(round(v.t_s / v.dt_s)) + 1)  # last step at t
        tr = v.truth
        np.testing.assert_allclose(tr.paper_force_zup_n, fp, atol=1e-9)
        np.testing.assert_allclose(tr.force_ext_zup_n, fp, atol=1e-9)    # calm: no drag
        np.testing.assert_allclose(tr.torque_ext_zup_nm, fphi, atol=1e-9)
        # NED: x same, y and z flipped (frames.S)
        np.testing.assert_allclose(tr.force_ext_ned_n, np.multiply(fp, [1, -1, -1]), atol=1e-9)
        # on the ground the body is level: the body torque is tau_Phi itself, FRD = S tau
        np.testing.assert_allclose(tr.torque_ext_frd_nm, np.multiply(fphi, [1, -1, -1]),
                                   atol=1e-9)


def test_disturbance_body_torque_truth_when_tilted():
    v = airborne(disturbance="paper")
    v.command_attitude(euler_zyx_to_quat(0.3, -0.2, 0.5), 0.5)
    v.step(1500)
    tr = v.truth
    r, p_, _ = v.x_zup[3:6]
    tau_b_flu = np.linalg.solve(euler_rates_matrix_Q(r, p_).T, tr.torque_ext_zup_nm)
    np.testing.assert_allclose(tr.torque_ext_frd_nm, tau_b_flu * [1, -1, -1], atol=1e-12)
    assert abs(r) > 0.2


def test_disturbance_start_delays_the_profile():
    v = SimVehicle(P, PropulsionParams())
    v.step(3000)
    assert np.all(v.truth.force_ext_zup_n == 0.0)
    v.start_disturbance()
    v.step(1)
    np.testing.assert_allclose(v.truth.paper_force_zup_n, [5.0, 5.0, 5.0])


# --------------------------------------------------------------------------- determinism
def _gusty_flight(seed, chunks):
    v = SimVehicle(P, PropulsionParams(), wind_gear=2, turbulence=True, seed=seed,
                   arm_mode="swing", disturbance="paper")
    v.command_position([0.0, 0.0, -2.0], max_speed_m_s=1.5)
    for n in chunks:
        v.step(n)
    return v.x_zup


def test_same_seed_is_bit_identical_whatever_the_chunking():
    a = _gusty_flight(7, [3000])
    b = _gusty_flight(7, [1, 7, 992, 3, 997, 1000])
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _gusty_flight(8, [3000]))


# --------------------------------------------------------------------------- truth, arm
def test_arm_reaction_truth_is_the_arm_moving_the_system_com():
    """Body held level and at rest: the arm's reaction on p is -m_tot d^2 r_b / dt^2, the
    acceleration of the COM offset that the swing produces (an independent closed form)."""
    v = SimVehicle(P, PropulsionParams(), arm_mode="swing")
    v.step(1300)  # on the ground (body at rest), swing at t = 1.3 s
    tr = v.truth
    t, h = v.t_s, 1e-3
    prm = P.as_vector()

    def offset(tt):
        a, ad, _ = v.plant.arm_profile(tt)
        q = np.zeros(8)
        q[6:8] = a
        qd = np.zeros(8)
        qd[6:8] = ad
        out = np.empty(9)
        com_kernel(q, qd, prm, out)
        return out[6:9]

    rdd = (offset(t + h) - 2 * offset(t) + offset(t - h)) / h ** 2
    np.testing.assert_allclose(tr.arm_reaction_zup[0:3], -M_TOT * rdd, rtol=1e-3, atol=1e-4)
    assert np.linalg.norm(tr.arm_reaction_zup[0:3]) > 0.02
    # servo arm at rest: no reaction
    s = airborne()
    s.command_attitude(LEVEL, 0.5)
    s.step(100)
    np.testing.assert_allclose(s.truth.arm_reaction_zup, 0.0, atol=1e-12)


def test_arm_servo_is_rate_and_range_limited():
    v = airborne()
    v.command_attitude(LEVEL, 0.5)
    v.command_arm([3.0, -3.0])  # beyond the limits: clipped to +-90 / +-120 deg
    v.step(250)
    assert v.arm_rad[0] < 3.0 * 0.25 + 1e-9  # slew 3 rad/s
    v.step(3000)
    np.testing.assert_allclose(v.arm_rad, [math.pi / 2, -2 * math.pi / 3], atol=1e-3)
    n0 = v.invalid_commands
    v.command_arm([np.nan, 0.0])
    assert v.invalid_commands == n0 + 1


def test_invalid_setpoints_are_ignored_and_counted():
    v = airborne()
    v.command_attitude(LEVEL, 0.5)
    v.command_attitude([np.nan, 0, 0, 0], 0.5)
    v.command_attitude([0, 0, 0, 0], 0.5)
    v.command_attitude(LEVEL, float("inf"))
    v.command_position([np.inf, 0, 0])
    v.command_rates([0.0, np.nan, 0.0], 0.5)
    assert v.invalid_commands == 5 and v.mode == "attitude"
    v.step(1000)
    assert np.all(np.isfinite(v.x_zup)) and abs(v.pos_ned_m[2] + 2.0) < 0.01


def test_attitude_controller_option_point_replaces_the_inner_loops():
    calls = []

    def pd_attitude(t_s, x, q_sp, thrust_norm):  # a level-holding PD on the Euler angles
        calls.append(t_s)
        return -P.body_inertia_kg_m2[0] * (40.0 * x[3:6] + 12.0 * x[11:14])

    v = airborne(attitude_controller=pd_attitude)
    v.command_attitude(LEVEL, 0.5)
    v.command_rates([0.0, 0.0, 0.0], 0.5)
    v.command_attitude(LEVEL, 0.5)
    v._x[3] = 0.1  # start rolled
    v.step(1000)
    assert len(calls) == 250  # 250 Hz
    assert abs(v.euler_ned_rad[0]) < 0.01


def test_propulsion_section_errors_name_file_and_key(tmp_path):
    f = tmp_path / "v.yaml"
    f.write_text("model: {}\npropulsion:\n  hover_thrust_norm: 0.45\n  thr_mdl_fac: 0.2\n")
    params, prop = load_vehicle_file(f)
    p = PropulsionParams.from_mapping(prop, file=str(f))
    assert (p.hover_thrust_norm, p.thr_mdl_fac) == (0.45, 0.2)
    with pytest.raises(ConfigError, match=r"v.yaml: propulsion.hover_thrust: unknown key"):
        PropulsionParams.from_mapping({"hover_thrust": 0.4}, file=str(f))
    with pytest.raises(ConfigError, match=r"propulsion.thr_mdl_fac: expected a value <= 1.0"):
        PropulsionParams.from_mapping({"thr_mdl_fac": 1.5}, file=str(f))
    with pytest.raises(ConfigError, match="min_thrust_norm: expected a value below hover"):
        PropulsionParams.from_mapping({"hover_thrust_norm": 0.1, "min_thrust_norm": 0.2})
