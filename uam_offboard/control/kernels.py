"""Compiled kernels of the control laws (numba). Pure: numbers in, numbers out; time and dt
are inputs; nothing here allocates Python objects on the hot path.

Every kernel cites the paper's equation it implements; docs/control.md records each reading
of an ambiguous equation. Frames: z-up world (NWU), ZYX Euler angles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uam_offboard import _numba_cache

# the flat vectors' layouts are generated from the dataclasses (control/layout.py)
from uam_offboard.control.layout import (
    GAIN,
    GLOBAL,
    KIND,
    N_OUT,
    N_REF,
    N_STATE,
    OUT,
    REF,
    STATE,
    VARIANT,
)
from uam_offboard.model._generated import PRM, mcg_into
from uam_offboard.model.dynamics import com_kernel
from uam_offboard.rotations import euler_from_R_into as euler_from_R  # Eq. (22)
from uam_offboard.rotations import quat_from_R_into as quat_from_R

_numba_cache.install()  # caches keyed by every kernel source: editing a helper needs no wipe

__all__ = ["GAIN", "GLOBAL", "KIND", "N_OUT", "N_REF", "N_STATE", "OUT", "REF", "STATE",
           "VARIANT", "controller_step", "attitude_step", "desired_attitude_kernel",
           "channel_law", "channel_law_held", "approach_edge", "approach_term", "ngftsm_surface", "rbf_features", "rbf_update", "sat_or_sign"]



@njit(cache=True, nogil=True)
def sat_or_sign(s, bl):
    """sgn(s) (Eq. 18) or, with a boundary layer bl > 0, sat(s / bl)."""
    if bl > 0.0:
        v = s / bl
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)


@njit(cache=True, nogil=True)
def ngftsm_surface(e, ed, alpha, inv_beta, k, munu):
    """Eq. (17) for one channel: returns (s, Gamma dTheta/dt + Lambda dH/dt).

    Theta = e^k (k odd), H = |e|^(mu/nu) sgn(e). With mu/nu > 1 the derivative
    dH/dt = (mu/nu) |e|^(mu/nu - 1) edot is continuous at e = 0: no singularity.
    """
    ki = int(k)
    theta = e ** ki
    habs = abs(e) ** munu
    H = habs if e >= 0.0 else -habs
    s = ed + alpha * theta + inv_beta * H
    dtheta = ki * e ** (ki - 1) * ed if ki > 1 else ed
    dH = munu * abs(e) ** (munu - 1.0) * ed
    return s, alpha * dtheta + inv_beta * dH


@njit(cache=True, nogil=True)
def rbf_features(e, ed, centers, inv_b2, h):
    """Eq. (26): h_j = exp(-||xi - c_j||^2 / b^2), xi = [e, edot]."""
    for j in range(centers.shape[1]):
        de = e - centers[0, j]
        dd = ed - centers[1, j]
        h[j] = math.exp(-(de * de + dd * dd) * inv_b2)


@njit(cache=True, nogil=True)
def rbf_update(W, i, h, s, dt, inv_delta, sigma, w_max):
    """Weight law What_dot = -(1/delta) s h (Eq. 36; sign checked against Eq. 31),
    plus optional sigma-modification and a projection onto ||W_i|| <= w_max."""
    n = h.shape[0]
    nrm2 = 0.0
    for j in range(n):
        W[i, j] += dt * (-inv_delta * s * h[j] - sigma * W[i, j])
        nrm2 += W[i, j] * W[i, j]
    nrm = math.sqrt(nrm2)
    if nrm > w_max:
        f = w_max / nrm
        for j in range(n):
            W[i, j] *= f


@njit(cache=True, nogil=True)
def law_slope(kind, g, base, i):
    """The linear slope of the law's surface (s = edot + slope e + ...): alpha, c or kp."""
    if kind == KIND.SM:
        return g[base + GAIN.sm_c + i]
    if kind == KIND.SMPID:
        return g[base + GAIN.pid_kp + i]
    return g[base + GAIN.sf_alpha + i]


