"""The composite controller as one object: ``UamController(config, params).step(...)``.

Position loop (NGFTSM Eq. 16-19, or SM / SMPID), RBF lumped-disturbance estimation
(Eq. 26-38, CNGFTSM only), desired attitude and thrust (Eq. 20-23), a command filter for the
attitude reference's derivatives, and the attitude loop (Eq. 24-25). The flying app uses the
position loop and the extraction only (PX4 flies the attitude); the study and the simulator
use all of it. No clock, no I/O: ``t_s`` and ``dt_s`` are inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uam_offboard.control import kernels as K
from uam_offboard.control import layout as L
from uam_offboard.control.config import ControllerConfig, default_config
from uam_offboard.control.fused import (
    CB_HEADER,
    STEP_BAD_REF,
    STEP_BAD_STATE,
    STEP_INVALID,
    STEP_OK,
    STEP_SINGULAR,
    controller_buffer_offsets,
    led_attitude_into,
    pack_step,
)
from uam_offboard.control.layout import pack_gains, pack_reference
from uam_offboard.control.types import Reference, VehicleState
from uam_offboard.model.params import UamParams
from uam_offboard.rotations import euler_rates_matrix_Q

__all__ = ["UamController", "ControlOutput", "OUTPUT_ALIASES", "pack_gains", "pack_reference",
           "state_to_q", "desired_attitude_from_force"]


def state_to_q(state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
    """VehicleState (z-up) -> generalised coordinates q, qdot (Euler rates from Eq. 2)."""
    q = np.empty(8)
    qd = np.empty(8)
    q[0:3] = state.pos_m
    q[3:6] = state.euler_rad
    q[6:8] = state.arm_rad
    qd[0:3] = state.vel_m_s
    Q = euler_rates_matrix_Q(state.euler_rad[0], state.euler_rad[1])
    qd[3:6] = np.linalg.solve(Q, state.omega_b_rad_s)
    qd[6:8] = state.arm_rate_rad_s
    return q, qd


# old field names of ControlOutput (before units and frames were in every name) -> new
OUTPUT_ALIASES = {
    "tau_p_n": "tau_p_nwu_n", "force_limited_n": "force_limited_nwu_n",
    "quat_d": "quat_d_nwu_flu", "euler_d_rad": "euler_d_zyx_rad",
    "euler_d_filtered_rad": "euler_d_filtered_zyx_rad", "tau_phi": "tau_phi_euler_nm",
    "torque_b_nm": "torque_b_flu_nm", "s_pos": "s_pos_nwu_m_s", "s_att": "s_att_rad_s",
    "f_hat_pos": "f_hat_pos_nwu_m_s2", "f_hat_att": "f_hat_att_rad_s2",
    "e_pos_m": "e_pos_nwu_m", "e_att_rad": "e_att_zyx_rad",
}
_SCALARS = {"thrust_n": float, "valid": None, "limited": None}
_VECTORS = [(n, k) for n, k, _ in L.OUT_FIELDS if n not in _SCALARS]
_VSLICES = tuple((n, L.OUT_LAYOUT.slice(n)) for n, _ in _VECTORS)


@dataclass(slots=True)
class ControlOutput:
    """One controller step's result. ``valid`` False means: send nothing.

    Fields and their units/frames: control/layout.py ``OUT_FIELDS`` (``nwu`` world z-up,
    ``flu`` body, ``zyx`` Euler angles, ``euler`` generalised Euler coordinates). The names
    of ``OUTPUT_ALIASES`` (before units and frames were in every name) still read.
    """

    valid: bool
    reason: str
    tau_p_nwu_n: np.ndarray          # commanded generalised force on p (Eq. 19)
    force_limited_nwu_n: np.ndarray  # after tilt and thrust limits (what the thrust can give)
    thrust_n: float                  # ||limited force|| (Eq. 20), along body z
    quat_d_nwu_flu: np.ndarray       # desired attitude, world(NWU) <- body(FLU), w first
    euler_d_zyx_rad: np.ndarray      # Eq. (22) (roll, pitch, yaw)
    euler_d_filtered_zyx_rad: np.ndarray
    tau_phi_euler_nm: np.ndarray     # generalised attitude torque (Eq. 25)
    torque_b_flu_nm: np.ndarray      # the same as body torques
    s_pos_nwu_m_s: np.ndarray
    s_att_rad_s: np.ndarray
    f_hat_pos_nwu_m_s2: np.ndarray   # RBF estimates (acceleration units), Eq. (28)
    f_hat_att_rad_s2: np.ndarray
    e_pos_nwu_m: np.ndarray
    e_att_zyx_rad: np.ndarray
    limited: bool
    acc_cmd_nwu_m_s2: np.ndarray     # pddot of Eq. (18)
    edot_pos_nwu_m_s: np.ndarray


for _old, _new in OUTPUT_ALIASES.items():
    setattr(ControlOutput, _old, property(lambda self, n=_new: getattr(self, n),
                                          doc=f"deprecated name of ``{_new}``"))
_missing = {n for n, _ in _VECTORS} ^ (set(ControlOutput.__dataclass_fields__) - {"valid", "reason", "limited", "thrust_n"})
if _missing:
    raise RuntimeError(f"ControlOutput and layout.OUT_FIELDS disagree: {sorted(_missing)}")


class UamController:
    """CNGFTSM / NGFTSM / SM / SMPID for the aerial manipulator.

    >>> ctl = UamController(default_config("cngftsm", "full"))
    >>> out = ctl.step(0.0, VehicleState(), Reference(), 1e-3)
    >>> out.valid
    True
    """

    def __init__(self, config: ControllerConfig | None = None, params: UamParams | None = None,
                 *, attitude_loop: bool = True):
        self.config = config or default_config()
        self.params = params or UamParams.paper()
        prm = self.params.as_vector()
        g = pack_gains(self.config)
        rbf = self.config.rbf_position
        centers = np.array([rbf.centers_e, rbf.centers_edot], dtype=np.float64)
        ra = self.config.rbf_attitude
        if (ra.centers_e, ra.centers_edot) != (rbf.centers_e, rbf.centers_edot):
            raise ValueError("rbf_position and rbf_attitude must share their centres")
        self.attitude_loop = attitude_loop
        nc = centers.shape[1]
        # every array a view of one buffer (control/fused.py controller_views: a compiled
        # caller takes the controller as one argument); the views are C-contiguous, so the
        # kernels called from Python see the types they always saw
        o = controller_buffer_offsets(prm.size, g.size, nc)
        self.buf = np.zeros(o[-1])
        self.buf[:CB_HEADER] = prm.size, g.size, nc
        b = self.buf
        self.prm, self.g = b[o[0]:o[1]], b[o[1]:o[2]]
        self.centers = b[o[2]:o[3]].reshape(2, nc)
        self.W_pos = b[o[3]:o[4]].reshape(3, nc)
        self.W_att = b[o[4]:o[5]].reshape(3, nc)
        self.state, self.out, self._ref = b[o[5]:o[6]], b[o[6]:o[7]], b[o[7]:o[8]]
        self._q, self._qd, self._led = b[o[8]:o[9]], b[o[9]:o[10]], b[o[10]:o[11]]
        self.prm[:], self.g[:], self.centers[:] = prm, g, centers

    def buffer_ok(self) -> bool:
        """True when every array is still a view of :attr:`buf` (a deep copy or a pickle
        makes them separate arrays: then the compiled callers that take ``buf`` must not
        be used)."""
        b = getattr(self, "buf", None)
        return b is not None and all(
            a.base is b for a in (self.prm, self.g, self.centers, self.W_pos, self.W_att,
                                  self.state, self.out, self._ref, self._q, self._qd))

    def reset(self) -> None:
        """Forget everything learned: RBF weights, integrators, command filter."""
        self.W_pos[:] = 0.0
        self.W_att[:] = 0.0
        self.state[:] = 0.0

    def preload_disturbance(self, f_hat_pos_m_s2) -> bool:
        """Bumpless hand-over: start the position compensator at a known estimate of the
        lumped disturbance instead of zero.

        ``f_hat_pos_m_s2`` (3,) is the quantity the controller reports as
        ``ControlOutput.f_hat_pos``: the disturbance acceleration the law cancels
        (tau_p = m (pddot_d + u - F_hat) + m g e3, Eq. 19 with Eq. 37), z-up, m/s^2.

        - CNGFTSM: the minimum-norm RBF weights whose Eq. (26)-(28) output at zero error
          (xi = 0) is that estimate, W_i = F_i h(0) / ||h(0)||^2 (the Eq. 36 law goes on
          from there), scaled into the weight bound ``w_max``;
        - SMPID: the integrator value whose steady-state term k s + eps sat(s), s = ki int e,
          at e = edot = 0 equals -F_i; a channel where no such value exists (ki = 0, or
          k = 0 with |F_i| beyond eps) gets a zero integrator and the call returns False;
        - NGFTSM and SM have no memory to preload: returns False, nothing changes.

        The paper starts the weights at zero (its simulations start from rest, with the
        controller in charge from t = 0); in flight the controller takes over a vehicle that
        PX4 already holds against the wind, and a zero start throws that wind at the
        closed loop as a step (docs/flying.md, "Hand-over").
        """
        f = np.asarray(f_hat_pos_m_s2, dtype=float).reshape(3)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"f_hat_pos_m_s2: expected 3 finite numbers, got {f!r}")
        g = self.g
        kind = int(g[K.GLOBAL.kind])
        if kind == K.KIND.CNGFTSM:
            h = np.exp(-(self.centers[0] ** 2 + self.centers[1] ** 2) / g[K.GLOBAL.pos + K.GAIN.rbf_width] ** 2)
            hh = float(h @ h)
            if hh <= 1e-300:
                return False
            w_max = g[K.GLOBAL.pos + K.GAIN.rbf_w_max]
            for i in range(3):
                w = f[i] * h / hh
                n = float(np.linalg.norm(w))
                self.W_pos[i] = w if n <= w_max else w * (w_max / n)
            return True
        if kind == K.KIND.SMPID:
            ok = True
            for i in range(3):
                k = g[K.GLOBAL.pos + K.GAIN.pid_k + i]
                eps = g[K.GLOBAL.pos + K.GAIN.pid_eps + i]
                ki = g[K.GLOBAL.pos + K.GAIN.pid_ki + i]
                bl = g[K.GLOBAL.pos + K.GAIN.pid_bl]
                if ki <= 0.0:
                    self.state[K.STATE.int_pos_m_s + i] = 0.0
                    ok = False
                    continue
                # solve k s + eps sat(s) = -F_i for s (monotonic in s)
                if bl > 0.0 and abs(f[i]) <= (k + eps / bl) * bl:
                    s = -f[i] / (k + eps / bl)
                elif abs(f[i]) <= eps:      # sgn(s) (no boundary layer) alone: s -> 0
                    s = 0.0
                elif k > 0.0:
                    s = -(f[i] + math.copysign(eps, -f[i])) / k
                else:
                    self.state[K.STATE.int_pos_m_s + i] = 0.0
                    ok = False
                    continue
                imax = g[K.GLOBAL.pos + K.GAIN.pid_i_max]
                self.state[K.STATE.int_pos_m_s + i] = min(max(s / ki, -imax), imax)
            return ok
        return False

    def led_attitude(self, lead_s: float, max_tilt_deg: float) -> np.ndarray:
        """The last step's desired attitude (ZYX Euler, z-up, rad) led by ``lead_s`` to
        make up for the lag of an attitude loop that is not ours (PX4's, in offboard):
        Phi_sp = Phi_d + lead_s dPhi_d/dt, the rate taken from the command filter
        (Eq. 23's 60 rad/s filter, so a step in Phi_d gives a bounded lead). The paper
        closes its own attitude loop on Phi_d (Eq. 32-38) and needs none; through PX4's
        loop (a 5 deg step reaches 63 % in about 0.2 s in our sim, a pure-delay-like
        phase of -8 deg per rad/s) the position loop loses that phase, and the first-order
        inversion (tau s + 1) gives it back below about 1 / lead_s. Roll and pitch are
        scaled down together if the lead would tilt beyond ``max_tilt_deg``.
        docs/flying.md, "Attitude-loop lead"."""
        eul = np.empty(3)
        self.led_attitude_into(lead_s, math.cos(math.radians(max_tilt_deg)), eul)
        return eul

    def led_attitude_into(self, lead_s: float, cos_max_tilt: float, eul: np.ndarray) -> None:
        """:meth:`led_attitude` into ``eul`` (3,), the tilt limit given as its cosine."""
        led_attitude_into(self.out, self.state, float(lead_s), float(cos_max_tilt), eul)

    def step_raw(self, t_s: float, dt_s: float, q: np.ndarray, qd: np.ndarray,
                 ref_vec: np.ndarray, adapt: bool = True) -> np.ndarray:
        """Fast path: arrays in, the raw output vector (layout in control/kernels.py) out."""
        K.controller_step(t_s, dt_s, q, qd, ref_vec, self.prm, self.g, self.centers,
                          self.W_pos, self.W_att, self.state, adapt, self.attitude_loop,
                          self.out)
        return self.out

    def step(self, t_s: float, state: VehicleState, ref: Reference, dt_s: float, *,
             adapt: bool = True, state_age_s: float = 0.0,
             max_state_age_s: float = math.inf) -> ControlOutput:
        """One control step. Stale (age > max) or non-finite input gives ``valid=False`` and
        updates nothing (weights, integrators and filters keep their values)."""
        reason = self.step_packed(t_s, state, ref, dt_s, adapt=adapt, state_age_s=state_age_s,
                                  max_state_age_s=max_state_age_s)
        return self._wrap(self.out, not reason, reason)

    def step_packed(self, t_s: float, state: VehicleState, ref: Reference, dt_s: float, *,
                    adapt: bool = True, state_age_s: float = 0.0,
                    max_state_age_s: float = math.inf) -> str:
        """:meth:`step` without building a :class:`ControlOutput` (the flying app's tick):
        the outputs stay in :attr:`out` (layout ``control/layout.py`` OUT; NaN and
        ``valid`` 0 when refused). Returns "" when valid, else the reason. One compiled
        call (control/fused.py): state packing (Eq. 2), the law, nothing else."""
        if not (state_age_s <= max_state_age_s):
            self._invalidate()
            return f"stale state ({state_age_s:.3f} s > {max_state_age_s:.3f} s)"
        s, r = state, ref
        args = [s.pos_m, s.vel_m_s, s.euler_rad, s.omega_b_rad_s, s.arm_rad, s.arm_rate_rad_s,
                r.pos_m, r.vel_m_s, r.acc_m_s2, r.yaw_rad, r.yaw_rate_rad_s, r.arm_rad,
                r.arm_rate_rad_s, r.arm_acc_rad_s2]
        try:
            code = self._pack_step(float(t_s), float(dt_s), args, adapt)
        except Exception:  # noqa: BLE001 - numba refused the types: normalise, then retry
            code = self._pack_step(float(t_s), float(dt_s), _normalised(args), adapt)
        return self.step_reason(code)

    def step_reason(self, code: int) -> str:
        """``pack_step``'s return code -> :meth:`step_packed`'s result ("" when valid, else
        the reason; a state that could not be converted invalidates :attr:`out`). Also the
        reading of the flight core's fused tracking call (flight/fast.py)."""
        if code == STEP_OK:
            return ""
        if code == STEP_BAD_REF:
            raise ValueError("reference: expected pos/vel/acc of 3, arm terms of 2 numbers")
        if code == STEP_INVALID:
            return "non-finite state, reference or dt"
        self._invalidate()
        if code == STEP_BAD_STATE:
            return "state not convertible (expected pos/vel/euler/omega of 3, arm of 2 numbers)"
        assert code == STEP_SINGULAR, code
        return "state not convertible (Euler singularity)"

    def _pack_step(self, t_s: float, dt_s: float, a: list, adapt: bool) -> int:
        return pack_step(t_s, dt_s, a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8],
                         float(a[9]), float(a[10]), a[11], a[12], a[13], self.prm, self.g,
                         self.centers, self.W_pos, self.W_att, self.state, bool(adapt),
                         self.attitude_loop, self.out, self._q, self._qd, self._ref)

    def _invalidate(self) -> None:
        self.out[:] = np.nan
        self.out[K.OUT.valid] = 0.0

    def _invalid(self, reason: str) -> ControlOutput:
        self._invalidate()
        return self._wrap(self.out, False, reason)

    @staticmethod
    def _wrap(o: np.ndarray, valid: bool, reason: str) -> ControlOutput:
        return ControlOutput(
            valid=valid, reason=reason, thrust_n=float(o[K.OUT.thrust_n]),
            limited=bool(o[K.OUT.limited] > 0.5) if valid else False,
            **{n: o[sl].copy() for n, sl in _VSLICES})


def _normalised(args: list) -> list:
    """The step's inputs as numba's one signature wants them: flat contiguous float64
    arrays (a size mismatch is then the kernel's to report), floats for the two yaw terms."""
    out = [np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1)) for a in args]
    out[9], out[10] = float(args[9]), float(args[10])
    return out


def desired_attitude_from_force(force_n, yaw_rad: float, *, max_tilt_deg: float = 89.0,
                                thrust_min_n: float = 0.0, thrust_max_n: float = math.inf):
    """Eq. (20)-(22) as intended (z-up world): returns (R_d, (roll, pitch, yaw), thrust_n,
    limited_force, limited_flag). Body z along the limited force, yaw psi_d, right-handed."""
    F = np.asarray(force_n, dtype=np.float64)
    if F.shape != (3,) or not np.all(np.isfinite(F)) or not math.isfinite(yaw_rad):
        raise ValueError(f"force_n must be 3 finite numbers and yaw finite, got {force_n!r}, {yaw_rad!r}")
    R = np.empty((3, 3))
    Fl = np.empty(3)
    T, lim = K.desired_attitude_kernel(F, float(yaw_rad), math.radians(max_tilt_deg),
                                       float(thrust_min_n), float(min(thrust_max_n, 1e300)), R, Fl)
    eul = np.empty(3)
    K.euler_from_R(R, eul)
    return R, tuple(float(v) for v in eul), float(T), Fl, bool(lim > 0.5)
