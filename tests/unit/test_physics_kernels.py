"""The physics' speed work (issue 13 item 5) changes no number: every new kernel against the
form it replaced, bit for bit, and a seeded polygon flight on the old forms against the new.

The old forms are kept as references: ``plant.deriv_reference`` / ``plant.rk4_reference``
(the full ``mcg_into`` path: M, C, G stored, C q-dot summed through C, the looped Cholesky),
the estimator's computing path (its per-step constants evaluated every step), and here the
array forms of the rate and attitude loops and of the estimator's noise refill as they were.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

import uam_offboard.sim.vehicle as vehicle_mod
from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.mission import load_mission
from uam_offboard.model import _generated as gen
from uam_offboard.model import plant as P
from uam_offboard.model.params import UamParams
from uam_offboard.sim import attitude_control as A
from uam_offboard.sim import estimator as E
from uam_offboard.sim.attitude_control import AttitudeControlParams, quat_mul_nb
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import SimVehicle

POLYGON = str(__import__("pathlib").Path(__file__).resolve().parents[2] / "missions" /
              "polygon_1m8.yaml")
PRM = UamParams.paper().as_vector()


def _same(a, b) -> bool:
    """Equal to the last bit, signs of zero included."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True)) and bool(
        np.array_equal(np.signbit(a), np.signbit(b)))


