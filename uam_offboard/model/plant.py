"""The plant: fixed-step RK4 integration of Eq. (11) with two actuation modes and three arm
modes, compiled with numba so that a 30 s run at 1 kHz takes a fraction of a second.

State x (16,) = [q (8), qdot (8)], q = [x, y, z, phi, theta, psi, phi1, phi2] in the z-up
world (NWU) with ZYX Euler angles.

Actuation (``u``):
- ``underactuated`` (the real vehicle): u = [thrust_n, tau_bx, tau_by, tau_bz, tau_j1, tau_j2]:
  collective thrust along the *actual* body z axis and body torques (FLU, N m). The
  generalised forces are tau_p = thrust R_b e3 and tau_Phi = Q(Phi)^T tau_b (power
  tau_b . omega_b = (Q^T tau_b) . Phidot, Eq. 2).
- ``full`` (the paper's idealised study): u = [tau_p (3), tau_Phi (3), tau_j (2)], generalised
  forces applied directly.
Plus ``tau_ext`` (8,), generalised external disturbances (Eq. 5; Eq. 39-40 use entries 0-5).

Arm (``arm``):
- ``torque``: joints are free coordinates driven by u's joint torques.
- ``swing``: the paper's prescribed motion phi1 = clip(A1 sin(w1 t), +-c1),
  phi2 = clip(A2 cos(w2 t), +-c2) as a kinematic constraint; the body feels its reaction
  through M and C. Where a clip switches on or off the joint velocity jumps: the step is
  split at the exact switching instant (solved in closed form) and the jump is applied as an
  impulse that conserves the generalised momentum of the free (body) coordinates:
  M_bb dqd_b + M_ba dqd_a = 0.
- ``servo``: the joints follow commanded angles as a critically damped second-order servo
  (a kinematic constraint too): qdd_a = wn^2 (cmd - q_a) - 2 zeta wn qd_a.
- ``fixed``: held at constant angles (``servo`` at rest).
The plant is deterministic: no randomness lives here (disturbance models own their seeds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard import _numba_cache
from uam_offboard.model._generated import deriv6_into, deriv6_thrust_into, mcg_into, mg_into
from uam_offboard.model.params import UamParams

_numba_cache.install()  # caches keyed by every kernel source (no manual wipe)

__all__ = ["Plant", "SwingProfile", "PAPER_SWING", "ACTUATION", "ARM_MODES"]

ACTUATION = {"underactuated": 0, "full": 1}
ARM_MODES = {"fixed": 0, "swing": 1, "servo": 2, "torque": 3}
_FIXED, _SWING, _SERVO, _TORQUE = 0, 1, 2, 3


@dataclass(frozen=True)
class SwingProfile:
    """phi1 = clip(amp1 sin(omega1 t), +-clip1), phi2 = clip(amp2 cos(omega2 t), +-clip2)."""

    amp1_rad: float = 1.0
    omega1_rad_s: float = 0.5
    clip1_rad: float = math.pi / 3
    amp2_rad: float = 1.0
    omega2_rad_s: float = 0.5
    clip2_rad: float = math.pi / 6

    def vector(self) -> np.ndarray:
        return np.array([self.amp1_rad, self.omega1_rad_s, self.clip1_rad,
                         self.amp2_rad, self.omega2_rad_s, self.clip2_rad])


PAPER_SWING = SwingProfile()  # Section 5: phi1 = sin(0.5t) in +-pi/3, phi2 = cos(0.5t) in +-pi/6


# --------------------------------------------------------------------------- numerics
@njit(cache=True, nogil=True)
def _chol_solve(A, b, n, out):
    """Solve A x = b for SPD A (leading n x n block) by Cholesky; A is not modified."""
    _chol_solve_ws(A, b, n, out, np.empty((8, 8)), np.empty(8))


@njit(cache=True, nogil=True)
def _chol_solve_ws(A, b, n, out, L, y):
    """:func:`_chol_solve` in the caller's workspace (``L`` 8 x 8, ``y`` 8): only the
    lower triangle of the leading n x n block of ``L`` is written and read, so its
    previous contents do not matter."""
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(s) if s > 0.0 else 1e-300
            else:
                L[i, j] = s / L[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def _swing_eval(t, sw, which, out, t_side=-1.0):
    """Profile of one joint: out = (angle, rate, accel); which 0 -> sin, 1 -> cos.

    ``t_side`` (if >= 0) decides which branch (clipped or not) applies: RK4 substeps end
    exactly on switching instants, and their last stage must use the substep's own branch.
    """
    out[0], out[1], out[2] = _swing_eval3(t, sw, which, t_side)


@njit(cache=True, nogil=True)
def _swing_eval3(t, sw, which, t_side=-1.0):
    """:func:`_swing_eval` returning (angle, rate, accel) as scalars (no array)."""
    A = sw[3 * which]
    w = sw[3 * which + 1]
    c = sw[3 * which + 2]
    if which == 0:
        f, fd, fdd = A * math.sin(w * t), A * w * math.cos(w * t), -A * w * w * math.sin(w * t)
    else:
        f, fd, fdd = A * math.cos(w * t), -A * w * math.sin(w * t), -A * w * w * math.cos(w * t)
    fs = f
    if t_side >= 0.0:
        fs = A * math.sin(w * t_side) if which == 0 else A * math.cos(w * t_side)
    if fs > c:
        return c, 0.0, 0.0
    if fs < -c:
        return -c, 0.0, 0.0
    return f, fd, fdd


@njit(cache=True, nogil=True)
def _swing_next_event(t, sw):
    """First clip switching instant strictly after t (inf if none)."""
    best = np.inf
    for which in range(2):
        A = abs(sw[3 * which])
        w = sw[3 * which + 1]
        c = sw[3 * which + 2]
        if A <= c or w <= 0.0:
            continue
        beta = math.asin(c / A) if which == 0 else math.acos(c / A)
        for b in (beta, -beta):  # |f| = c  <=>  w t = +-beta (mod pi)
            n = math.ceil((w * t - b) / math.pi)
            te = (b + n * math.pi) / w
            if te <= t + 1e-12:
                te = (b + (n + 1) * math.pi) / w
            if te < best:
                best = te
    return best


@njit(cache=True, nogil=True)
def _gen_force(x, u, tau_ext, act, tau):
    """Generalised force (8,) from the actuation input and the external disturbance."""
    if act == 0:
        ph, th, ps = x[3], x[4], x[5]
        cph, sph = math.cos(ph), math.sin(ph)
        cth, sth = math.cos(th), math.sin(th)
        cps, sps = math.cos(ps), math.sin(ps)
        T = u[0]
        tau[0] = T * (cps * sth * cph + sps * sph)  # thrust R_b e3
        tau[1] = T * (sps * sth * cph - cps * sph)
        tau[2] = T * (cth * cph)
        tbx, tby, tbz = u[1], u[2], u[3]
        # Q^T tau_b with Q = [[1,0,-sth],[0,cph,sph cth],[0,-sph,cph cth]]
        tau[3] = tbx
        tau[4] = cph * tby - sph * tbz
        tau[5] = -sth * tbx + sph * cth * tby + cph * cth * tbz
        tau[6] = u[4]
        tau[7] = u[5]
    else:
        for i in range(8):
            tau[i] = u[i]
    for i in range(8):
        tau[i] += tau_ext[i]


@njit(cache=True, nogil=True)
def _arm_accel(t, x, arm_mode, arm_prm, arm_cmd, qdd_a, t_side):
    if arm_mode == _SWING:
        qdd_a[0] = _swing_eval3(t, arm_prm, 0, t_side)[2]
        qdd_a[1] = _swing_eval3(t, arm_prm, 1, t_side)[2]
    elif arm_mode == _SERVO:
        wn, z = arm_prm[6], arm_prm[7]
        for j in range(2):
            qdd_a[j] = wn * wn * (arm_cmd[j] - x[6 + j]) - 2.0 * z * wn * x[14 + j]
    else:
        qdd_a[0] = 0.0
        qdd_a[1] = 0.0


@njit(cache=True, nogil=True)
def _deriv(t, x, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, xdot, t_side, ws8, ws88):
    """xdot = f(t, x). ``ws8`` (6, 8) and ``ws88`` (3, 8, 8) are scratch space (RK4
    evaluates this four times per step: no allocation per evaluation).

    A prescribed arm (fixed, swing, servo) takes one generated kernel that keeps every
    intermediate in registers (model/_generated.deriv6_*: M's body rows, G, C q-dot summed
    as it is formed, the arm's coupling, the unrolled 6 x 6 Cholesky); the underactuated
    generalised force is formed in it from the model's own sines and cosines. Each is the
    operations of :func:`deriv_reference` in the same order, so the same bits
    (tests/unit/test_physics_kernels.py)."""
    if arm_mode != _TORQUE:
        qa = ws8[5]
        _arm_accel(t, x, arm_mode, arm_prm, arm_cmd, qa, t_side)
        if act == 0:
            deriv6_thrust_into(x, prm, u, tau_ext, qa[0], qa[1], xdot)
        else:
            tau = ws8[1]
            _gen_force(x, u, tau_ext, act, tau)
            deriv6_into(x, prm, tau, qa[0], qa[1], xdot)
        return
    M = ws88[0]
    C = ws88[1]
    G = ws8[0]
    tau = ws8[1]
    rhs = ws8[2]
    qdd = ws8[3]
    _gen_force(x, u, tau_ext, act, tau)
    mcg_into(x[0:8], x[8:16], prm, M, C, G)
    for i in range(8):
        s = tau[i] - G[i]
        for j in range(8):
            s -= C[i, j] * x[8 + j]
        rhs[i] = s
    _chol_solve_ws(M, rhs, 8, qdd, ws88[2], ws8[4])
    for i in range(8):
        xdot[i] = x[8 + i]
        xdot[8 + i] = qdd[i]


@njit(cache=True, nogil=True)
def deriv_reference(t, x, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, xdot, t_side):
    """The plant's right-hand side in its first form, kept as the reference the fast one is
    tested against bit for bit (tests/unit/test_physics_kernels.py): the full M, C, G of
    ``mcg_into``, the generalised force of ``_gen_force``, C q-dot summed through the
    stored C and the looped Cholesky solve, for every actuation and arm mode."""
    M = np.empty((8, 8))
    C = np.empty((8, 8))
    G = np.empty(8)
    mcg_into(x[0:8], x[8:16], prm, M, C, G)
    tau = np.empty(8)
    _gen_force(x, u, tau_ext, act, tau)
    rhs = np.empty(8)
    for i in range(8):
        s = tau[i] - G[i]
        for j in range(8):
            s -= C[i, j] * x[8 + j]
        rhs[i] = s
    qdd = np.empty(8)
    if arm_mode == _TORQUE:
        _chol_solve(M, rhs, 8, qdd)
    else:
        qa = np.empty(8)
        _arm_accel(t, x, arm_mode, arm_prm, arm_cmd, qa, t_side)
        for i in range(6):
            rhs[i] -= M[i, 6] * qa[0] + M[i, 7] * qa[1]
        _chol_solve(M, rhs, 6, qdd)
        qdd[6] = qa[0]
        qdd[7] = qa[1]
    for i in range(8):
        xdot[i] = x[8 + i]
        xdot[8 + i] = qdd[i]


@njit(cache=True, nogil=True)
def _rk4(t, x, h, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out, ws16, ws8, ws88):
    """One RK4 step; ``ws16`` (5, 16), ``ws8``, ``ws88``: scratch space (see _deriv)."""
    k1 = ws16[0]
    k2 = ws16[1]
    k3 = ws16[2]
    k4 = ws16[3]
    tmp = ws16[4]
    tm = t + 0.5 * h  # the substep's branch of the clipped swing
    _deriv(t, x, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k1, tm, ws8, ws88)
    for i in range(16):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    _deriv(t + 0.5 * h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k2, tm, ws8,
           ws88)
    for i in range(16):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    _deriv(t + 0.5 * h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k3, tm, ws8,
           ws88)
    for i in range(16):
        tmp[i] = x[i] + h * k3[i]
    _deriv(t + h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k4, tm, ws8, ws88)
    for i in range(16):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, nogil=True)
def rk4_reference(t, x, h, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out):
    """One RK4 step on :func:`deriv_reference` (the reference of :func:`_rk4`)."""
    k1 = np.empty(16)
    k2 = np.empty(16)
    k3 = np.empty(16)
    k4 = np.empty(16)
    tmp = np.empty(16)
    tm = t + 0.5 * h
    deriv_reference(t, x, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k1, tm)
    for i in range(16):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    deriv_reference(t + 0.5 * h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k2, tm)
    for i in range(16):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    deriv_reference(t + 0.5 * h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k3, tm)
    for i in range(16):
        tmp[i] = x[i] + h * k3[i]
    deriv_reference(t + h, tmp, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, k4, tm)
    for i in range(16):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, nogil=True)
def _swing_impulse(t, x, prm, sw):
    """Apply the velocity jump of the clipped swing at instant t (momentum of the free
    coordinates conserved): M_bb dqd_b = -M_ba dqd_a."""
    after = np.empty(3)
    dqa = np.empty(2)
    eps = 1e-9
    for j in range(2):
        _swing_eval(t + eps, sw, j, after)
        dqa[j] = after[1] - x[14 + j]
    M = np.empty((8, 8))
    C = np.empty((8, 8))
    G = np.empty(8)
    mcg_into(x[0:8], x[8:16], prm, M, C, G)
    rhs = np.empty(8)
    for i in range(6):
        rhs[i] = -(M[i, 6] * dqa[0] + M[i, 7] * dqa[1])
    dqb = np.empty(8)
    _chol_solve(M, rhs, 6, dqb)
    for i in range(6):
        x[8 + i] += dqb[i]
    tmp = np.empty(3)
    for j in range(2):
        _swing_eval(t + eps, sw, j, tmp)
        x[6 + j] = tmp[0]
        x[14 + j] = tmp[1]


@njit(cache=True, nogil=True)
def _step(t, x, dt, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out):
    """One plant step of dt from t (splitting at swing clip events). Returns #events."""
    return _step_ws(t, x, dt, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out,
                    np.empty((6, 16)), np.empty((6, 8)), np.empty((3, 8, 8)))


@njit(cache=True, nogil=True)
def _step_ws(t, x, dt, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out, ws16, ws8, ws88):
    """:func:`_step` in the caller's scratch space (``ws16`` (6, 16), ``ws8`` (6, 8),
    ``ws88`` (3, 8, 8); contents irrelevant): a loop of many steps allocates it once."""
    for i in range(16):
        out[i] = x[i]
    nev = 0
    tc = t
    t_end = t + dt
    cur = ws16[5]
    while True:
        te = _swing_next_event(tc, arm_prm) if arm_mode == _SWING else np.inf
        stop = te if te < t_end - 1e-12 else t_end
        h = stop - tc
        if h > 1e-12:
            for i in range(16):
                cur[i] = out[i]
            _rk4(tc, cur, h, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, out, ws16, ws8,
                 ws88)
        tc = stop
        if arm_mode == _SWING:
            if stop < t_end:
                _swing_impulse(stop, out, prm, arm_prm)
                nev += 1
            else:
                for j in range(2):  # pin the constrained coordinates to the exact profile
                    a, ad, _ = _swing_eval3(t_end, arm_prm, j)
                    out[6 + j] = a
                    out[14 + j] = ad
        if stop >= t_end:
            break
    return nev


@njit(cache=True, nogil=True)
def _simulate_const(t0, x0, dt, n, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, traj):
    x = x0.copy()
    nxt = np.empty(16)
    t = t0
    nev = 0
    for k in range(n):
        nev += _step(t, x, dt, u, tau_ext, prm, act, arm_mode, arm_prm, arm_cmd, nxt)
        x[:] = nxt
        t = t0 + (k + 1) * dt
        traj[k, :] = x
    return nev


@njit(cache=True, nogil=True)
def arm_coupling_kernel(x, qdd_arm, prm, out):
    """Generalised force on (p, Phi) that the moving arm adds beyond the paper's Eq. (13)
    model (which sets the arm rates to zero): -(M_za qdd_a + (C qd)_z - C_zz|_{phidot=0} qd_z).
    This is the 'internal coupling' part of the lumped disturbance (truth for reports)."""
    M = np.empty((8, 8))
    C = np.empty((8, 8))
    G = np.empty(8)
    mcg_into(x[0:8], x[8:16], prm, M, C, G)
    C0 = np.empty((8, 8))
    xd0 = x[8:16].copy()
    xd0[6] = 0.0
    xd0[7] = 0.0
    mcg_into(x[0:8], xd0, prm, M, C0, G)
    for i in range(6):
        s = M[i, 6] * qdd_arm[0] + M[i, 7] * qdd_arm[1]
        for j in range(8):
            s += C[i, j] * x[8 + j]
        for j in range(6):
            s -= C0[i, j] * x[8 + j]
        out[i] = -s


class Plant:
    """Fixed-step RK4 plant (default 1 ms) of the 8-DoF aerial manipulator.

    >>> plant = Plant(UamParams.paper(), actuation="full", arm="swing")
    >>> x = plant.initial_state()
    >>> x = plant.step(0.0, x, plant.hover_input(x))
    """

    def __init__(self, params: UamParams | None = None, *, dt_s: float = 1e-3,
                 actuation: str = "underactuated", arm: str = "swing",
                 swing: SwingProfile = PAPER_SWING, arm_fixed_rad=(0.0, 0.0),
                 servo_wn_rad_s: float = 12.0, servo_zeta: float = 1.0):
        if actuation not in ACTUATION:
            raise ValueError(f"actuation: expected one of {list(ACTUATION)}, got {actuation!r}")
        if arm not in ARM_MODES:
            raise ValueError(f"arm: expected one of {list(ARM_MODES)}, got {arm!r}")
        if not (0.0 < dt_s <= 0.05):
            raise ValueError(f"dt_s: expected 0 < dt_s <= 0.05 s, got {dt_s!r}")
        self.params = params or UamParams.paper()
        self.prm = self.params.as_vector()
        self.dt_s = float(dt_s)
        self.actuation = actuation
        self.arm = arm
        self._act = ACTUATION[actuation]
        self._arm_mode = ARM_MODES[arm]
        self.swing = swing
        # arm parameter vector: swing (6), servo wn, zeta
        self.arm_prm = np.concatenate([swing.vector(), [servo_wn_rad_s, servo_zeta]])
        self.arm_cmd_rad = np.asarray(arm_fixed_rad, dtype=np.float64).copy()
        self.events = 0
        self._zero8 = np.zeros(8)

    @property
    def n_inputs(self) -> int:
        return 6 if self._act == 0 else 8

    def arm_profile(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angle, rate, accel) of the prescribed swing at t (rad, rad/s, rad/s^2)."""
        out = np.empty((2, 3))
        for j in range(2):
            _swing_eval(float(t_s), self.arm_prm, j, out[j])
        return out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy()

    def initial_state(self, pos_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0),
                      t_s: float = 0.0) -> np.ndarray:
        """Body at rest at pos/attitude; arm on its profile at t (swing) or at its command."""
        x = np.zeros(16)
        x[0:3] = pos_m
        x[3:6] = euler_rad
        if self._arm_mode == _SWING:
            a, ad, _ = self.arm_profile(t_s)
            x[6:8] = a
            x[14:16] = ad
        else:
            x[6:8] = self.arm_cmd_rad
        return x

    def hover_input(self, x: np.ndarray) -> np.ndarray:
        """Input that balances gravity at state x with zero rates (for tests and demos)."""
        M = np.empty((8, 8))
        G = np.empty(8)
        mg_into(np.ascontiguousarray(x[0:8], dtype=np.float64), self.prm, M, G)
        if self._act == 1:
            return G.copy()
        u = np.zeros(6)
        u[0] = G[2]  # level body: thrust along z balances the z gravity
        # body torques that balance the arm's gravity moment: tau_Phi = Q^T tau_b -> solve
        ph, th = x[3], x[4]
        Q = np.array([[1.0, 0.0, -math.sin(th)],
                      [0.0, math.cos(ph), math.sin(ph) * math.cos(th)],
                      [0.0, -math.sin(ph), math.cos(ph) * math.cos(th)]])
        u[1:4] = np.linalg.solve(Q.T, G[3:6])
        u[4:6] = G[6:8]
        return u

    def step(self, t_s: float, x: np.ndarray, u: np.ndarray, tau_ext: np.ndarray | None = None,
             arm_cmd_rad: np.ndarray | None = None) -> np.ndarray:
        """Advance one step of dt_s from t_s; returns the new state (a new array)."""
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.shape[0] < self.n_inputs:
            raise ValueError(f"u: expected {self.n_inputs} inputs for {self.actuation}, "
                             f"got shape {u.shape}")
        if u.shape[0] < 8:
            u = np.concatenate([u, np.zeros(8 - u.shape[0])])
        te = self._zero8 if tau_ext is None else np.ascontiguousarray(tau_ext, dtype=np.float64)
        if te.shape[0] < 8:
            te = np.concatenate([te, np.zeros(8 - te.shape[0])])
        if arm_cmd_rad is not None:
            self.arm_cmd_rad[:] = arm_cmd_rad
        out = np.empty(16)
        self.events += _step(float(t_s), np.ascontiguousarray(x, dtype=np.float64),
                             self.dt_s, u, te, self.prm, self._act, self._arm_mode,
                             self.arm_prm, self.arm_cmd_rad, out)
        return out

    def simulate_constant(self, x0: np.ndarray, u: np.ndarray, duration_s: float,
                          tau_ext: np.ndarray | None = None, t0_s: float = 0.0) -> np.ndarray:
        """Open-loop run with a constant input: trajectory (n, 16) after each step."""
        n = int(round(duration_s / self.dt_s))
        u = np.asarray(u, dtype=np.float64)
        u8 = np.zeros(8)
        u8[: u.shape[0]] = u
        te = np.zeros(8) if tau_ext is None else np.asarray(tau_ext, dtype=np.float64)
        traj = np.empty((n, 16))
        self.events += _simulate_const(float(t0_s), np.asarray(x0, dtype=np.float64), self.dt_s, n, u8, te,
                        self.prm, self._act, self._arm_mode, self.arm_prm, self.arm_cmd_rad,
                        traj)
        return traj

    def arm_coupling(self, x: np.ndarray, qdd_arm: np.ndarray) -> np.ndarray:
        """Arm reaction on (p, Phi) beyond Eq. (13)'s model, generalised force (6,)."""
        out = np.empty(6)
        arm_coupling_kernel(np.asarray(x, dtype=np.float64),
                            np.asarray(qdd_arm, dtype=np.float64), self.prm, out)
        return out