@njit(cache=True, nogil=True)
def approach_edge(kind, g, base, i):
    """|e| beyond which the approach shaping acts (0 = shaping off): e1 = a / slope^2, where
    the shaped term sqrt(.) meets the linear one with the same slope (C1)."""
    a = g[base + GAIN.sf_approach_accel]
    if a <= 0.0:
        return 0.0
    m = law_slope(kind, g, base, i)
    return a / (m * m)


@njit(cache=True, nogil=True)
def approach_term(sig1, e1, a, vmax, e, ed):
    """The shaped slope term beyond |e| = e1 and its time derivative:
    sigma = sgn(e) sqrt(sig1^2 + 2 a (|e| - e1)), capped at vmax (> 0). On s = edot + sigma = 0
    the error closes at speed |sigma| and d|sigma|/dt = -a: braking at a, never more."""
    v = math.sqrt(sig1 * sig1 + 2.0 * a * (abs(e) - e1))
    dv = a / v * ed
    if vmax > 0.0 and v > vmax:
        v = vmax
        dv = 0.0
    return (v, dv) if e >= 0.0 else (-v, dv)


@njit(cache=True, nogil=True)
def channel_law(kind, g, base, i, e, ed, integ_i):
    """One channel's surface and commanded second derivative (without the feed-forward);
    see :func:`channel_law_held` (here the error is not held by the clamp)."""
    return channel_law_held(kind, g, base, i, e, ed, integ_i, False)


@njit(cache=True, nogil=True)
def channel_law_held(kind, g, base, i, e, ed, integ_i, held):
    """One channel's surface and commanded second derivative (without the feed-forward).

    Returns (s, u) with u the term added to the reference acceleration:
    NGFTSM/CNGFTSM, Eq. (18)/(24): u = Gamma dTheta + Lambda dH + lambda s + eta sgn(s)
    SM:    s = edot + c e,             u = c edot + k s + eps sgn(s)
    SMPID: s = edot + kp e + ki int e, u = kp edot + ki e + k s + eps sgn(s)
    With pddot = pddot_d + u, each gives sdot = -(reaching law) - Ftilde (Eq. 31).

    Approach shaping (the loop's ``approach_accel`` a > 0): beyond |e| = e1 = a / slope^2
    the slope term (alpha e, c e, kp e) becomes sgn(e) sqrt(sigma1^2 + 2 a (|e| - e1))
    (approach_term; C1 at e1, capped at ``approach_speed``), so that on s = 0 the error
    closes braking at a: the law asks for the deceleration a tilt-limited thrust can give
    instead of Kp e. ``held``: e is held at the clamp (position_error_limit_m), so the
    shaped term is constant (its derivative 0).
    """
    e1 = approach_edge(kind, g, base, i)
    shaped = e1 > 0.0 and abs(e) > e1
    a = g[base + GAIN.sf_approach_accel]
    vmax = g[base + GAIN.sf_approach_speed]
    if kind == KIND.SM:
        c = g[base + GAIN.sm_c + i]
        if shaped:
            sig, dsig = approach_term(c * e1, e1, a, vmax, e, 0.0 if held else ed)
        else:
            sig, dsig = c * e, c * ed
        s = ed + sig
        u = dsig + g[base + GAIN.sm_k + i] * s + g[base + GAIN.sm_eps + i] * sat_or_sign(s, g[base + GAIN.sm_bl])
        return s, u
    if kind == KIND.SMPID:
        kp = g[base + GAIN.pid_kp + i]
        ki = g[base + GAIN.pid_ki + i]
        if shaped:   # sdot = eddot + dsigma + ki e: the integral runs unless held
            sig, dsig = approach_term(kp * e1, e1, a, vmax, e, 0.0 if held else ed)
            dsig += ki * e
        else:
            sig, dsig = kp * e, kp * ed + ki * e
        s = ed + sig + ki * integ_i
        u = dsig + g[base + GAIN.pid_k + i] * s + g[base + GAIN.pid_eps + i] * sat_or_sign(s, g[base + GAIN.pid_bl])
        return s, u
    alpha = g[base + GAIN.sf_alpha + i]
    ib = g[base + GAIN.sf_inv_beta + i]
    if shaped:
        # the surface's own value at the edge (Gamma e1^k + Lambda e1^(mu/nu)) keeps s continuous
        s1, _ = ngftsm_surface(e1, 0.0, alpha, ib, g[base + GAIN.sf_k], g[base + GAIN.sf_munu])
        sig, dterm = approach_term(s1, e1, a, vmax, e, 0.0 if held else ed)
        s = ed + sig
    else:
        s, dterm = ngftsm_surface(e, ed, alpha, ib, g[base + GAIN.sf_k], g[base + GAIN.sf_munu])
    u = dterm + g[base + GAIN.sf_lam + i] * s + g[base + GAIN.sf_eta + i] * sat_or_sign(s, g[base + GAIN.sf_bl])
    return s, u