def _states(n, seed=0):
    """Seeded states across the flight envelope and beyond (tilts to 80 deg, fast rates)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 16))
    x[:, 0:3] = rng.normal(scale=3.0, size=(n, 3))
    x[:, 3:5] = rng.uniform(-1.4, 1.4, size=(n, 2))
    x[:, 5] = rng.uniform(-math.pi, math.pi, size=n)
    x[:, 6:8] = rng.uniform(-2.0, 2.0, size=(n, 2))
    x[:, 8:16] = rng.normal(scale=2.0, size=(n, 8))
    x[0, 8:16] = 0.0                       # at rest (signed zeros through C q-dot)
    return x


def _inputs(rng, act):
    u = np.zeros(8)
    if act == 0:
        u[0:4] = (rng.uniform(0.0, 60.0), *rng.normal(scale=2.0, size=3))
    else:
        u[:] = rng.normal(scale=10.0, size=8)
    return u, rng.normal(scale=3.0, size=8)


# ----------------------------------------------------------------------- the plant
@pytest.mark.parametrize("act", [0, 1])
@pytest.mark.parametrize("arm", ["fixed", "swing", "servo", "torque"])
def test_the_plants_rhs_equals_the_full_mcg_form(act, arm):
    mode = P.ARM_MODES[arm]
    arm_prm = np.concatenate([P.PAPER_SWING.vector(), [12.0, 1.0]])
    rng = np.random.default_rng(1)
    ws8, ws88 = np.full((6, 8), np.nan), np.full((3, 8, 8), 7.0)     # dirty scratch
    for x in _states(400):
        u, te = _inputs(rng, act)
        cmd = rng.uniform(-1.0, 1.0, size=2)
        t = rng.uniform(0.0, 30.0)
        new, ref = np.empty(16), np.empty(16)
        P._deriv(t, x, u, te, PRM, act, mode, arm_prm, cmd, new, t, ws8, ws88)
        P.deriv_reference(t, x, u, te, PRM, act, mode, arm_prm, cmd, ref, t)
        assert _same(new, ref)


@njit
def _step_reference(t, x, dt, u, te, prm, act, arm_mode, arm_prm, arm, out):
    """model/plant._step_ws as it was, on rk4_reference."""
    for i in range(16):
        out[i] = x[i]
    tc = t
    t_end = t + dt
    cur = np.empty(16)
    tmp = np.empty(3)
    while True:
        tev = P._swing_next_event(tc, arm_prm) if arm_mode == 1 else np.inf
        stop = tev if tev < t_end - 1e-12 else t_end
        h = stop - tc
        if h > 1e-12:
            for i in range(16):
                cur[i] = out[i]
            P.rk4_reference(tc, cur, h, u, te, prm, act, arm_mode, arm_prm, arm, out)
        tc = stop
        if arm_mode == 1:
            if stop < t_end:
                P._swing_impulse(stop, out, prm, arm_prm)
            else:
                for j in range(2):
                    P._swing_eval(t_end, arm_prm, j, tmp)
                    out[6 + j] = tmp[0]
                    out[14 + j] = tmp[1]
        if stop >= t_end:
            break


@pytest.mark.parametrize("act", [0, 1])
@pytest.mark.parametrize("arm", ["swing", "servo", "torque"])
def test_rk4_and_the_plant_step_equal_the_reference(act, arm):
    mode = P.ARM_MODES[arm]
    arm_prm = np.concatenate([P.PAPER_SWING.vector(), [12.0, 1.0]])
    rng = np.random.default_rng(2)
    ws16, ws8, ws88 = np.empty((6, 16)), np.empty((6, 8)), np.empty((3, 8, 8))
    for x in _states(200, seed=3):
        u, te = _inputs(rng, act)
        cmd = rng.uniform(-1.0, 1.0, size=2)
        t = rng.uniform(0.0, 30.0)
        a, b = np.empty(16), np.empty(16)
        P._rk4(t, x, 1e-3, u, te, PRM, act, mode, arm_prm, cmd, a, ws16, ws8, ws88)
        P.rk4_reference(t, x, 1e-3, u, te, PRM, act, mode, arm_prm, cmd, b)
        assert _same(a, b)
        # the step (h = (t + dt) - t, split at the swing's clip events, the arm pinned)
        P._step_ws(t, x, 1e-3, u, te, PRM, act, mode, arm_prm, cmd, a, ws16, ws8, ws88)
        _step_reference(t, x, 1e-3, u, te, PRM, act, mode, arm_prm, cmd, b)
        assert _same(a, b)


def test_the_generated_rhs_kernels_are_the_reference_and_touch_only_xdot():
    sw = np.concatenate([P.PAPER_SWING.vector(), [12.0, 1.0]])
    rng = np.random.default_rng(4)
    for x in _states(300, seed=5):
        t = rng.uniform(0.0, 30.0)
        qa = [P._swing_eval3(t, sw, j, t)[2] for j in range(2)]    # the swing's accelerations
        for act in (0, 1):
            u, te = _inputs(rng, act)
            x0 = x.copy()
            a, b = np.full(16, np.nan), np.empty(16)
            if act == 0:
                gen.deriv6_thrust_into(x, PRM, u, te, qa[0], qa[1], a)
            else:
                gen.deriv6_into(x, PRM, u + te, qa[0], qa[1], a)     # full: tau = u + tau_ext
            P.deriv_reference(t, x, u, te, PRM, act, P.ARM_MODES["swing"], sw, sw[0:2], b, t)
            assert _same(a, b) and _same(x, x0)


def test_the_swing_profile_in_scalars_is_the_array_form():
    sw = P.PAPER_SWING.vector()
    out = np.empty(3)
    for t in np.linspace(0.0, 40.0, 4001):
        for which in (0, 1):
            for side in (-1.0, t, t + 0.0005):
                P._swing_eval(t, sw, which, out, side)
                assert _same(np.array(P._swing_eval3(t, sw, which, side)), out)


# ----------------------------------------------------------------------- PX4's loops
@njit
def _rate_control_array_form(rate_sp, rate, st, gains, inertia, tau_max, dt, landed, tau_out):
    # sim/attitude_control.rate_control as it was (scratch arrays Iw, alpha)
    fc = gains[19]
    a = 1.0 - math.exp(-2.0 * math.pi * fc * dt)
    Iw = np.empty(3)
    for i in range(3):
        Iw[i] = inertia[i] * rate[i]
    alpha = np.empty(3)
    for i in range(3):
        err = rate_sp[i] - rate[i]
        d_raw = (rate[i] - st[3 + i]) / dt
        st[6 + i] += a * (d_raw - st[6 + i])
        st[3 + i] = rate[i]
        alpha[i] = gains[7 + i] * err + st[i] - gains[13 + i] * st[6 + i]
        if landed:
            st[i] = 0.0
        else:
            if not ((st[9 + i] > 0.0 and err > 0.0) or (st[9 + i] < 0.0 and err < 0.0)):
                f = err / math.radians(400.0)
                f = max(0.0, 1.0 - f * f)
                lim = gains[16 + i]
                st[i] = min(max(st[i] + f * gains[10 + i] * err * dt, -lim), lim)
    tau_out[0] = inertia[0] * alpha[0] + rate[1] * Iw[2] - rate[2] * Iw[1]
    tau_out[1] = inertia[1] * alpha[1] + rate[2] * Iw[0] - rate[0] * Iw[2]
    tau_out[2] = inertia[2] * alpha[2] + rate[0] * Iw[1] - rate[1] * Iw[0]
    for i in range(3):
        if tau_out[i] > tau_max[i]:
            tau_out[i] = tau_max[i]
            st[9 + i] = 1.0
        elif tau_out[i] < -tau_max[i]:
            tau_out[i] = -tau_max[i]
            st[9 + i] = -1.0
        else:
            st[9 + i] = 0.0


@njit
def _attitude_rate_setpoint_array_form(q, qd, yawrate_ff, gains, out_rate):
    # sim/attitude_control.attitude_rate_setpoint as it was (nine scratch arrays)
    ez = np.empty(3)
    ezd = np.empty(3)
    A._dcm_z(q, ez)
    A._dcm_z(qd, ezd)
    qred = np.empty(4)
    A._quat_two_vectors(ez, ezd, qred)
    tmp = np.empty(4)
    if abs(qred[1]) > 1.0 - 1e-5 or abs(qred[2]) > 1.0 - 1e-5:
        for i in range(4):
            tmp[i] = qd[i]
    else:
        quat_mul_nb(qred, q, tmp)
    for i in range(4):
        qred[i] = tmp[i]
    qc = np.empty(4)
    qc[0], qc[1], qc[2], qc[3] = qred[0], -qred[1], -qred[2], -qred[3]
    qmix = np.empty(4)
    quat_mul_nb(qc, qd, qmix)
    if qmix[0] < 0.0:
        for i in range(4):
            qmix[i] = -qmix[i]
    yw = gains[3]
    w = min(max(qmix[0], -1.0), 1.0)
    z = min(max(qmix[3], -1.0), 1.0)
    qy = np.empty(4)
    qy[0], qy[1], qy[2], qy[3] = math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))
    qdn = np.empty(4)
    quat_mul_nb(qred, qy, qdn)
    qc[0], qc[1], qc[2], qc[3] = q[0], -q[1], -q[2], -q[3]
    qe = np.empty(4)
    quat_mul_nb(qc, qdn, qe)
    sgn = 1.0 if qe[0] >= 0.0 else -1.0
    for i in range(3):
        p = gains[i]
        if i == 2:
            p = p / yw if yw > 1e-4 else 0.0
        out_rate[i] = 2.0 * sgn * qe[1 + i] * p
    if math.isfinite(yawrate_ff):
        w0, x0, y0, z0 = q[0], q[1], q[2], q[3]
        out_rate[0] += 2.0 * (x0 * z0 - w0 * y0) * yawrate_ff
        out_rate[1] += 2.0 * (y0 * z0 + w0 * x0) * yawrate_ff
        out_rate[2] += (w0 * w0 - x0 * x0 - y0 * y0 + z0 * z0) * yawrate_ff
    for i in range(3):
        lim = gains[4 + i]
        out_rate[i] = min(max(out_rate[i], -lim), lim)


def _unit(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_the_attitude_loop_in_scalars_is_the_array_form():
    rng = np.random.default_rng(7)
    g = AttitudeControlParams().vector()
    g0 = g.copy()
    g0[3] = 0.0                            # yaw weight 0: the yaw gain branch
    for k in range(3000):
        q, qd = _unit(rng), _unit(rng)
        if k % 10 == 0:
            qd = -q if k % 20 == 0 else np.array([q[0], q[1], q[2], -q[3]])  # opposite tilts
        ff = np.nan if k % 3 else rng.normal()
        for gains in (g, g0):
            a, b = np.empty(3), np.empty(3)
            A.attitude_rate_setpoint(q, qd, ff, gains, a)
            _attitude_rate_setpoint_array_form(q, qd, ff, gains, b)
            assert _same(a, b)


def test_the_rate_loop_without_scratch_is_the_array_form():
    rng = np.random.default_rng(8)
    g = AttitudeControlParams().vector()
    inertia, tmax = np.array([1.24, 1.24, 2.48]), np.array([31.0, 31.0, 19.8])
    st1 = np.zeros(12)
    st2 = np.zeros(12)
    for k in range(5000):
        sp, rate = rng.normal(scale=2.0, size=3), rng.normal(scale=2.0, size=3)
        landed = k % 17 == 0
        a, b = np.empty(3), np.empty(3)
        A.rate_control(sp, rate, st1, g, inertia, tmax, 1e-3, landed, a)
        _rate_control_array_form(sp, rate, st2, g, inertia, tmax, 1e-3, landed, b)
        assert _same(a, b) and _same(st1, st2)


# ----------------------------------------------------------------------- the estimator
@njit
def _estimator_computing(x, dt, es, hist, ep, nz):
    """The estimator with its per-step constants evaluated every step (the first form)."""
    ep2 = ep.copy()
    ep2[E.P_DT] = -1.0
    E.estimator_update_nb(x, dt, es, hist, ep2, nz)


@pytest.mark.parametrize("profile", ["indoor_mocap", "gps_outdoor"])
def test_the_estimators_step_constants_change_no_bit(profile):
    p = E.sensor_profile(profile)
    ep = p.vector(1e-3)
    assert ep[E.P_DT] == 1e-3
    rng = np.random.default_rng(9)
    x = _states(1, seed=10)[0]
    h1, h2 = np.zeros((p.history_len(1e-3), 10)), np.zeros((p.history_len(1e-3), 10))
    e1, e2 = np.zeros(E.EST_LEN), np.zeros(E.EST_LEN)
    E.estimator_reset_nb(x, e1, h1, ep)
    E.estimator_reset_nb(x, e2, h2, ep)
    for _ in range(3000):
        x = x + rng.normal(scale=1e-3, size=16)
        nz = rng.standard_normal(E.EST_NOISE_COLS) * 40.0     # large: the 3-sigma clips
        E.estimator_update_nb(x, 1e-3, e1, h1, ep, nz)
        _estimator_computing(x, 1e-3, e2, h2, ep, nz)
        assert _same(e1, e2)
    assert np.any(np.abs(e1[E.E_BG:E.E_BG + 3]) == 3.0 * ep[E.P_SG])   # the clip was hit


def test_the_noise_store_gives_the_rows_of_stacked_blocks():
    class Stacked:                         # EstimatorNoise.ensure as it was
        def __init__(self, seed):
            self.rng = np.random.default_rng([int(seed), 0x45535431])
            self.buf = np.zeros((0, E.EST_NOISE_COLS))
            self.i = 0

        def ensure(self, rows):
            if self.buf.shape[0] - self.i >= rows:
                return
            need = rows - (self.buf.shape[0] - self.i)
            blocks = -(-need // E.EstimatorNoise.BLOCK)
            fresh = self.rng.standard_normal((blocks * E.EstimatorNoise.BLOCK, E.EST_NOISE_COLS))
            self.buf = np.ascontiguousarray(np.vstack([self.buf[self.i:], fresh]))
            self.i = 0

    rng = np.random.default_rng(11)
    new, old = E.EstimatorNoise(5), Stacked(5)
    for k in range(300):
        rows = int(rng.choice([1, 11, 1001, 4097, 9000])) if k % 7 else 20000
        new.ensure(rows)
        old.ensure(rows)
        assert new.buf.flags.c_contiguous
        assert _same(new.buf[new.i:], old.buf[old.i:])
        take = int(rng.integers(0, rows + 1))
        new.i += take
        old.i += take


# ----------------------------------------------------------------------- whole flights
_REF_KERNEL = {}


def _reference_advance():
    """SimVehicle's kernel on the first forms: the plant's full-mcg RK4, the estimator's
    computing path, the array forms of the rate and attitude loops."""
    if "k" in _REF_KERNEL:
        return _REF_KERNEL["k"]
    import inspect
    src = inspect.getsource(vehicle_mod._advance.py_func)
    swaps = (
        ("        _step_ws(t, x, dt, u, te, prm, 0, arm_mode, arm_prm, arm, out, ws16, ws8, ws88)\n",
         "        _step_reference(t, x, dt, u, te, prm, 0, arm_mode, arm_prm, arm, out)\n"),
        ("estimator_update_nb(x, dt, es, hist, ep, enoise[eni])",
         "_estimator_computing(x, dt, es, hist, ep, enoise[eni])"),
        ("rate_control(ctl[K_RATESP", "_rate_control_array_form(ctl[K_RATESP"),
        ("attitude_rate_setpoint(q, ctl", "_attitude_rate_setpoint_array_form(q, ctl"),
    )
    for a, b in swaps:
        assert src.count(a) == 1, a
        src = src.replace(a, b)
    ns = dict(vars(vehicle_mod))
    ns.update(_step_reference=_step_reference,
              _estimator_computing=_estimator_computing,
              _rate_control_array_form=_rate_control_array_form,
              _attitude_rate_setpoint_array_form=_attitude_rate_setpoint_array_form)
    exec(compile(src.replace("@njit(cache=True, nogil=True)", "@njit(nogil=True)"),
                 "<reference _advance>", "exec"), ns)
    _REF_KERNEL["k"] = ns["_advance"]
    return ns["_advance"]


@pytest.mark.parametrize("sensors,arm", [("indoor_mocap", "servo"), ("gps_outdoor", "swing"),
                                         ("ideal", "servo")])
def test_a_seeded_20_s_flight_is_the_same_on_the_first_forms(monkeypatch, sensors, arm):
    def fly():
        v = SimVehicle(UamParams.paper(), PropulsionParams(), wind_gear=2, turbulence=True,
                       disturbance="paper", arm_mode=arm, seed=21, sensors=sensors)
        v.command_arm(np.array([0.6, -0.5]))
        v.command_position(np.array([0.0, 0.0, -1.8]), max_speed_m_s=1.5)
        states = []
        for k in range(2000):              # 20 s at 100 Hz: take-off, hold, a side, land
            if k == 600:
                v.command_position(np.array([1.0, 0.5, -1.8]))
            if k == 1000:
                v.command_attitude(np.array([0.9995, 0.02, -0.02, 0.01]), 0.52)
            if k == 1300:
                v.command_position(np.array([1.0, 0.5, np.nan]), np.array([np.nan, np.nan, 0.7]))
            v.step(10)
            states.append(np.concatenate([v._x, v._es, v._ctl, v._land]))
        return np.array(states)

    new = fly()
    monkeypatch.setattr(vehicle_mod, "_advance", _reference_advance())
    old = fly()
    assert _same(new, old)
    z = new[:, 2]
    assert z.max() > 1.5 and z[-1] < z.max() - 0.5          # it took off and came down


def test_the_polygon_flies_the_same_errors_on_the_first_forms(monkeypatch):
    m = load_mission(POLYGON)
    opts = OfflineOptions(keep_trace=True, land=False, seed=3)
    new = fly_offline(m, options=opts)
    monkeypatch.setattr(vehicle_mod, "_advance", _reference_advance())
    old = fly_offline(m, options=opts)
    assert new["completed"] and old["completed"]
    for k in ("mean_abs_error_m", "max_abs_error_m", "rms_error_m", "convergence_time_s",
              "tracking_samples", "phases"):
        assert new[k] == old[k], k
    for k in ("t_s", "e_m", "f_hat_m_s2", "tilt_deg"):
        assert _same(new["trace"][k], old["trace"][k]), k
    # the brief's bar, computed both ways (met with room: the two are the same numbers)
    assert np.max(np.abs(np.subtract(new["mean_abs_error_m"], old["mean_abs_error_m"]))) <= 1e-6
