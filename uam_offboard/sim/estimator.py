"""The simulator's state estimate: what PX4's EKF2 (and its gyro pipeline) would report, as
truth + slowly wandering bias + noise + delay, with named sensor profiles. Pure numbers (numpy
and numba kernels, no sockets, no clock); :class:`~uam_offboard.sim.vehicle.SimVehicle` steps
it once per physics step inside its kernel, and its inner loops (position, attitude and rate
control, land detection) read the estimate, never the truth.

Error model, per physics step dt (z-up world NWU, body FLU, like the plant):

- position and velocity: a critically damped second-order Gauss-Markov error ``e_p`` per
  world axis (natural frequency 1/tau) so that the velocity error is exactly its derivative
  ``e_v = de_p/dt`` (an EKF's position and velocity errors are consistent: a wandering
  position bias comes with the velocity error that moves it); stationary std ``sigma_p`` and
  ``sigma_p / tau``; clipped at ``bias_bound_sigma`` x sigma. On top: white noise per axis.
  Both read the truth ``delay_posvel_s`` old (a ring buffer).
- attitude: a first-order Gauss-Markov bias per body axis (roll, pitch, yaw) plus white noise,
  applied as a small body rotation to the truth ``delay_att_s`` old.
- body rates (what PX4's rate controller reads, ``vehicle_angular_velocity``): gyro = truth +
  residual bias (first-order Gauss-Markov: what EKF2's gyro-bias estimate leaves) + white
  noise, then PX4's 2nd-order Butterworth low-pass at ``gyro_cutoff_hz`` (IMU_GYRO_CUTOFF).
  The filter is the rates' delay (about 1 / (2 pi f_c) x 1.4: 5.6 ms at 40 Hz).

The ``ideal`` profile reports the truth exactly (no filter, no delay): bit-identical to a
simulator without an estimator. All randomness comes from a seeded numpy Generator drawn in
fixed blocks (:class:`EstimatorNoise`), so the same seed gives the same estimate whatever the
``step(n)`` chunking. Where each number of the profiles comes from: docs/simulator_physics.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from uam_offboard.config import param

__all__ = ["EstimatorParams", "SENSOR_PROFILES", "DEFAULT_SENSOR_PROFILE", "sensor_profile",
           "EstimatorNoise", "estimator_update_nb", "euler_quat_nb", "EST_LEN", "EST_NOISE_COLS",
           "E_POS", "E_VEL", "E_Q", "E_OM", "E_BP", "E_BV", "E_BA", "E_BG"]

# estimator state layout (es)
E_POS, E_VEL, E_Q, E_OM = 0, 3, 6, 10          # the estimate: pos, vel (z-up), q (w x y z), omega
E_BP, E_BV, E_BA, E_BG = 13, 16, 19, 22         # position error, its rate, attitude, gyro bias
E_LPF = 25                                      # 3 axes x (x1, x2, y1, y2) biquad state
E_RING = 37                                     # ring buffer write index
EST_LEN = 38
HIST_COLS = 10                                  # pos(3) vel(3) q(4)
EST_NOISE_COLS = 21  # white: pos 3, vel 3, att 3, gyro 3; drivers: pos 3, att 3, gyro 3
# parameter vector layout (ep)
P_ON, P_NP, P_NV, P_NA, P_NG = 0, 1, 4, 7, 10
P_SP, P_TP, P_SA, P_TA, P_SG, P_TG = 11, 14, 15, 18, 19, 20
P_DPV, P_DATT, P_LPF, P_LPF_ON, P_BOUND = 21, 22, 23, 28, 29
# per-step constants of the physics step P_DT, computed once by the kernels' own arithmetic
# (_step_constants): the Gauss-Markov factors exp(-dt/tau), sqrt(1 - a^2) of the attitude
# and gyro biases, and the position error's 1/tau and sqrt(4 wn^3 sigma^2 dt) per axis
P_DT, P_AA, P_AQ, P_GA, P_GQ, P_WN, P_PQ = 30, 31, 32, 33, 34, 35, 36
EP_LEN = 39


@dataclass(frozen=True)
class EstimatorParams:
    """One sensor profile: the estimate's errors relative to the truth (1-sigma figures)."""

    name: str = param("custom", unit="-", doc="profile name (reported in STATS and logs)")
    ideal: bool = param(False, unit="-", doc="report the truth exactly (no noise, bias, "
                        "delay or gyro filter)")
    pos_noise_m: tuple[float, float] = param(
        (0.0, 0.0), unit="m", doc="white noise on the position estimate, horizontal and "
        "vertical (1 sigma per sample)", lo=0.0, hi=10.0, length=2)
    vel_noise_m_s: tuple[float, float] = param(
        (0.0, 0.0), unit="m/s", doc="white noise on the velocity estimate, horizontal and "
        "vertical", lo=0.0, hi=5.0, length=2)
    att_noise_rad: tuple[float, float] = param(
        (0.0, 0.0), unit="rad", doc="white noise on the attitude estimate, roll/pitch and yaw",
        lo=0.0, hi=0.5, length=2)
    gyro_noise_rad_s: float = param(0.0, unit="rad/s", doc="white noise of a raw gyro sample "
                                    "(before the low-pass)", lo=0.0, hi=1.0)
    pos_bias_m: tuple[float, float] = param(
        (0.0, 0.0), unit="m", doc="wandering position error (stationary 1 sigma), horizontal "
        "and vertical; its velocity error is sigma / tau", lo=0.0, hi=50.0, length=2)
    pos_bias_tau_s: float = param(10.0, unit="s", doc="correlation time of the position "
                                  "error", lo=0.05, hi=3600.0)
    att_bias_rad: tuple[float, float] = param(
        (0.0, 0.0), unit="rad", doc="wandering attitude error (1 sigma), roll/pitch and yaw",
        lo=0.0, hi=0.5, length=2)
    att_bias_tau_s: float = param(10.0, unit="s", doc="correlation time of the attitude "
                                  "error", lo=0.05, hi=3600.0)
    gyro_bias_rad_s: float = param(0.0, unit="rad/s", doc="residual gyro bias after EKF2's "
                                   "bias estimate (1 sigma)", lo=0.0, hi=0.5)
    gyro_bias_tau_s: float = param(30.0, unit="s", doc="correlation time of the residual "
                                   "gyro bias", lo=0.05, hi=3600.0)
    delay_posvel_s: float = param(0.0, unit="s", doc="the position/velocity estimate is the "
                                  "truth this old", lo=0.0, hi=0.5)
    delay_att_s: float = param(0.0, unit="s", doc="the attitude estimate is the truth this "
                               "old", lo=0.0, hi=0.5)
    gyro_cutoff_hz: float = param(40.0, unit="Hz", doc="2nd-order Butterworth on the rates "
                                  "(IMU_GYRO_CUTOFF; 0 = off)", lo=0.0, hi=1000.0)
    bias_bound_sigma: float = param(3.0, unit="-", doc="every bias is clipped at this many "
                                    "sigma", lo=1.0, hi=10.0)

    def vector(self, dt_s: float) -> np.ndarray:
        """Kernel layout for physics step ``dt_s`` (see the module's P_* constants)."""
        ep = np.zeros(EP_LEN)
        ep[P_ON] = 0.0 if self.ideal else 1.0
        ep[P_NP:P_NP + 3] = (self.pos_noise_m[0], self.pos_noise_m[0], self.pos_noise_m[1])
        ep[P_NV:P_NV + 3] = (self.vel_noise_m_s[0], self.vel_noise_m_s[0], self.vel_noise_m_s[1])
        ep[P_NA:P_NA + 3] = (self.att_noise_rad[0], self.att_noise_rad[0], self.att_noise_rad[1])
        ep[P_NG] = self.gyro_noise_rad_s
        ep[P_SP:P_SP + 3] = (self.pos_bias_m[0], self.pos_bias_m[0], self.pos_bias_m[1])
        ep[P_TP] = self.pos_bias_tau_s
        ep[P_SA:P_SA + 3] = (self.att_bias_rad[0], self.att_bias_rad[0], self.att_bias_rad[1])
        ep[P_TA] = self.att_bias_tau_s
        ep[P_SG] = self.gyro_bias_rad_s
        ep[P_TG] = self.gyro_bias_tau_s
        ep[P_DPV] = round(self.delay_posvel_s / dt_s)
        ep[P_DATT] = round(self.delay_att_s / dt_s)
        fs = 1.0 / dt_s
        if 0.0 < self.gyro_cutoff_hz < 0.5 * fs:
            ep[P_LPF:P_LPF + 5] = butterworth2_coefficients(self.gyro_cutoff_hz, fs)
            ep[P_LPF_ON] = 1.0
        ep[P_BOUND] = self.bias_bound_sigma
        _step_constants(dt_s, ep)
        return ep

    def history_len(self, dt_s: float) -> int:
        """Rows of the truth ring buffer the delays need."""
        return int(max(round(self.delay_posvel_s / dt_s), round(self.delay_att_s / dt_s))) + 1