@njit(cache=True, nogil=True)
def desired_attitude_kernel(F, yaw, max_tilt, tmin, tmax, R, Flim):
    """Eq. (20)-(22) as intended: body z along the (limited) force, yaw psi_d, right-handed.

    - tilt limit that keeps the vertical component: |F_h| <= F_z tan(max_tilt);
    - F pointing downward or ||F|| -> 0: the vertical component is raised to
      tmin cos(max_tilt) (a multirotor cannot pull down), so z_b stays defined;
    - thrust limits: ||F|| <= tmax, vertical component prioritised;
    - the degenerate heading case (z_b parallel to the yaw frame's y axis) handled.
    Returns (thrust_n, limited_flag); R = [x_b y_b z_b] (world <- body, z-up).
    """
    limited = 0.0
    fz = F[2]
    fx, fy = F[0], F[1]
    fz_min = max(tmin * math.cos(max_tilt), 1e-6)
    if fz < fz_min:
        fz = fz_min
        limited = 1.0
    fh = math.sqrt(fx * fx + fy * fy)
    fh_max = fz * math.tan(max_tilt)
    if fh > fh_max:
        sc = fh_max / fh
        fx *= sc
        fy *= sc
        fh = fh_max
        limited = 1.0
    T = math.sqrt(fh * fh + fz * fz)
    if T > tmax:
        limited = 1.0
        if fz >= tmax:
            fz = tmax
            fx = 0.0
            fy = 0.0
        else:
            fh_ok = math.sqrt(tmax * tmax - fz * fz)
            sc = fh_ok / fh if fh > 0.0 else 0.0
            fx *= sc
            fy *= sc
        T = tmax
    T = math.sqrt(fx * fx + fy * fy + fz * fz)
    Flim[0], Flim[1], Flim[2] = fx, fy, fz
    zx, zy, zz = fx / T, fy / T, fz / T                       # Eq. (20): z* = tau_p/||tau_p||
    cy, sy = math.cos(yaw), math.sin(yaw)                     # x* = [cos psi_d, sin psi_d, 0]
    # Eq. (21) read for its intent (ZYX yaw of the result = psi_d, right-handed): the printed
    # y_b = z* x x* makes y_b normal to x*, so the result's ZYX yaw drifts from psi_d when
    # tilted, and x_b = z_b x y_b is left-handed. We use the yaw frame's y axis
    # y_c = [-sin psi_d, cos psi_d, 0]: x_b = y_c x z_b / ||.||, y_b = z_b x x_b, which keeps
    # x_b in the vertical plane of x* (heading psi_d exactly), as PX4 does.
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx          # y_c x z
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    if nx < 1e-9:
        # z_b parallel to y_c (a 90 deg roll): fall back to the printed form with x*,
        # y_b = z* x x* / ||.||, x_b = y_b x z_b (x* is normal to y_c, so this is defined)
        yx, yy, yz = -zz * sy, zz * cy, zx * sy - zy * cy
        ny = math.sqrt(yx * yx + yy * yy + yz * yz)
        yx, yy, yz = yx / ny, yy / ny, yz / ny
        xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    else:
        xx, xy, xz = xx / nx, xy / nx, xz / nx
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    R[0, 0], R[1, 0], R[2, 0] = xx, xy, xz
    R[0, 1], R[1, 1], R[2, 1] = yx, yy, yz
    R[0, 2], R[1, 2], R[2, 2] = zx, zy, zz
    return T, limited


