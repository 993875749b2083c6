"""The position loop around PX4's attitude and rate loops, linearised: frequency responses,
margins, and the attitude lead that the margin allows.

Pure numbers (numpy). One tilt axis about hover; small angles; the system COM design
(docs/control.md, "Underactuated cascade": c'' = g theta, no zeros).

**The loop, as flown** (flight/setpoint.py ``OffboardControl.step``):

    e = r - c (measured: the estimate, position ``pos_delay_s`` old and predicted forward by
        the telemetry age, velocity ``pos_delay_s + telemetry_delay_s`` old)
    a_cmd = (alpha + lam) edot + alpha lam e + F_hat,  F_hat' = ka s, s = edot + alpha e
          (Eq. 17-18 at small errors, NGFTSM's fast-terminal term negligible; the RBF of
          Eq. 36 near xi = 0 is an integral of s with ka = sum(h_j(0)^2) / delta)
    theta_d = a_cmd / g                                  (Eq. 20-22 at small angles)
    theta_sp = theta_d + lead * d/dt F(theta_d)          (the lead; F the command filter)
    -> ZOH at the control rate, the setpoint delay, PX4 (attitude P -> rate PID -> motors)
    -> c'' = g theta

PX4's inner loops in the units the simulator's look-alike uses (sim/attitude_control.py;
PX4 ``AttitudeControl``, ``RateControl``): rate setpoint = MC_PITCH_P (theta_sp - theta),
angular acceleration = P e_w + I int e_w - D d/dt w (D on the gyro, low-passed at
MC_DTERM_CUTOFF), through the motors' first-order lag, on a gyro filtered at
IMU_GYRO_CUTOFF.

:func:`inner_response` gives theta / theta_sp of those loops (within 0.02 in gain and 2 deg
of the simulator's measured response, tests/unit/test_leadlag_margin.py), :func:`loop_gain`
the whole open loop, :func:`margins` its stability, gain and phase margins and peak
sensitivity, :func:`best_lead` the lead that would maximise the distance to -1 for one
vehicle (docs/control.md, "The attitude lead and PX4's lag"; tools/leadlag_margin.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["InnerLoop", "OuterLoop", "inner_response", "loop_gain", "margins", "margins_of",
           "Margins", "rbf_integral_gain", "outer_from_config", "best_lead", "schedule",
           "scheduled_config", "MIN_INV_MS"]


@dataclass(frozen=True)
class InnerLoop:
    """PX4's attitude and rate loops about one tilt axis (angular-acceleration units)."""

    att_p: float = 6.5                # 1/s: MC_PITCH_P
    rate_p: float = 20.0              # rad/s^2 per rad/s
    rate_i: float = 26.0              # rad/s^2 per rad
    rate_d: float = 0.4               # rad/s^2 per rad/s^2
    dterm_cutoff_hz: float = 30.0     # MC_DTERM_CUTOFF
    gyro_cutoff_hz: float = 40.0      # the rate estimate's low-pass (IMU_GYRO_CUTOFF)
    motor_time_constant_s: float = 0.03
    attitude_delay_s: float = 0.002   # the attitude estimate's age
    attitude_rate_hz: float = 250.0   # the attitude loop's rate (a ZOH: half a period)
    inertia_ratio: float = 1.0        # the rate loop's inertia / the axis' true inertia

    def scaled(self, *, att_p: float = 1.0, rate_p: float = 1.0, rate_i: float = 1.0,
               rate_d: float = 1.0) -> InnerLoop:
        from dataclasses import replace
        return replace(self, att_p=self.att_p * att_p, rate_p=self.rate_p * rate_p,
                       rate_i=self.rate_i * rate_i, rate_d=self.rate_d * rate_d)


def _lp1(s, f_hz):
    return 1.0 / (1.0 + s / (2.0 * math.pi * f_hz)) if f_hz > 0 else np.ones_like(s)


