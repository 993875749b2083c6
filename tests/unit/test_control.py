"""Control laws (issue #3): extraction, surfaces, RBF, closed loops, validity, config."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uam_offboard.control import (
    Reference,
    UamController,
    VehicleState,
    default_config,
    desired_attitude_from_force,
    gains_from_mapping,
)
from uam_offboard.control import kernels as K
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.errors import ConfigError
from uam_offboard.model import UamParams
from uam_offboard.model.plant import Plant
from uam_offboard.rotations import R_to_euler_zyx, euler_zyx_to_R


# ------------------------------------------------------------- desired attitude Eq. 20-23
def test_extraction_round_trip_random_attitudes():
    rng = np.random.default_rng(0)
    for _ in range(500):
        roll, pitch = rng.uniform(-1.2, 1.2, size=2)
        yaw = rng.uniform(-math.pi, math.pi)
        R = euler_zyx_to_R(roll, pitch, yaw)
        thrust = rng.uniform(1.0, 50.0)
        F = thrust * R[:, 2]  # force along body z
        Rd, eul, T, Fl, lim = desired_attitude_from_force(F, yaw)
        assert not lim
        np.testing.assert_allclose(Rd, R, atol=1e-9)
        np.testing.assert_allclose(eul, (roll, pitch, yaw), atol=1e-9)
        assert T == pytest.approx(thrust)
        assert np.linalg.det(Rd) == pytest.approx(1.0)  # right-handed (Eq. 21 as intended)


def test_extraction_level_force_gives_level_attitude_and_yaw():
    for yaw in (0.0, 0.5, -2.0, math.pi):
        R, (roll, pitch, y), T, _, _ = desired_attitude_from_force([0, 0, 27.468], yaw)
        assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)
        assert math.cos(y - yaw) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 0], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)
        assert T == pytest.approx(27.468)


def test_extraction_signs_force_north_pitches_nose_down_force_west_rolls_left():
    # z-up NWU world, FLU body: to accelerate north (+x) the body z tilts forward: pitch > 0
    _, (roll, pitch, _), _, _, _ = desired_attitude_from_force([5.0, 0.0, 27.0], 0.0)
    assert pitch > 0 and abs(roll) < 1e-12
    # to accelerate west (+y) the body z tilts to +y: rotation about +x by a negative roll
    _, (roll, pitch, _), _, _, _ = desired_attitude_from_force([0.0, 5.0, 27.0], 0.0)
    assert roll < 0 and abs(pitch) < 1e-12


def test_atan2_quadrants_of_eq23():
    # roll beyond 90 deg (R33 < 0, R32 > 0 / < 0) and negative pitch: atan2 per Eq. (23)
    for roll in (2.5, -2.5, 1.0, -1.0):
        for pitch in (-0.7, 0.7):
            R = euler_zyx_to_R(roll, pitch, 0.3)
            out = np.empty(3)
            K.euler_from_R(R, out)
            np.testing.assert_allclose(out, (roll, pitch, 0.3), atol=1e-12)
    # x = 0 cases: pitch +-90 deg from R31 = -+1
    out = np.empty(3)
    K.euler_from_R(euler_zyx_to_R(0.0, math.pi / 2, 0.0), out)
    assert out[1] == pytest.approx(math.pi / 2)


def test_tilt_limit_keeps_the_vertical_component():
    F = np.array([30.0, 0.0, 20.0])  # 56 deg from vertical
    R, (roll, pitch, _), T, Fl, lim = desired_attitude_from_force(F, 0.0, max_tilt_deg=30.0)
    assert lim
    assert Fl[2] == pytest.approx(20.0)
    assert pitch == pytest.approx(math.radians(30.0))
    assert T == pytest.approx(20.0 / math.cos(math.radians(30.0)))


def test_downward_and_zero_force_stay_defined_and_upright():
    for F in ([0.0, 0.0, -10.0], [0.0, 0.0, 0.0], [3.0, -2.0, -50.0]):
        R, eul, T, Fl, lim = desired_attitude_from_force(F, 0.2, max_tilt_deg=35.0,
                                                         thrust_min_n=1.0)
        assert lim and np.all(np.isfinite(R))
        assert R[2, 2] >= math.cos(math.radians(35.0)) - 1e-12  # never upside down
        assert T >= 1.0 * math.cos(math.radians(35.0)) - 1e-12


def test_thrust_limit_prioritises_vertical():
    _, _, T, Fl, lim = desired_attitude_from_force([10.0, 0.0, 90.0], 0.0, thrust_max_n=80.0)
    assert lim and T == pytest.approx(80.0) and Fl[2] == pytest.approx(80.0) and Fl[0] == 0.0
    _, _, T, Fl, _ = desired_attitude_from_force([70.0, 0.0, 60.0], 0.0, thrust_max_n=80.0,
                                                 max_tilt_deg=60.0)
    assert T == pytest.approx(80.0) and Fl[2] == pytest.approx(60.0)


@pytest.mark.parametrize("F", [[10.0, 0.0, 1e-12], [0.0, 10.0, 1e-12], [0.0, -10.0, 1e-12]])
def test_degenerate_heading_cases_stay_a_rotation(F):
    """z* parallel to x* (force along the heading) or to the yaw frame's y axis: with a
    90 deg tilt limit both are reachable; the result must stay a proper rotation with z_b
    along the force."""
    R = np.empty((3, 3))
    Fl = np.empty(3)
    K.desired_attitude_kernel(np.array(F), 0.0, math.radians(90.0), 0.0, 1e9, R, Fl)
    assert np.all(np.isfinite(R))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], np.array(F) / np.linalg.norm(F), atol=1e-6)


# ------------------------------------------------------------------ surfaces Eq. 17
def test_ngftsm_surface_is_continuous_and_signed_near_zero():
    alpha, inv_beta, k, munu = 50.0, 1 / 400, 1, 5 / 3
    es = np.linspace(-1e-3, 1e-3, 2001)
    vals = np.array([K.ngftsm_surface(e, 0.0, alpha, inv_beta, k, munu) for e in es])
    s = vals[:, 0]
    assert np.all(np.sign(s) == np.sign(es))       # sign of e when edot = 0
    assert np.abs(np.diff(s)).max() < 1e-4          # continuous, no jump at 0
    # the derivative term with edot != 0 stays finite and continuous at e = 0 (nonsingular)
    dd = np.array([K.ngftsm_surface(e, 0.3, alpha, inv_beta, k, munu)[1] for e in es])
    assert np.all(np.isfinite(dd))
    assert abs(K.ngftsm_surface(0.0, 0.3, alpha, inv_beta, k, munu)[1] - alpha * 0.3) < 1e-12
    assert np.abs(np.diff(dd)).max() < 1e-4
    # k = 3: Theta = e^3 (odd) keeps the sign too
    s3 = [K.ngftsm_surface(e, 0.0, alpha, inv_beta, 3, munu)[0] for e in (-0.1, 0.1)]
    assert s3[0] < 0 < s3[1]


def test_odd_exponents_enforced_by_config():
    with pytest.raises(ConfigError, match=r"controller\.gains\.position.*odd"):
        gains_from_mapping("ngftsm", {"position": {"mu": 4}}, file="m.yaml")
    with pytest.raises(ConfigError, match=r"mu must exceed nu"):
        gains_from_mapping("ngftsm", {"position": {"mu": 3, "nu": 5}}, file="m.yaml")


# ------------------------------------------------------------------ RBF Eq. 26-36
def test_rbf_estimator_learns_a_constant_disturbance():
    """Fully actuated hover, no arm motion, constant 5 N force on x: after 3 s CNGFTSM's
    F_hat_x equals the disturbance acceleration 5 / m_total within 1 %."""
    params = UamParams.paper()
    plant = Plant(params, actuation="full", arm="fixed")
    ctl = UamController(default_config("cngftsm", "full"), params)
    x = plant.initial_state()
    ref = np.zeros(K.N_REF)
    dist = np.zeros(8)
    dist[0] = 5.0
    for k in range(3000):
        o = ctl.step_raw(k * 1e-3, 1e-3, x[0:8], x[8:16], ref)
        u = np.zeros(8)
        u[0:6] = o[0:6]
        x = plant.step(k * 1e-3, x, u, dist)
    fx = o[K.OUT.f_hat_pos_nwu_m_s2]
    assert fx == pytest.approx(5.0 / params.total_mass_kg, rel=0.01)
    assert abs(x[0]) < 1e-4


def test_rbf_weight_projection_bounds_the_weights():
    W = np.full((1, 5), 10.0)
    h = np.ones(5)
    for _ in range(1000):
        K.rbf_update(W, 0, h, -100.0, 1e-2, 100.0, 0.0, 3.0)
    assert np.linalg.norm(W[0]) == pytest.approx(3.0)


# ------------------------------------------------------------------ closed loops
@pytest.mark.parametrize("variant", ["full", "underactuated"])
@pytest.mark.parametrize("name", ["cngftsm", "ngftsm", "sm", "smpid"])
def test_closed_loop_converges_and_lyapunov_decreases(variant, name):
    """From a few-cm offset, arm fixed, no disturbance, sampled every 0.1 s: the error
    converges below 1 mm within 4 s and V = |s|^2 / 2 ends below 1e-3 of its start. For the
    laws without adaptation or integral (NGFTSM, SM) V is strictly decreasing until it is
    below 1 % of its start and never comes back above it (the 1 % floor is the coupling of
    the attitude motion through M12 and the switching term). CNGFTSM's and SMPID's Lyapunov
    functions include the weight / integral errors, so s alone need not be monotone."""
    params = UamParams.paper()
    plant = Plant(params, actuation=variant, arm="fixed")
    ctl = UamController(default_config(name, variant), params)
    x = plant.initial_state(pos_m=(0.05, -0.04, 0.03))
    ref = np.zeros(K.N_REF)
    V = []
    for k in range(4000):
        o = ctl.step_raw(k * 1e-3, 1e-3, x[0:8], x[8:16], ref)
        if variant == "full":
            u = np.zeros(8)
            u[0:6] = o[0:6]
        else:
            u = np.array([o[K.OUT.thrust_n], *o[K.OUT.torque_b_flu_nm:K.OUT.torque_b_flu_nm + 3], 0.0, 0.0])
        x = plant.step(k * 1e-3, x, u)
        if k % 100 == 50:
            V.append(0.5 * float(np.sum(o[K.OUT.s_pos_nwu_m_s:K.OUT.s_pos_nwu_m_s + 3] ** 2)))
    V = np.array(V) / V[0]
    assert np.abs(x[0:3]).max() < 1e-3
    assert V[-1] < 1e-3
    if name in ("ngftsm", "sm"):
        n = int(np.argmax(V < 1e-2))
        assert n > 0
        assert np.all(np.diff(V[: n + 1]) < 0.0), V[: n + 1]
        assert np.all(V[n:] < 1e-2)


# ------------------------------------------------------------------ validity
def test_nan_or_stale_input_is_invalid_and_updates_nothing():
    ctl = UamController(default_config("cngftsm", "underactuated"))
    st = VehicleState(pos_m=np.array([0.1, 0.0, -0.1]))
    for k in range(50):
        assert ctl.step(k * 0.01, st, Reference(), 0.01).valid
    snap = (ctl.W_pos.copy(), ctl.W_att.copy(), ctl.state.copy())
    bad = VehicleState(pos_m=np.array([np.nan, 0.0, 0.0]))
    out = ctl.step(0.5, bad, Reference(), 0.01)
    assert not out.valid and "non-finite" in out.reason and np.isnan(out.thrust_n)
    out = ctl.step(0.5, st, Reference(pos_m=np.array([0.0, np.inf, 0.0])), 0.01)
    assert not out.valid
    out = ctl.step(0.5, st, Reference(), 0.0)
    assert not out.valid
    out = ctl.step(0.5, st, Reference(), 0.01, state_age_s=0.5, max_state_age_s=0.3)
    assert not out.valid and "stale" in out.reason
    np.testing.assert_array_equal(ctl.W_pos, snap[0])
    np.testing.assert_array_equal(ctl.W_att, snap[1])
    np.testing.assert_array_equal(ctl.state, snap[2])
    assert ctl.step(0.51, st, Reference(), 0.01).valid


def test_reset_forgets_weights_and_filters():
    ctl = UamController(default_config("smpid", "full"))
    st = VehicleState(pos_m=np.array([0.1, 0.0, -0.1]))
    for k in range(20):
        ctl.step(k * 0.01, st, Reference(), 0.01)
    assert np.abs(ctl.state).max() > 0
    ctl.reset()
    assert np.abs(ctl.state).max() == 0 and np.abs(ctl.W_pos).max() == 0


# ------------------------------------------------------------------ config and thrust
def test_gains_mapping_layers_and_rejects_unknown_keys():
    cfg = gains_from_mapping("cngftsm", {"position": {"alpha": [1, 2, 3]},
                                         "rbf_position": {"delta": 0.5}}, file="m.yaml")
    assert cfg.position.alpha == (1.0, 2.0, 3.0)
    assert cfg.position.lam == default_config("cngftsm", "underactuated").position.lam
    assert cfg.rbf_position.delta == 0.5
    with pytest.raises(ConfigError, match=r"m\.yaml:7: controller\.gains\.position\.alpah: unknown key"):
        gains_from_mapping("cngftsm", {"position": {"alpah": 1}}, file="m.yaml",
                           lines={"controller.gains.position.alpah": 7})
    with pytest.raises(ConfigError, match=r"controller\.gains\.max_tilt_deg: expected a value <= 80"):
        gains_from_mapping("sm", {"max_tilt_deg": 95}, file="m.yaml")
    with pytest.raises(ConfigError, match=r"controller\.name"):
        gains_from_mapping("pid", {}, file="m.yaml")


def test_defaults_are_valid_for_every_controller_and_variant():
    for name in ("cngftsm", "ngftsm", "sm", "smpid"):
        for variant in ("full", "underactuated"):
            cfg = default_config(name, variant)
            UamController(cfg)
            assert dataclasses.asdict(cfg)["name"] == name


def test_thrust_model_matches_px4_formula_and_hovers():
    tm = ThrustModel(hover_thrust_norm=0.42, thr_mdl_fac=0.3, mass_kg=2.8)
    assert tm.thrust_n(0.42) == pytest.approx(2.8 * 9.81)
    for u in np.linspace(0, 1, 11):
        assert tm.thrust_norm(tm.thrust_n(u)) == pytest.approx(u, abs=1e-12)
        assert tm.rel(u) == pytest.approx(0.3 * u * u + 0.7 * u)
    assert tm.thrust_norm(1e6) == 1.0 and tm.thrust_norm(-5.0) == 0.0


def test_controller_attitude_matches_rotation_helpers():
    R = euler_zyx_to_R(0.1, -0.2, 0.3)
    assert R_to_euler_zyx(R) == pytest.approx((0.1, -0.2, 0.3))


def test_thrust_model_hover_range_is_inclusive_5_to_95_percent():
    assert ThrustModel(hover_thrust_norm=0.05).hover_thrust_norm == 0.05
    assert ThrustModel(hover_thrust_norm=0.95).hover_thrust_norm == 0.95
    for bad in (0.049, 0.951):
        with pytest.raises(ValueError, match="hover_thrust_norm"):
            ThrustModel(hover_thrust_norm=bad)


# ------------------------------------------------------------ approach shaping (issue 15)
def _shaped_gains(name, a=5.5, vmax=0.0):
    from uam_offboard.control.layout import pack_gains
    cfg = default_config(name, "underactuated")
    cfg = dataclasses.replace(cfg, position=dataclasses.replace(
        cfg.position, approach_accel=a, approach_speed=vmax))
    return cfg, pack_gains(cfg)


@pytest.mark.parametrize("name", ["cngftsm", "ngftsm", "sm", "smpid"])
def test_approach_shaping_is_c1_and_brakes_at_its_acceleration(name):
    cfg, g = _shaped_gains(name)
    kind, base = int(g[K.GLOBAL.kind]), K.GLOBAL.pos
    slope = K.law_slope(kind, g, base, 0)
    assert slope == 10.0
    e1 = K.approach_edge(kind, g, base, 0)
    assert e1 == pytest.approx(5.5 / 100.0)
    # inside the edge: the unshaped law; off (a = 0): the unshaped law everywhere
    _, g0 = _shaped_gains(name, a=0.0)
    for e in (0.3 * e1, -0.9 * e1):
        assert K.channel_law(kind, g, base, 0, e, 0.2, 0.01) == K.channel_law(kind, g0, base, 0, e, 0.2, 0.01)
    # C1 at the edge: s continuous, and u (through ds/de edot) continuous
    for ed in (-0.7, 0.0, 0.4):
        a_in = K.channel_law(kind, g, base, 0, e1 * (1 - 1e-9), ed, 0.0)
        a_out = K.channel_law(kind, g, base, 0, e1 * (1 + 1e-9), ed, 0.0)
        np.testing.assert_allclose(a_in, a_out, atol=2e-3)
    # beyond: sigma = sqrt(sigma1^2 + 2 a (|e| - e1)), odd in e; on s = 0 (edot = -sigma)
    # the error's speed falls at exactly a: d sigma / dt = sigma'(e) edot = -a
    for e in (0.3, 2.0, -1.2):
        s_, _ = K.channel_law(kind, g, base, 0, e, 0.0, 0.0)
        sig = math.copysign(math.sqrt((slope * e1) ** 2 + 2 * 5.5 * (abs(e) - e1)), e)
        assert s_ == pytest.approx(sig, rel=1e-4)     # NGFTSM's |e1|^(5/3)/400 is ~5e-5 of it
        sig_t, dsig = K.approach_term(slope * e1, e1, 5.5, 0.0, e, -sig)
        assert dsig == pytest.approx(-5.5 if e > 0 else 5.5) and sig_t == pytest.approx(sig)
    # the speed cap and a held (clamped) error: the shaped term is constant
    assert K.approach_term(slope * e1, e1, 5.5, 2.0, 3.0, -2.0) == (2.0, 0.0)
    s_h, u_h = K.channel_law_held(kind, g, base, 0, 0.5, -1.0, 0.0, True)
    s_f, u_f = K.channel_law_held(kind, g, base, 0, 0.5, -1.0, 0.0, False)
    assert s_h == s_f and u_h != u_f


def test_underactuated_defaults_shape_the_position_loop_only():
    for name in ("cngftsm", "ngftsm", "sm", "smpid"):
        und, full = default_config(name, "underactuated"), default_config(name, "full")
        # the worst-case rule of config.approach_accel_rule (the 35 deg cone at m g - 5 N,
        # braking against Eq. 39's 5 N with 5 N held on the other axis: 3.54, rounded down to
        # 0.5): tests/unit/test_ss2_approach_rule.py derives it
        assert und.position.approach_accel == 3.5 and und.attitude.approach_accel == 0.0
        assert full.position.approach_accel == 0.0
    # the missions' alpha (read from missions/*.yaml: 2.5 for hover, square, spiral; 2 for the
    # polygon): the edge a / alpha^2 (0.56, 0.875 m) lies beyond the 0.5 m clamp, so the app's
    # flights (mm errors, clamp for large ones) never reach the shaped part; the old alpha 3
    # would not (0.39 m): a mission above sqrt(3.5 / 0.5) = 2.65 brakes inside the clamp
    import pathlib

    import yaml
    alphas = set()
    for path in sorted((pathlib.Path(__file__).resolve().parents[2] / "missions").glob("*.yaml")):
        gains = (yaml.safe_load(path.read_text()).get("controller") or {}).get("gains") or {}
        alphas |= set((gains.get("position") or {}).get("alpha", ()))
    assert alphas, "no mission sets a position alpha"
    for alpha in sorted(alphas):
        m = gains_from_mapping("cngftsm", {"position": {"alpha": [alpha] * 3, "lam": [1.75] * 3}})
        assert m.position.approach_accel / alpha ** 2 > m.position_error_limit_m
    m3 = gains_from_mapping("cngftsm", {"position": {"alpha": [3.0] * 3, "lam": [1.75] * 3}})
    assert m3.position.approach_accel / 3.0 ** 2 < m3.position_error_limit_m