@njit(cache=True, nogil=True)
def wrap_pi(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def _euler_R(ph, th, ps, R):
    cph, sph = math.cos(ph), math.sin(ph)
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(ps), math.sin(ps)
    R[0, 0] = cps * cth
    R[0, 1] = cps * sth * sph - sps * cph
    R[0, 2] = cps * sth * cph + sps * sph
    R[1, 0] = sps * cth
    R[1, 1] = sps * sth * sph + cps * cph
    R[1, 2] = sps * sth * cph - cps * sph
    R[2, 0] = -sth
    R[2, 1] = cth * sph
    R[2, 2] = cth * cph


@njit(cache=True, nogil=True)
def _arm_offset(prm, a1, a2, a1d, a2d, a1dd, a2dd, r, rd, rdd):
    """Body-frame COM offset r_b(phi) = sum m_i r_i / m_tot and its time derivatives."""
    m_b, m1, l1, m2, l2 = prm[PRM.m_b], prm[PRM.m1], prm[PRM.l1], prm[PRM.m2], prm[PRM.l2]
    mt = m_b + m1 + m2
    k1 = (0.5 * m1 * l1 + m2 * l1) / mt
    k2 = 0.5 * m2 * l2 / mt
    dm = (m1 + m2) / mt
    s1, c1 = math.sin(a1), math.cos(a1)
    s12, c12 = math.sin(a1 + a2), math.cos(a1 + a2)
    w1, w12 = a1d, a1d + a2d
    al1, al12 = a1dd, a1dd + a2dd
    r[0] = dm * prm[PRM.dx] - k1 * s1 - k2 * s12
    r[1] = dm * prm[PRM.dy]
    r[2] = dm * prm[PRM.dz] - k1 * c1 - k2 * c12
    rd[0] = -k1 * c1 * w1 - k2 * c12 * w12
    rd[1] = 0.0
    rd[2] = k1 * s1 * w1 + k2 * s12 * w12
    rdd[0] = -k1 * (c1 * al1 - s1 * w1 * w1) - k2 * (c12 * al12 - s12 * w12 * w12)
    rdd[1] = 0.0
    rdd[2] = k1 * (s1 * al1 + c1 * w1 * w1) + k2 * (s12 * al12 + c12 * w12 * w12)


@njit(cache=True, nogil=True)
def model_terms_eq13(q, qd, prm):
    """M, C, G of Eq. (11) with the arm rates set to zero in C: C^chi of Eq. (13)."""
    M = np.empty((8, 8))
    C = np.empty((8, 8))
    G = np.empty(8)
    qd0 = qd.copy()
    qd0[6] = 0.0
    qd0[7] = 0.0
    mcg_into(q, qd0, prm, M, C, G)
    return M, C, G


@njit(cache=True, nogil=True)
def _attitude_block(kind, dt, q, qd, eul, acc, g, centers, Wa, st, adapt, att_loop, M, C, G, out):
    """Command filter on Phi_d and the attitude law of Eq. (24)-(25) (body torques out)."""
    # ---- command filter: Phi_d -> (Phi_d, Phidot_d, Phiddot_d), 2nd order, wn, zeta
    wn = g[GLOBAL.cmd_filter_wn_rad_s]
    z = g[GLOBAL.cmd_filter_zeta]
    if st[STATE.filt_init] < 0.5:
        for i in range(3):
            st[STATE.filt_euler_zyx_rad + i] = eul[i]
            st[STATE.filt_rate_zyx_rad_s + i] = 0.0
        st[STATE.filt_init] = 1.0
    nsub = int(math.ceil(dt * wn / 0.2))
    hsub = dt / nsub
    target = np.empty(3)
    for i in range(3):
        target[i] = eul[i]
    target[2] = st[STATE.filt_euler_zyx_rad + 2] + wrap_pi(eul[2] - st[STATE.filt_euler_zyx_rad + 2])  # unwrap the yaw
    phi_dd = np.empty(3)
    for _ in range(nsub):
        for i in range(3):
            a = wn * wn * (target[i] - st[STATE.filt_euler_zyx_rad + i]) - 2.0 * z * wn * st[STATE.filt_rate_zyx_rad_s + i]
            st[STATE.filt_rate_zyx_rad_s + i] += hsub * a
            st[STATE.filt_euler_zyx_rad + i] += hsub * st[STATE.filt_rate_zyx_rad_s + i]
            phi_dd[i] = a
    for i in range(3):
        out[OUT.euler_d_filtered_zyx_rad + i] = st[STATE.filt_euler_zyx_rad + i]

    if not att_loop:
        for i in range(3):
            out[OUT.tau_phi_euler_nm + i] = 0.0
            out[OUT.torque_b_flu_nm + i] = 0.0
            out[OUT.s_att_rad_s + i] = 0.0
            out[OUT.e_att_zyx_rad + i] = 0.0
            out[OUT.f_hat_att_rad_s2 + i] = 0.0
        return

    # ---- attitude law, Eq. (24)-(25), with Eq. (38) read as tau_hat_Phi = M22 F_hat_Phi
    base = GLOBAL.att
    inv_b2 = 1.0 / (g[base + GAIN.rbf_width] ** 2)
    nc = centers.shape[1]
    h = np.empty(nc)
    aacc = np.empty(3)
    fha = np.zeros(3)
    for i in range(3):
        ea = st[STATE.filt_euler_zyx_rad + i] - q[3 + i]
        if i == 2:
            ea = wrap_pi(ea)
        eda = st[STATE.filt_rate_zyx_rad_s + i] - qd[3 + i]
        s, u = channel_law(kind, g, base, i, ea, eda, st[STATE.int_att_rad_s + i])
        aacc[i] = phi_dd[i] + u
        out[OUT.s_att_rad_s + i] = s
        out[OUT.e_att_zyx_rad + i] = ea
        if kind == KIND.CNGFTSM:
            rbf_features(ea, eda, centers, inv_b2, h)
            f = 0.0
            for j in range(nc):
                f += Wa[i, j] * h[j]
            fha[i] = f
            if adapt:
                rbf_update(Wa, i, h, s, dt, g[base + GAIN.rbf_inv_delta], g[base + GAIN.rbf_sigma],
                           g[base + GAIN.rbf_w_max])
        if kind == KIND.SMPID and adapt:
            v = st[STATE.int_att_rad_s + i] + ea * dt
            im = g[base + GAIN.pid_i_max]
            st[STATE.int_att_rad_s + i] = im if v > im else (-im if v < -im else v)
        out[OUT.f_hat_att_rad_s2 + i] = fha[i]
    tphi = np.empty(3)
    for i in range(3):
        v = G[3 + i]
        for j in range(3):
            v += (M[3 + i, j] * acc[j] + M[3 + i, 3 + j] * (aacc[j] - fha[j])
                  + C[3 + i, j] * qd[j] + C[3 + i, 3 + j] * qd[3 + j])
        tphi[i] = v
        out[OUT.tau_phi_euler_nm + i] = v
    # body torques from tau_Phi = Q^T tau_b (Eq. 2): solve the 3 x 3 system in closed form
    cph, sph = math.cos(q[3]), math.sin(q[3])
    cth, sth = math.cos(q[4]), math.sin(q[4])
    tbx = tphi[0]
    rr = (tphi[2] + sth * tbx) / cth
    out[OUT.torque_b_flu_nm] = tbx
    out[OUT.torque_b_flu_nm + 1] = cph * tphi[1] + sph * rr
    out[OUT.torque_b_flu_nm + 2] = -sph * tphi[1] + cph * rr


@njit(cache=True, nogil=True)
def controller_step(t, dt, q, qd, ref, prm, g, centers, Wp, Wa, st, adapt, att_loop, out):
    """One step of the composite controller: position law, desired attitude, command
    filter, attitude law, RBF updates. Returns True when the output is valid.

    Invalid input (non-finite state, reference or dt <= 0) leaves every persistent state
    untouched and sets out[OUT.valid] = 0 (validity is data; no exception).
    """
    ok = dt > 0.0 and math.isfinite(dt) and math.isfinite(t)
    for i in range(8):
        ok = ok and math.isfinite(q[i]) and math.isfinite(qd[i])
    for i in range(N_REF):
        ok = ok and math.isfinite(ref[i])
    if not ok:
        for i in range(N_OUT):
            out[i] = np.nan
        out[OUT.valid] = 0.0
        return False

    kind = int(g[GLOBAL.kind])
    variant = int(g[GLOBAL.variant])
    use_com = variant == VARIANT.UNDERACTUATED and g[GLOBAL.use_com] > 0.5
    grav = prm[PRM.g]
    mt = prm[PRM.m_b] + prm[PRM.m1] + prm[PRM.m2]

    # ---- model terms at the Eq. (13) simplification (arm rates set to zero in C)
    M, C, G = model_terms_eq13(q, qd, prm)

    # ---- position errors, Eq. (16)
    e = np.empty(3)
    ed = np.empty(3)
    ff = np.empty(3)
    if use_com:
        # control the system COM c = p + R_b r_b(phi): its translational dynamics are exactly
        # m_tot cddot = thrust R_b e3 - m_tot g e3 + tau_p_ext (Eq. 15 with M12 = 0 holds
        # exactly); the reference p_d maps to c_d = p_d + R_ref r_b(phi) with phi the *state's*
        # joints q[6:8] (measured, or the commanded fallback), the same joints c is built from.
        # Why: Eq. (16) asks e = p_d - p; with r_b of one set of joints on both sides,
        # c_d - c = (p_d - p) + (R_ref - R) r_b(phi), i.e. Eq. (16) once R tracks R_ref. With
        # r_b(phi_ref) in c_d instead, e = 0 holds the body at p = p_d + R (r_b(phi_ref) -
        # r_b(phi)): a lagging arm (phi != phi_ref) leaves that COM offset as a position error
        # (docs/campaigns.md, "Arm servo lag"). The offset's rate uses the state's joint rates
        # (as c's rate does); its acceleration, the feed-forward of Eq. (18), uses the state's
        # joints and rates with the reference's joint acceleration, the only one known (Eq. 13
        # takes the joints' derivatives as negligible; the RBF of Eq. 26-28 takes the rest).
        cc = np.empty(9)
        com_kernel(q, qd, prm, cc)
        r = np.empty(3)
        rd = np.empty(3)
        rdd = np.empty(3)
        _arm_offset(prm, q[6], q[7], qd[6], qd[7],
                    ref[REF.arm_acc_rad_s2], ref[REF.arm_acc_rad_s2 + 1], r, rd, rdd)
        Rr = np.empty((3, 3))
        if st[STATE.filt_init] > 0.5:
            _euler_R(st[STATE.filt_euler_zyx_rad], st[STATE.filt_euler_zyx_rad + 1], st[STATE.filt_euler_zyx_rad + 2], Rr)
        else:
            _euler_R(q[3], q[4], q[5], Rr)
        for i in range(3):
            o = Rr[i, 0] * r[0] + Rr[i, 1] * r[1] + Rr[i, 2] * r[2]
            od = Rr[i, 0] * rd[0] + Rr[i, 1] * rd[1] + Rr[i, 2] * rd[2]
            odd = Rr[i, 0] * rdd[0] + Rr[i, 1] * rdd[1] + Rr[i, 2] * rdd[2]
            e[i] = ref[REF.pos_m + i] + o - cc[i]
            ed[i] = ref[REF.vel_m_s + i] + od - cc[3 + i]
            ff[i] = ref[REF.acc_m_s2 + i] + odd
    else:
        for i in range(3):
            e[i] = ref[REF.pos_m + i] - q[i]
            ed[i] = ref[REF.vel_m_s + i] - qd[i]
            ff[i] = ref[REF.acc_m_s2 + i]

    # saturated error (underactuated option): a large step is approached at a bounded speed
    # instead of demanding an acceleration no tilt-limited thrust can give
    # adaptation and integration stop while the thrust/tilt limits or this clamp are active
    # (anti-windup): the RBF learns the disturbance, not the saturation
    emax = g[GLOBAL.position_error_limit_m]
    clamped = np.zeros(3)
    held = np.zeros(3)
    if emax > 0.0:
        for i in range(3):
            if abs(e[i]) > emax:
                e[i] = emax if e[i] > 0.0 else -emax
                clamped[i] = 1.0
                held[i] = 1.0
    # (the approach shaping of channel_law keeps the motion on s = 0, so adaptation goes on)
    adapt_p = adapt and st[STATE.limited] < 0.5

    # ---- position law, Eq. (17)-(18), and the RBF estimate F_hat_p, Eq. (26)-(28)
    nc = centers.shape[1]
    h = np.empty(nc)
    acc = np.empty(3)
    fhat = np.zeros(3)
    base = GLOBAL.pos
    inv_b2 = 1.0 / (g[base + GAIN.rbf_width] ** 2)
    for i in range(3):
        s, u = channel_law_held(kind, g, base, i, e[i], ed[i], st[STATE.int_pos_m_s + i],
                                held[i] > 0.5)
        acc[i] = ff[i] + u
        out[OUT.s_pos_nwu_m_s + i] = s
        if kind == KIND.CNGFTSM:
            rbf_features(e[i], ed[i], centers, inv_b2, h)
            f = 0.0
            for j in range(nc):
                f += Wp[i, j] * h[j]
            fhat[i] = f
            if adapt_p and clamped[i] < 0.5:
                rbf_update(Wp, i, h, s, dt, g[base + GAIN.rbf_inv_delta], g[base + GAIN.rbf_sigma],
                           g[base + GAIN.rbf_w_max])
        if kind == KIND.SMPID and adapt_p and clamped[i] < 0.5:
            v = st[STATE.int_pos_m_s + i] + e[i] * dt
            im = g[base + GAIN.pid_i_max]
            st[STATE.int_pos_m_s + i] = im if v > im else (-im if v < -im else v)
        out[OUT.e_pos_nwu_m + i] = e[i]
        out[OUT.edot_pos_nwu_m_s + i] = ed[i]
        out[OUT.acc_cmd_nwu_m_s2 + i] = acc[i]
        out[OUT.f_hat_pos_nwu_m_s2 + i] = fhat[i]

    # ---- tau_p, Eq. (19) with Eq. (37): tau_hat = M11 F_hat
    F = np.empty(3)
    if use_com:
        for i in range(3):
            F[i] = mt * (acc[i] - fhat[i])
        F[2] += mt * grav
    else:
        for i in range(3):
            v = G[i]
            for j in range(3):
                v += M[i, j] * (acc[j] - fhat[j]) + C[i, j] * qd[j] + C[i, 3 + j] * qd[3 + j]
            F[i] = v
    for i in range(3):
        out[OUT.tau_p_nwu_n + i] = F[i]

    # ---- desired attitude, Eq. (20)-(23)
    Rd = np.empty((3, 3))
    Fl = np.empty(3)
    T, lim = desired_attitude_kernel(F, ref[REF.yaw_rad], g[GLOBAL.max_tilt_rad], g[GLOBAL.thrust_min_n], g[GLOBAL.thrust_max_n], Rd, Fl)
    eul = np.empty(3)
    euler_from_R(Rd, eul)
    out[OUT.thrust_n] = T
    out[OUT.limited] = lim
    st[STATE.limited] = lim if variant == VARIANT.UNDERACTUATED else 0.0  # anti-windup flag
    for i in range(3):
        out[OUT.euler_d_zyx_rad + i] = eul[i]
        out[OUT.force_limited_nwu_n + i] = Fl[i]
    qq = np.empty(4)
    quat_from_R(Rd, qq)
    for i in range(4):
        out[OUT.quat_d_nwu_flu + i] = qq[i]

    _attitude_block(kind, dt, q, qd, eul, acc, g, centers, Wa, st, adapt, att_loop, M, C, G, out)
    out[OUT.valid] = 1.0
    return True


@njit(cache=True, nogil=True)
def attitude_step(t, dt, q, qd, eul_target, prm, g, centers, Wa, st, adapt, out):
    """The attitude loop alone (Eq. 24-25) for an externally given Phi_d, e.g. the attitude
    setpoint a PX4-like simulator receives; p_ddot of Eq. (25) is taken as 0 (the attitude
    loop does not know the position command). Returns True when the output is valid."""
    ok = dt > 0.0 and math.isfinite(dt)
    for i in range(8):
        ok = ok and math.isfinite(q[i]) and math.isfinite(qd[i])
    for i in range(3):
        ok = ok and math.isfinite(eul_target[i])
    if not ok:
        out[OUT.valid] = 0.0
        return False
    M, C, G = model_terms_eq13(q, qd, prm)
    _attitude_block(int(g[GLOBAL.kind]), dt, q, qd, eul_target, np.zeros(3), g, centers, Wa, st,
                    adapt, True, M, C, G, out)
    out[OUT.valid] = 1.0
    return True