def inner_response(w_rad_s, inner: InnerLoop) -> np.ndarray:
    """theta / theta_sp of PX4's loops at the frequencies ``w_rad_s`` (complex)."""
    s = 1j * np.asarray(w_rad_s, dtype=float)
    m = inner
    motor = 1.0 / (1.0 + m.motor_time_constant_s * s) if m.motor_time_constant_s > 0 else 1.0
    gyro = _lp1(s, m.gyro_cutoff_hz)
    # angular acceleration per commanded angular acceleration: the motors
    plant = m.inertia_ratio * motor / s                  # w / alpha_cmd
    pi = m.rate_p + m.rate_i / s
    d = m.rate_d * s * _lp1(s, m.dterm_cutoff_hz)
    rate_cl = plant * pi / (1.0 + plant * gyro * (pi + d))   # w / w_sp
    zoh = np.exp(-s * (0.5 / m.attitude_rate_hz + m.attitude_delay_s))
    att_ol = m.att_p * rate_cl / s
    return att_ol / (1.0 + att_ol * zoh) * np.exp(-s * 0.5 / m.attitude_rate_hz)


@dataclass(frozen=True)
class OuterLoop:
    """The app's side of the loop: the position law's linear part, the lead, the link."""

    kp: float                          # 1/s^2: alpha lam (+ the RBF's ka)
    kd: float                          # 1/s: alpha + lam
    ki: float = 0.0                    # 1/s^3: the RBF's ka alpha
    lead_s: float = 0.1                # controller.attitude_lead_s
    cmd_filter_wn_rad_s: float = 60.0
    cmd_filter_zeta: float = 1.0
    period_s: float = 0.01             # the control period (ZOH: half of it)
    setpoint_delay_s: float = 0.01     # tick -> setpoint in force on the vehicle
    telemetry_delay_s: float = 0.002   # the telemetry's age at the tick (predicted forward)
    pos_delay_s: float = 0.010         # the estimator's own delay (not predicted)


def rbf_integral_gain(rbf) -> float:
    """ka = sum(h_j(0)^2) / delta: the RBF of Eq. (36) near xi = 0 (an integral of s)."""
    h0 = [math.exp(-(ce * ce + cd * cd) / rbf.width ** 2)
          for ce, cd in zip(rbf.centers_e, rbf.centers_edot, strict=True)]
    return sum(v * v for v in h0) / rbf.delta


def outer_from_config(cfg, *, rbf: bool, axis: int = 0, **kw) -> OuterLoop:
    """:class:`OuterLoop` of a ControllerConfig's position loop (``kw``: the link, lead).

    NGFTSM/CNGFTSM: Kp = alpha lam (+ ka), Kd = alpha + lam (+ Ki = ka alpha with the RBF);
    SM: s = edot + c e, a = c edot + k s -> Kp = c k, Kd = c + k; SMPID: s = edot + kp e +
    ki int e, a = kp edot + ki e + k s -> Kp = ki + k kp, Kd = kp + k, Ki = k ki
    (docs/control.md, "Baselines and their gains")."""
    kw.setdefault("cmd_filter_wn_rad_s", cfg.cmd_filter_wn_rad_s)
    kw.setdefault("cmd_filter_zeta", cfg.cmd_filter_zeta)
    if cfg.name == "sm":
        c, k = cfg.sm_position.c[axis], cfg.sm_position.k[axis]
        return OuterLoop(kp=c * k, kd=c + k, **kw)
    if cfg.name == "smpid":
        g = cfg.smpid_position
        kp, ki, k = g.kp[axis], g.ki[axis], g.k[axis]
        return OuterLoop(kp=ki + k * kp, kd=kp + k, ki=k * ki, **kw)
    a, lam = cfg.position.alpha[axis], cfg.position.lam[axis]
    ka = rbf_integral_gain(cfg.rbf_position) if rbf else 0.0
    return OuterLoop(kp=a * lam + ka, kd=a + lam, ki=ka * a, **kw)