def butterworth2_coefficients(fc_hz: float, fs_hz: float) -> tuple[float, ...]:
    """(b0, b1, b2, a1, a2) of a 2nd-order Butterworth low-pass by the bilinear transform with
    pre-warping (what PX4's ``math::LowPassFilter2p`` computes), unit DC gain."""
    k = math.tan(math.pi * fc_hz / fs_hz)
    q = math.sqrt(2.0)
    n = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * n
    return (b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * n, (1.0 - q * k + k * k) * n)


# --------------------------------------------------------------------------- profiles
_DEG = math.pi / 180.0

SENSOR_PROFILES: dict[str, EstimatorParams] = {
    # the truth, as the simulator reported before it had an estimator
    "ideal": EstimatorParams(name="ideal", ideal=True, gyro_cutoff_hz=0.0),
    # a motion-capture lab feeding EKF2 by vision (EKF2_EV_CTRL, EKF2_HGT_REF = vision), as the
    # paper's flight test: sub-millimetre mocap, errors dominated by marker/calibration offsets
    # and EKF2's IMU prediction between vision samples; see docs/simulator_physics.md
    "indoor_mocap": EstimatorParams(
        name="indoor_mocap", pos_noise_m=(0.0005, 0.0005), vel_noise_m_s=(0.005, 0.005),
        att_noise_rad=(0.05 * _DEG, 0.1 * _DEG), gyro_noise_rad_s=0.015,
        pos_bias_m=(0.002, 0.002), pos_bias_tau_s=5.0,
        att_bias_rad=(0.2 * _DEG, 0.5 * _DEG), att_bias_tau_s=20.0,
        gyro_bias_rad_s=0.003, gyro_bias_tau_s=30.0,
        delay_posvel_s=0.010, delay_att_s=0.002, gyro_cutoff_hz=40.0),
    # outdoors on a standard (non-RTK) GNSS receiver + baro + mag
    "gps_outdoor": EstimatorParams(
        name="gps_outdoor", pos_noise_m=(0.02, 0.03), vel_noise_m_s=(0.03, 0.05),
        att_noise_rad=(0.1 * _DEG, 0.5 * _DEG), gyro_noise_rad_s=0.015,
        pos_bias_m=(0.5, 0.7), pos_bias_tau_s=20.0,
        att_bias_rad=(0.5 * _DEG, 2.0 * _DEG), att_bias_tau_s=30.0,
        gyro_bias_rad_s=0.005, gyro_bias_tau_s=30.0,
        delay_posvel_s=0.020, delay_att_s=0.002, gyro_cutoff_hz=40.0),
}
DEFAULT_SENSOR_PROFILE = "indoor_mocap"


