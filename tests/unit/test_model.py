"""Physics of the 8-DoF model (issue #2): invariants, closed forms, signs, file errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_offboard.errors import ConfigError
from uam_offboard.model import UamModel, UamParams
from uam_offboard.model.plant import Plant
from uam_offboard.model.reference import mcg_reference
from uam_offboard.rotations import euler_rates_matrix_Q

P = UamParams.paper()
OFFSET = UamParams(arm_mount_offset_m=(0.04, -0.01, -0.06))


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1.2, 1.2, size=(n, 8))
    Q[:, 0:3] = rng.normal(scale=3.0, size=(n, 3))
    Q[:, 4] = rng.uniform(-1.4, 1.4, size=n)  # stay away from the Euler singularity
    QD = rng.normal(scale=2.0, size=(n, 8))
    return Q, QD


@pytest.mark.parametrize("params", [P, OFFSET], ids=["paper", "offset"])
def test_generated_model_matches_hand_written_jacobians(params):
    model = UamModel(params)
    Q, QD = random_states(10, seed=1)
    for q, qd in zip(Q, QD, strict=True):
        M, C, G = model.mcg(q, qd)
        Mr, Cr, Gr = mcg_reference(params, q, qd)
        np.testing.assert_allclose(M, Mr, atol=1e-12)
        np.testing.assert_allclose(C, Cr, atol=1e-7)
        np.testing.assert_allclose(G, Gr, atol=1e-6)


def test_mass_matrix_symmetric_positive_definite():
    model = UamModel(P)
    Q, QD = random_states(200, seed=2)
    M, _, _ = model.mcg_batch(Q, QD)
    np.testing.assert_allclose(M, np.transpose(M, (0, 2, 1)), atol=0.0)
    eig = np.linalg.eigvalsh(M)
    assert eig.min() > 1e-5, eig.min()
    # M11 is the whole system's mass (the point p translates every body rigidly)
    np.testing.assert_allclose(M[:, 0:3, 0:3], np.broadcast_to(P.total_mass_kg * np.eye(3),
                                                                (200, 3, 3)))


@pytest.mark.parametrize("params", [P, OFFSET], ids=["paper", "offset"])
def test_mdot_minus_2c_is_skew_symmetric(params):
    model = UamModel(params)
    Q, QD = random_states(20, seed=3)
    h = 1e-6
    for q, qd in zip(Q, QD, strict=True):
        _, C, _ = model.mcg(q, qd)
        Mdot = (model.mass_gravity(q + h * qd)[0] - model.mass_gravity(q - h * qd)[0]) / (2 * h)
        N = Mdot - 2.0 * C
        assert np.abs(N + N.T).max() < 1e-7
        # and qd' (Mdot - 2C) qd = 0: the Coriolis terms do no work
        assert abs(qd @ N @ qd) < 1e-6


def test_batched_form_equals_single_calls():
    model = UamModel(OFFSET)
    Q, QD = random_states(50, seed=4)
    Mb, Cb, Gb = model.mcg_batch(Q, QD)
    for i in range(50):
        M, C, G = model.mcg(Q[i], QD[i])
        np.testing.assert_array_equal(Mb[i], M)
        np.testing.assert_array_equal(Cb[i], C)
        np.testing.assert_array_equal(Gb[i], G)
    with pytest.raises(ValueError, match=r"shape \(N, 8\)"):
        model.mcg_batch(Q[:, :7], QD[:, :7])


def test_rigid_quadrotor_closed_form_when_arm_is_massless():
    rigid = P.replace(link1_mass_kg=0.0, link2_mass_kg=0.0, link1_inertia_kg_m2=(0, 0, 0),
                      link2_inertia_kg_m2=(0, 0, 0))
    model = UamModel(rigid)
    Q, QD = random_states(20, seed=5)
    Ib = np.diag(P.body_inertia_kg_m2)
    for q, qd in zip(Q, QD, strict=True):
        M, C, G = model.mcg(q, qd)
        Qm = euler_rates_matrix_Q(q[3], q[4])
        expected = np.zeros((8, 8))
        expected[0:3, 0:3] = P.body_mass_kg * np.eye(3)
        expected[3:6, 3:6] = Qm.T @ Ib @ Qm
        np.testing.assert_allclose(M, expected, atol=1e-12)
        np.testing.assert_allclose(G, [0, 0, P.body_mass_kg * 9.81, 0, 0, 0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(C[0:3, :], 0.0, atol=1e-12)  # no translational Coriolis


def test_energy_conserved_torque_free_gravity_only():
    """Free fall, no thrust or torque, free joints, nonzero initial rates: K + U constant.
    RK4 at 1 ms over 3 s keeps the relative energy drift below 1e-9."""
    plant = Plant(OFFSET, actuation="full", arm="torque")
    model = UamModel(OFFSET)
    x = plant.initial_state(pos_m=(0.0, 0.0, 10.0), euler_rad=(0.2, -0.3, 0.5))
    x[8:16] = [0.3, -0.2, 1.0, 0.8, -0.5, 0.4, 1.5, -2.0]
    traj = plant.simulate_constant(x, np.zeros(8), 3.0)
    E0 = sum(model.energy(x[0:8], x[8:16]))
    E = np.array([sum(model.energy(s[0:8], s[8:16])) for s in traj[::50]])
    scale = abs(E0) + sum(abs(v) for v in model.energy(x[0:8], x[8:16]))
    assert np.abs(E - E0).max() / scale < 1e-9


def test_balancing_gravity_at_hover_gives_zero_acceleration():
    for arm_rad in ((0.0, 0.0), (0.7, -0.4), (-1.0, 0.5)):
        plant = Plant(P, actuation="full", arm="fixed", arm_fixed_rad=arm_rad)
        x0 = plant.initial_state(pos_m=(1.0, 2.0, 3.0))
        u = plant.hover_input(x0)
        x1 = plant.step(0.0, x0, u)
        np.testing.assert_allclose(x1, x0, atol=1e-14)
        # underactuated: thrust + body torques that balance gravity also hold it still
        plant_u = Plant(P, actuation="underactuated", arm="fixed", arm_fixed_rad=arm_rad)
        u = plant_u.hover_input(x0)
        np.testing.assert_allclose(plant_u.step(0.0, x0, u), x0, atol=1e-14)


def test_arm_reaction_sign_on_hovering_body():
    """A positive torque on joint 1 swings the arm backwards (-x_b, right-hand rule about
    +y_b): the arm accelerates positively, the body pitches the other way (theta_ddot < 0)
    and moves forward (+x) so that the system COM does not accelerate horizontally."""
    plant = Plant(P, actuation="full", arm="torque")
    model = UamModel(P)
    x0 = plant.initial_state(pos_m=(0.0, 0.0, 5.0))
    u = plant.hover_input(x0)
    u[6] += 0.5  # N m on joint 1
    dt = plant.dt_s
    x1 = plant.step(0.0, x0, u)
    qdd = (x1[8:16] - x0[8:16]) / dt
    assert qdd[6] > 0.0
    assert qdd[4] < 0.0
    assert qdd[0] > 0.0
    c0 = model.com(x0[0:8], x0[8:16])[1]
    c1 = model.com(x1[0:8], x1[8:16])[1]
    assert abs((c1 - c0)[0] / dt) < 1e-3 * abs(qdd[0])


def test_swing_clip_events_conserve_momentum_of_the_free_body():
    """Zero gravity, no inputs, the arm on the paper's clipped swing: only internal forces
    act, so the system COM must stay at rest through every velocity jump of the clip."""
    p0 = P.replace(gravity_m_s2=0.0)
    plant = Plant(p0, actuation="full", arm="swing")
    model = UamModel(p0)
    x = plant.initial_state()
    # start with the COM at rest: the body's velocity cancels the arm's linear momentum
    M, _ = model.mass_gravity(x[0:8])
    x[8:11] = -np.linalg.solve(M[0:3, 0:3], M[0:3, 6:8] @ x[14:16])
    assert np.abs(model.com(x[0:8], x[8:16])[1]).max() < 1e-12
    traj = plant.simulate_constant(x, np.zeros(8), 30.0)
    # phi2 = cos(0.5 t) meets +-pi/6 where 0.5 t = +-acos(pi/6) (mod pi); phi1 never clips
    b = math.acos(math.pi / 6)
    expected = sorted(t for k in range(12) for t in (2 * (b + k * math.pi),
                                                     2 * (-b + k * math.pi)) if 0 < t < 30.0)
    assert len(expected) == 10
    plant.events = 0
    for k in range(30000):
        x = plant.step(k * plant.dt_s, x, np.zeros(8))
    assert plant.events == len(expected)
    cd = np.array([model.com(s[0:8], s[8:16])[1] for s in traj[::100]])
    assert np.abs(cd).max() < 1e-9
    # the joint angles follow the profile exactly, including the clip
    t_end = 30.0
    a, _, _ = plant.arm_profile(t_end)
    np.testing.assert_allclose(traj[-1, 6:8], a, atol=1e-12)
    assert abs(traj[:, 7]).max() <= math.pi / 6 + 1e-12


def test_plant_is_deterministic():
    plant = Plant(P, actuation="underactuated", arm="swing")
    x0 = plant.initial_state()
    u = plant.hover_input(x0) + np.array([0.3, 0.01, -0.02, 0.0, 0, 0])
    a = plant.simulate_constant(x0, u, 2.0)
    b = plant.simulate_constant(x0, u, 2.0)
    np.testing.assert_array_equal(a, b)


def test_underactuated_thrust_acts_along_the_actual_body_axis():
    plant = Plant(P.replace(link1_mass_kg=0.0, link2_mass_kg=0.0), actuation="underactuated",
                  arm="fixed")
    roll = 0.3
    x0 = plant.initial_state(euler_rad=(roll, 0.0, 0.0))
    T = 20.0
    x1 = plant.step(0.0, x0, np.array([T, 0, 0, 0, 0, 0]))
    a = (x1[8:11] - x0[8:11]) / plant.dt_s
    m = P.body_mass_kg
    # body z of roll phi (about x) points to -y in the world: a_y = -T sin(phi) / m
    np.testing.assert_allclose(a, [0.0, -T * math.sin(roll) / m,
                                   T * math.cos(roll) / m - 9.81], rtol=1e-3, atol=1e-6)


# ------------------------------------------------------------------------ vehicle files
def write(tmp_path, text):
    p = tmp_path / "vehicle.yaml"
    p.write_text(text)
    return p


def test_vehicle_file_roundtrip_and_defaults(tmp_path):
    p = write(tmp_path, "model:\n  body_mass_kg: 2.0\n  link1_length_m: 0.2\n")
    params = UamParams.from_yaml(p)
    assert params.body_mass_kg == 2.0 and params.link1_length_m == 0.2
    assert params.link2_length_m == P.link2_length_m
    from pathlib import Path
    shipped = Path(__file__).resolve().parents[2] / "vehicles" / "paper.yaml"
    assert UamParams.from_yaml(shipped) == UamParams.paper()


@pytest.mark.parametrize("text, match", [
    ("model:\n  body_mas_kg: 2.0\n", r"vehicle\.yaml:2: model\.body_mas_kg: unknown key"),
    ("model:\n  body_mass_kg: -1\n", r"vehicle\.yaml:2: model\.body_mass_kg: expected a value > 0\.0 \[kg\], got -1"),
    ("model:\n  link1_length_m: heavy\n", r"model\.link1_length_m: expected a number \[m\], got 'heavy'"),
    ("model:\n  body_inertia_kg_m2: [1, 2]\n", r"model\.body_inertia_kg_m2: expected a list of 3 values"),
    ("model:\n  body_mass_kg: .nan\n", r"model\.body_mass_kg: expected a finite number"),
    ("motors:\n  n: 4\n", r"vehicle\.yaml:1: motors: unknown section"),
    ("model: [1, 2\n", r"vehicle\.yaml:\d+: invalid YAML"),
])
def test_invalid_vehicle_files_are_rejected_with_file_key_and_expectation(tmp_path, text, match):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=match):
        UamParams.from_yaml(p)


def test_missing_vehicle_file(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml: file not found"):
        UamParams.from_yaml(tmp_path / "nope.yaml")


def test_swing_clip_first_two_events_conserve_the_com_at_rest():
    """The first 5 s of the clip test above at 10 ms steps (fast enough for the mutation
    run under the interpreter): the events at 2 acos(pi/6) and 2 (pi - acos(pi/6)) s, the
    COM at rest through both, the joints on the exact clipped profile."""
    p0 = P.replace(gravity_m_s2=0.0)
    plant = Plant(p0, actuation="full", arm="swing", dt_s=0.01)
    model = UamModel(p0)
    x = plant.initial_state()
    M, _ = model.mass_gravity(x[0:8])
    x[8:11] = -np.linalg.solve(M[0:3, 0:3], M[0:3, 6:8] @ x[14:16])
    b = math.acos(math.pi / 6)
    plant.events = 0
    worst = 0.0
    for k in range(500):
        x = plant.step(k * plant.dt_s, x, np.zeros(8))
        worst = max(worst, float(np.abs(model.com(x[0:8], x[8:16])[1]).max()))
        t = (k + 1) * plant.dt_s
        if k == int(2 * b / 0.01) - 1:      # phi2 = cos(0.5 t) starts held at pi/6
            assert plant.events == 0
            assert x[15] == 0.0 and x[7] == pytest.approx(math.pi / 6, abs=1e-12)
        if k == int(2 * b / 0.01) + 1:      # and leaves the clip at 2 acos(pi/6)
            assert plant.events == 1
            assert x[15] == pytest.approx(-0.5 * math.sin(0.5 * t), abs=1e-12)
    assert plant.events == 2
    assert worst < 1e-7
    a, ad, _ = plant.arm_profile(5.0)
    np.testing.assert_allclose(x[6:8], a, atol=1e-12)
    np.testing.assert_allclose(x[14:16], ad, atol=1e-12)


def test_arm_mount_offset_range_is_inclusive_plus_minus_2_m(tmp_path):
    ok = write(tmp_path, "model:\n  arm_mount_offset_m: [2.0, -2.0, 0.0]\n")
    assert UamParams.from_yaml(ok).arm_mount_offset_m == (2.0, -2.0, 0.0)
    for bad in ("[2.01, 0.0, 0.0]", "[0.0, -2.01, 0.0]"):
        p = write(tmp_path, f"model:\n  arm_mount_offset_m: {bad}\n")
        with pytest.raises(ConfigError, match="arm_mount_offset_m"):
            UamParams.from_yaml(p)


def test_arm_coupling_is_the_reaction_eq_13_leaves_out():
    """Plant.arm_coupling = -(M_za qdd_a + (C qd)_z - C^chi_zz qd_z) on (p, Phi), with C^chi
    the Coriolis matrix at arm rates 0 (Eq. 13); zero when the arm is still."""
    plant = Plant(P, actuation="full", arm="torque")
    model = UamModel(P)
    x = np.r_[0.1, -0.2, 0.3, 0.2, -0.1, 0.4, 0.5, -0.3, 0.3, 0.1, -0.2, 0.4, -0.3, 0.2, 0.8, -0.6]
    qdd_a = np.array([1.5, -2.0])
    M, C, _ = model.mcg(x[0:8], x[8:16])
    qd0 = x[8:16].copy()
    qd0[6:8] = 0.0
    _, C0, _ = model.mcg(x[0:8], qd0)
    want = -(M[0:6, 6:8] @ qdd_a + C[0:6, :] @ x[8:16] - C0[0:6, 0:6] @ x[8:14])
    np.testing.assert_allclose(plant.arm_coupling(x, qdd_a), want, rtol=1e-10, atol=1e-12)
    x[14:16] = 0.0
    np.testing.assert_allclose(plant.arm_coupling(x, np.zeros(2)), 0.0, atol=1e-12)


def test_paper_swing_profile_and_default_initial_state_closed_form():
    plant = Plant(P, actuation="full", arm="swing")
    for t in (0.0, 1.0, 2.5, 7.0):
        a, ad, add = plant.arm_profile(t)
        c = math.cos(0.5 * t)
        clipped = abs(c) > math.pi / 6
        np.testing.assert_allclose(a, [math.sin(0.5 * t),
                                       math.copysign(math.pi / 6, c) if clipped else c], atol=1e-12)
        np.testing.assert_allclose(ad, [0.5 * math.cos(0.5 * t),
                                        0.0 if clipped else -0.5 * math.sin(0.5 * t)], atol=1e-12)
        np.testing.assert_allclose(add[0], -0.25 * math.sin(0.5 * t), atol=1e-12)
    x0 = plant.initial_state()
    np.testing.assert_array_equal(x0[0:6], 0.0)
    np.testing.assert_array_equal(x0[8:14], 0.0)
    a, ad, _ = plant.arm_profile(0.0)
    np.testing.assert_allclose(x0[6:8], a)


def test_com_velocity_is_the_time_derivative_of_the_com():
    """com_kernel's cdot against central differences of c along q(t) = q + qd t, every rate
    nonzero (roll, pitch and yaw rates couple through omega_b = Q(Phi) Phidot, Eq. 2)."""
    model = UamModel(P.replace(arm_mount_offset_m=(0.03, 0.04, -0.02)))
    q = np.array([0.1, -0.2, 0.3, 0.4, -0.3, 0.7, 0.5, -0.4])
    qd = np.array([0.2, -0.1, 0.3, 0.6, -0.5, 0.8, 0.9, -0.7])
    h = 1e-6
    c_p = model.com(q + h * qd, qd)[0]
    c_m = model.com(q - h * qd, qd)[0]
    np.testing.assert_allclose(model.com(q, qd)[1], (c_p - c_m) / (2 * h), rtol=1e-7, atol=1e-9)


def test_swing_impulse_conserves_the_free_coordinates_generalised_momentum():
    """At a clip instant the joint rates jump; the impulse keeps M_b: qdot (the momentum of
    the six free coordinates) unchanged, here with the body rolled, pitched and yawed so
    that every coupling M[0:6, 6:8] is nonzero."""
    from uam_offboard.model.plant import PAPER_SWING, _swing_impulse

    sw = np.concatenate([PAPER_SWING.vector(), [12.0, 1.0]])
    t_ev = 2.0 * math.acos(math.pi / 6)                 # phi2 leaves its clip
    x = np.zeros(16)
    x[0:6] = [0.1, -0.2, 0.3, 0.3, -0.25, 0.6]
    x[8:14] = [0.2, -0.1, 0.05, 0.3, -0.2, 0.1]
    x[6], x[7] = math.sin(0.5 * t_ev), math.pi / 6     # on the profile, phi2 still clipped
    x[14], x[15] = 0.5 * math.cos(0.5 * t_ev), 0.0
    model = UamModel(P)
    M, _ = model.mass_gravity(x[0:8])
    assert np.count_nonzero(np.abs(M[0:6, 7]) > 1e-4) >= 5
    before = M[0:6] @ x[8:16]
    y = x.copy()
    _swing_impulse(t_ev, y, P.as_vector(), sw)
    assert y[15] == pytest.approx(-0.5 * math.sin(0.5 * t_ev), abs=1e-6)   # the jump
    np.testing.assert_allclose(M[0:6] @ y[8:16], before, rtol=1e-10, atol=1e-12)
    assert np.abs(y[8:14] - x[8:14]).min() > 1e-6      # every free rate takes its share