def loop_gain(w_rad_s, outer: OuterLoop, inner: InnerLoop) -> np.ndarray:
    """The open loop at the frequencies ``w_rad_s``, broken at the measured COM position
    (complex; the closed loop is stable with margins when this one's Nyquist plot keeps
    clear of -1)."""
    w = np.asarray(w_rad_s, dtype=float)
    s = 1j * w
    o = outer
    pos_meas = np.exp(-s * o.pos_delay_s)
    vel_meas = np.exp(-s * (o.pos_delay_s + o.telemetry_delay_s))
    law = (o.kp + o.ki / s) * pos_meas + o.kd * s * vel_meas       # a_cmd / (-c)
    wn, z = o.cmd_filter_wn_rad_s, o.cmd_filter_zeta
    filt = wn * wn / (s * s + 2.0 * z * wn * s + wn * wn)
    lead = 1.0 + o.lead_s * s * filt
    link = np.exp(-s * (0.5 * o.period_s + o.setpoint_delay_s))
    return law * lead * link * inner_response(w, inner) / (s * s)  # g theta_d / g, c'' = g theta


@dataclass(frozen=True)
class Margins:
    """How far the loop is from a limit cycle (docs/control.md)."""

    stable: bool              # the Nyquist criterion (no encirclement of -1)
    gain_margin: float        # the smallest gain increase that reaches -1 (inf: none)
    phase_crossover_rad_s: float   # where it would oscillate then
    phase_margin_deg: float   # 180 + phase of L at its highest gain crossover
    crossover_rad_s: float
    peak_sensitivity: float   # Ms = max |1 / (1 + L)|; 1 / Ms: the distance of L to -1

    @property
    def gain_margin_db(self) -> float:
        return 20.0 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf


_W = np.logspace(-3.0, 3.0, 24000)


def margins(outer: OuterLoop, inner: InnerLoop, w_rad_s=None) -> Margins:
    """:func:`margins_of` :func:`loop_gain` (three integrators at s = 0 with the RBF's
    integral, two without), on a log grid of 1e-3 .. 1e3 rad/s by default."""
    w = _W if w_rad_s is None else np.asarray(w_rad_s, dtype=float)
    return margins_of(w, loop_gain(w, outer, inner), 3 if outer.ki > 0 else 2)


def margins_of(w_rad_s, L, n_integrators: int) -> Margins:
    """Stability and margins of an open loop ``L`` sampled at ``w_rad_s`` (increasing, from
    near 0 to where ``|L|`` is small) that has ``n_integrators`` poles at s = 0 and no other
    pole in the right half-plane.

    Nyquist: arg(1 + L) starts at -90 deg x ``n_integrators`` at 0+; the closed loop has
    no right-half-plane pole iff it ends at 0 (the indentation around the origin turns by
    -180 deg x ``n_integrators``, each half-axis by this sweep). The gain margin is the
    smallest gain increase that puts a crossing of the negative real axis on -1."""
    w = np.asarray(w_rad_s, dtype=float)
    L = np.asarray(L, dtype=complex)
    arg = np.unwrap(np.angle(1.0 + L))
    arg += -n_integrators * math.pi / 2.0 - arg[0]
    stable = abs(arg[-1]) < math.pi
    mag = np.abs(L)
    gm, wp = math.inf, math.nan
    im = L.imag
    for i in np.nonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))[0]:
        f = im[i] / (im[i] - im[i + 1])
        re = L.real[i] + f * (L.real[i + 1] - L.real[i])
        if -1.0 < re < 0.0 and -1.0 / re < gm:
            gm, wp = -1.0 / re, float(w[i] + f * (w[i + 1] - w[i]))
    above = np.nonzero(mag >= 1.0)[0]
    i_c = int(above[-1]) if len(above) else 0
    pm = (math.degrees(float(np.angle(L[i_c]))) + 180.0) % 360.0
    if pm > 180.0:
        pm -= 360.0
    ms = float(np.max(1.0 / np.abs(1.0 + L)))
    return Margins(stable=bool(stable), gain_margin=gm, phase_crossover_rad_s=wp,
                   phase_margin_deg=pm, crossover_rad_s=float(w[i_c]), peak_sensitivity=ms)