def sensor_profile(name: str, **changes) -> EstimatorParams:
    """The named profile (``SENSOR_PROFILES``), optionally with some fields changed."""
    try:
        p = SENSOR_PROFILES[name]
    except KeyError:
        raise ValueError(f"sensors: expected one of {sorted(SENSOR_PROFILES)}, "
                         f"got {name!r}") from None
    return replace(p, **changes) if changes else p


# --------------------------------------------------------------------------- noise
class EstimatorNoise:
    """Standard normals for the estimator, EST_NOISE_COLS per physics step, drawn in fixed
    blocks so that the sequence of rows does not depend on the consumers' chunking."""

    BLOCK = 4096

    def __init__(self, seed: int):
        # its own stream (the wind keeps its own): changing the sensor profile leaves the
        # wind of a seed unchanged
        self.rng = np.random.default_rng([int(seed), 0x45535431])
        self._store = np.zeros((0, EST_NOISE_COLS))
        self.buf = self._store
        self.i = 0

    def ensure(self, rows: int) -> None:
        """Make at least ``rows`` unread rows available (buf[i:]). ``buf`` is a view of a
        store that is refilled in place (the unread rows moved to its front, the fresh
        blocks drawn straight into it): the same rows as drawing ``blocks * BLOCK`` rows
        and stacking them under the unread ones, without two copies of the block."""
        left = self.buf.shape[0] - self.i
        if left >= rows:
            return
        blocks = -(-(rows - left) // self.BLOCK)
        total = left + blocks * self.BLOCK
        if self._store.shape[0] < total:
            store = np.empty((max(total, self.BLOCK + self.BLOCK // 2), EST_NOISE_COLS))
            store[:left] = self.buf[self.i:]
            self._store = store
        elif left:
            self._store[:left] = self.buf[self.i:].copy()   # the unread rows to the front
        self.rng.standard_normal(out=self._store[left:total])
        self.buf = self._store[:total]
        self.i = 0


# --------------------------------------------------------------------------- kernels
@njit(cache=True, nogil=True)
def euler_quat_nb(ph, th, ps, q):
    """ZYX Euler angles -> quaternion (w x y z), world <- body."""
    cr, sr = math.cos(0.5 * ph), math.sin(0.5 * ph)
    cp, sp = math.cos(0.5 * th), math.sin(0.5 * th)
    cy, sy = math.cos(0.5 * ps), math.sin(0.5 * ps)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy


@njit(cache=True, nogil=True)
def _gm1(b, sigma, tau, dt, n, bound):
    """One step of a first-order Gauss-Markov process (stationary std sigma), clipped."""
    a = math.exp(-dt / tau)
    b = a * b + sigma * math.sqrt(1.0 - a * a) * n
    lim = bound * sigma
    return min(max(b, -lim), lim)


@njit(cache=True, nogil=True)
def _gm1_coeffs(dt, tau):
    """(a, sqrt(1 - a^2)) of :func:`_gm1` for step dt."""
    a = math.exp(-dt / tau)
    return a, math.sqrt(1.0 - a * a)


@njit(cache=True, nogil=True)
def _gm1c(b, sigma, a, q, n, bound):
    """:func:`_gm1` with its step's coefficients given (the same operations)."""
    b = a * b + sigma * q * n
    lim = bound * sigma
    return min(max(b, -lim), lim)


@njit(cache=True, nogil=True)
def _step_constants(dt, ep):
    """Fill ep[P_DT:] for physics step dt with the expressions estimator_update_nb would
    evaluate every step (so using them changes no bit)."""
    ep[P_DT] = dt
    ep[P_AA], ep[P_AQ] = _gm1_coeffs(dt, ep[P_TA])
    ep[P_GA], ep[P_GQ] = _gm1_coeffs(dt, ep[P_TG])
    wn = 1.0 / ep[P_TP]
    ep[P_WN] = wn
    for i in range(3):
        sig = ep[P_SP + i]
        s = 4.0 * wn * wn * wn * sig * sig
        ep[P_PQ + i] = math.sqrt(s * dt)


@njit(cache=True, nogil=True, inline="always")
def _att_error(es, ep, dt, nz, bound, i, pre):
    """Attitude error of body axis i: advance its bias, return bias + white noise (rad)."""
    sig = ep[P_SA + i]
    if sig > 0.0:
        if pre:
            b = _gm1c(es[E_BA + i], sig, ep[P_AA], ep[P_AQ], nz[15 + i], bound)
        else:
            b = _gm1(es[E_BA + i], sig, ep[P_TA], dt, nz[15 + i], bound)
    else:
        b = 0.0
    es[E_BA + i] = b
    return b + ep[P_NA + i] * nz[6 + i]


@njit(cache=True, nogil=True)
def estimator_update_nb(x, dt, es, hist, ep, nz):
    """Advance the estimate by one physics step from the plant state ``x`` (16,) just reached
    (z-up) and one noise row ``nz`` (EST_NOISE_COLS standard normals)."""
    ph, th, ps = x[3], x[4], x[5]
    cph, sph = math.cos(ph), math.sin(ph)
    cth, sth = math.cos(th), math.sin(th)
    # omega_b = Q(Phi) Phidot (Eq. 2), body FLU
    w0 = x[11] - sth * x[13]
    w1 = cph * x[12] + sph * cth * x[13]
    w2 = -sph * x[12] + cph * cth * x[13]
    if ep[P_ON] == 0.0:
        for i in range(3):
            es[E_POS + i] = x[i]
            es[E_VEL + i] = x[8 + i]
        euler_quat_nb(ph, th, ps, es[E_Q:E_Q + 4])
        es[E_OM], es[E_OM + 1], es[E_OM + 2] = w0, w1, w2
        return
    # ---- truth history (ring buffer) and the delayed truth
    n_hist = hist.shape[0]
    k = int(es[E_RING])
    k = (k + 1) % n_hist
    es[E_RING] = k
    for i in range(3):
        hist[k, i] = x[i]
        hist[k, 3 + i] = x[8 + i]
    euler_quat_nb(ph, th, ps, hist[k, 6:10])
    kp = (k - int(ep[P_DPV])) % n_hist
    ka = (k - int(ep[P_DATT])) % n_hist
    bound = ep[P_BOUND]
    pre = dt == ep[P_DT]        # the physics step: its constants are in ep (same numbers)
    # ---- position / velocity: 2nd-order Gauss-Markov error + white noise
    wn = ep[P_WN] if pre else 1.0 / ep[P_TP]
    for i in range(3):
        sig = ep[P_SP + i]
        ev = es[E_BV + i]
        epos = es[E_BP + i]
        if sig > 0.0:
            if pre:
                sq = ep[P_PQ + i]
            else:
                s = 4.0 * wn * wn * wn * sig * sig  # driving PSD: stationary var(e_p) = sig^2
                sq = math.sqrt(s * dt)
            ev += dt * (-2.0 * wn * ev - wn * wn * epos) + sq * nz[12 + i]
            epos += dt * ev
            lim = bound * sig
            if epos > lim:
                epos = lim
                ev = min(ev, 0.0)
            elif epos < -lim:
                epos = -lim
                ev = max(ev, 0.0)
        else:
            ev = 0.0
            epos = 0.0
        es[E_BV + i] = ev
        es[E_BP + i] = epos
        es[E_POS + i] = hist[kp, i] + epos + ep[P_NP + i] * nz[i]
        es[E_VEL + i] = hist[kp, 3 + i] + ev + ep[P_NV + i] * nz[3 + i]
    # ---- attitude: small body rotation of bias + noise
    a0 = _att_error(es, ep, dt, nz, bound, 0, pre)    # scalars: no allocation per step
    a1 = _att_error(es, ep, dt, nz, bound, 1, pre)
    a2 = _att_error(es, ep, dt, nz, bound, 2, pre)
    qa = hist[ka, 6:10]
    dw = 1.0
    dx, dy, dz = 0.5 * a0, 0.5 * a1, 0.5 * a2
    qw = qa[0] * dw - qa[1] * dx - qa[2] * dy - qa[3] * dz
    qx = qa[0] * dx + qa[1] * dw + qa[2] * dz - qa[3] * dy
    qy = qa[0] * dy - qa[1] * dz + qa[2] * dw + qa[3] * dx
    qz = qa[0] * dz + qa[1] * dy - qa[2] * dx + qa[3] * dw
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    es[E_Q], es[E_Q + 1], es[E_Q + 2], es[E_Q + 3] = qw / nq, qx / nq, qy / nq, qz / nq
    # ---- gyro: truth + residual bias + noise -> 2nd-order Butterworth (IMU_GYRO_CUTOFF)
    sig_g = ep[P_SG]
    for i in range(3):
        if sig_g > 0.0:
            if pre:
                b = _gm1c(es[E_BG + i], sig_g, ep[P_GA], ep[P_GQ], nz[18 + i], bound)
            else:
                b = _gm1(es[E_BG + i], sig_g, ep[P_TG], dt, nz[18 + i], bound)
        else:
            b = 0.0
        es[E_BG + i] = b
        wt = w0 if i == 0 else (w1 if i == 1 else w2)
        raw = wt + b + ep[P_NG] * nz[9 + i]
        if ep[P_LPF_ON] != 0.0:
            j = E_LPF + 4 * i
            x1, x2, y1, y2 = es[j], es[j + 1], es[j + 2], es[j + 3]
            y = (ep[P_LPF] * raw + ep[P_LPF + 1] * x1 + ep[P_LPF + 2] * x2
                 - ep[P_LPF + 3] * y1 - ep[P_LPF + 4] * y2)
            es[j], es[j + 1], es[j + 2], es[j + 3] = raw, x1, y, y1
            es[E_OM + i] = y
        else:
            es[E_OM + i] = raw


@njit(cache=True, nogil=True)
def estimator_reset_nb(x, es, hist, ep):
    """Estimate = truth (plus the biases already in ``es``), history filled with ``x``, gyro
    filter at rest at the current rate."""
    ph, th, ps = x[3], x[4], x[5]
    cph, sph = math.cos(ph), math.sin(ph)
    cth, sth = math.cos(th), math.sin(th)
    w = np.empty(3)
    w[0] = x[11] - sth * x[13]
    w[1] = cph * x[12] + sph * cth * x[13]
    w[2] = -sph * x[12] + cph * cth * x[13]
    for r in range(hist.shape[0]):
        for i in range(3):
            hist[r, i] = x[i]
            hist[r, 3 + i] = x[8 + i]
        euler_quat_nb(ph, th, ps, hist[r, 6:10])
    es[E_RING] = 0.0
    for i in range(3):
        j = E_LPF + 4 * i
        es[j] = es[j + 1] = es[j + 2] = es[j + 3] = w[i]
    nz = np.zeros(EST_NOISE_COLS)
    # one update without noise: the estimate now reflects the truth and the initial biases
    # (the ring buffer holds x in every row, so the delayed truth is x too)
    estimator_update_nb(x, 0.0, es, hist, ep, nz)