def best_lead(outer: OuterLoop, inner: InnerLoop, leads_s=None, w_rad_s=None
              ) -> tuple[float, Margins]:
    """The lead among ``leads_s`` (default 0 .. 0.3 s by 0.01) whose loop is stable with the
    largest 1 / Ms (the distance of the Nyquist plot to -1); (nan, margins at the first
    lead) when none is stable."""
    from dataclasses import replace
    leads = np.arange(0.0, 0.301, 0.01) if leads_s is None else np.asarray(leads_s, float)
    best, best_m, first = math.nan, None, None
    for lead in leads:
        m = margins(replace(outer, lead_s=float(lead)), inner, w_rad_s)
        first = first or m
        if m.stable and (best_m is None or m.peak_sensitivity < best_m.peak_sensitivity):
            best, best_m = float(lead), m
    return best, (best_m if best_m is not None else first)


def schedule(outer: OuterLoop, inner: InnerLoop, rbf, *, min_inv_ms: float = 0.12,
             deltas=(None, 0.4, 0.5, 0.7), leads_s=None, w_rad_s=None
             ) -> tuple[float, float, Margins]:
    """A gain schedule from the inner loop: the shipped lead and RBF rate when their loop
    keeps 1 / Ms >= ``min_inv_ms``; else, slowing the RBF step by step (``deltas``, None:
    the shipped one), the lead with the largest margin at the first RBF rate that reaches
    it (the slowest one's best if none does). Returns (delta, lead_s, margins)."""
    from dataclasses import replace
    m0 = margins(outer, inner, w_rad_s)
    if m0.stable and 1.0 / m0.peak_sensitivity >= min_inv_ms:
        return float(rbf.delta), outer.lead_s, m0
    ka0 = rbf_integral_gain(rbf)
    alpha_lam = outer.kp - ka0
    alpha = outer.ki / ka0 if ka0 > 0 else 0.0
    best = None
    for d in deltas:
        delta = float(rbf.delta if d is None else d)
        ka = ka0 * rbf.delta / delta
        o = replace(outer, kp=alpha_lam + ka, ki=ka * alpha)
        lead, m = best_lead(o, inner, leads_s, w_rad_s)
        best = (delta, lead, m)
        if m.stable and 1.0 / m.peak_sensitivity >= min_inv_ms:
            break
    return best


#: the margin the schedule keeps: 1 / Ms >= 0.18 (Ms <= 5.6). The shipped missions' loop has
#: 1/Ms 0.24 at the median of the field spread; every draw below 0.08 limit-cycled in the
#: campaigns and 0.12 still left two (docs/campaigns.md, Results 9)
MIN_INV_MS = 0.18


def scheduled_config(cfg, lead_s: float, inner: InnerLoop, *, period_s: float,
                     setpoint_delay_s: float, telemetry_delay_s: float,
                     min_inv_ms: float = MIN_INV_MS):
    """The controller config and lead for a vehicle whose inner loop is ``inner`` (a
    measured or identified model of PX4's attitude/rate loops and motors): the mission's own
    when its loop keeps ``min_inv_ms``, else :func:`schedule`'s slower RBF and lead.
    Only CNGFTSM's position RBF is scheduled; other laws keep their gains and get the lead
    with the largest margin. Returns (config, lead_s, margins)."""
    from dataclasses import replace
    rbf = cfg.name == "cngftsm"
    o = outer_from_config(cfg, rbf=rbf, lead_s=lead_s, period_s=period_s,
                          setpoint_delay_s=setpoint_delay_s,
                          telemetry_delay_s=telemetry_delay_s)
    if not rbf:
        m0 = margins(o, inner)
        if m0.stable and 1.0 / m0.peak_sensitivity >= min_inv_ms:
            return cfg, float(lead_s), m0
        lead, m = best_lead(o, inner)
        return cfg, (float(lead_s) if math.isnan(lead) else lead), m
    delta, lead, m = schedule(o, inner, cfg.rbf_position, min_inv_ms=min_inv_ms)
    if math.isnan(lead):
        return cfg, float(lead_s), m
    if delta != cfg.rbf_position.delta:
        cfg = replace(cfg, rbf_position=replace(cfg.rbf_position, delta=delta))
    return cfg, lead, m
