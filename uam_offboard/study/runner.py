"""Closed-loop runs of the paper's simulation study (Section 5), compiled end to end.

One run = one controller x one scenario x one actuation variant x disturbance on/off:
30 s at 1 kHz, plant and controller stepping together inside one numba loop (the Python
controller object and the plant share the same kernels, so this is the same code path as
``UamController.step_raw`` + ``Plant.step``, minus the interpreter).

Scenarios (Section 5; start at rest, level, at the origin; desired yaw 0; the arm swings
phi1 = sin(0.5 t) in +-pi/3, phi2 = cos(0.5 t) in +-pi/6 throughout):
- ``hover``: p_d = (0, 0, 0);
- ``square``: Eq. (41), its last row "20 < t <= 30" read as 25 < t <= 30;
- ``spiral``: p_d = (0.5 sin t, 0.5 cos t, 0.5 t).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard import _numba_cache
from uam_offboard.control import kernels as K
from uam_offboard.control.config import ControllerConfig, default_config
from uam_offboard.control.controller import pack_gains
from uam_offboard.model.disturbances import paper_disturbance_into
from uam_offboard.model.params import UamParams
from uam_offboard.model.plant import ACTUATION, ARM_MODES, PAPER_SWING, _step, _swing_eval

_numba_cache.install()  # caches keyed by every kernel source (no manual wipe)

__all__ = ["SCENARIOS", "SQUARE_POINTS", "StudyOptions", "Run", "RunResult", "run_one", "reference_at",
           "setpoint_changes"]

SCENARIOS = ("hover", "square", "spiral")
SQUARE_POINTS = np.array([[0, 0, 0], [0, 0, 5], [0, 5, 5], [5, 5, 5], [5, 0, 5], [0, 0, 5]],
                         dtype=np.float64)  # Eq. (41), one row per 5 s segment
DT_S = 1e-3
DURATION_S = 30.0
LOG_EVERY = 10  # decimation of the full trace (100 Hz); errors are kept at 1 kHz


@njit(cache=True, nogil=True)
def _reference(scen, t, ref, swing, ff=True, arm_mode=1):
    """r(t) of the scenario; ``ff`` False zeroes the reference's velocity and acceleration
    (the regulation form of Eq. 16-18 the paper's figures suggest, docs/reproduce.md);
    ``arm_mode`` 0 keeps the arm at rest hanging (the 'arm held' ablation)."""
    for i in range(K.N_REF):
        ref[i] = 0.0
    if scen == 1:  # square, Eq. (41): (0,0,0) for t <= 5, then one corner per 5 s
        k = 0 if t <= 5.0 else min(int(math.ceil(t / 5.0)) - 1, 5)
        for i in range(3):
            ref[K.REF.pos_m + i] = SQUARE_POINTS[k, i]
    elif scen == 2:  # spiral
        s, c = math.sin(t), math.cos(t)
        ref[K.REF.pos_m], ref[K.REF.pos_m + 1], ref[K.REF.pos_m + 2] = 0.5 * s, 0.5 * c, 0.5 * t
        ref[K.REF.vel_m_s], ref[K.REF.vel_m_s + 1], ref[K.REF.vel_m_s + 2] = 0.5 * c, -0.5 * s, 0.5
        ref[K.REF.acc_m_s2], ref[K.REF.acc_m_s2 + 1] = -0.5 * s, -0.5 * c
        if not ff:
            for i in range(6):
                ref[K.REF.vel_m_s + i] = 0.0
    if arm_mode != 1:
        return
    tmp = np.empty(3)
    for j in range(2):
        _swing_eval(t, swing, j, tmp)
        ref[K.REF.arm_rad + j] = tmp[0]
        ref[K.REF.arm_rate_rad_s + j] = tmp[1]
        ref[K.REF.arm_acc_rad_s2 + j] = tmp[2]


@njit(cache=True, nogil=True)
def _simulate(scen, act, n, dt, with_dist, prm, g, centers, arm_prm, err, full,
              ff=True, dist_body=False, arm_mode=1):
    """err (n, 6): position and attitude errors at every step; full (n // LOG_EVERY, 28):
    t, p (3), p_d (3), Phi (3), Phi_d (3), tau_p (3), s_pos (3), thrust, F_hat_x, valid,
    then the position law's own e (3) and edot (3) (COM-based in the underactuated
    variant; for the share of each term, study/metrics.py). Returns #invalid.

    ``dist_body``: Eq. (40) read as body-frame torques (tau_Phi = Q(Phi)^T tau_b, Eq. 2)
    instead of generalised Euler torques; ``arm_mode`` 1 = the paper's swing, 0 = held."""
    nc = centers.shape[1]
    Wp = np.zeros((3, nc))
    Wa = np.zeros((3, nc))
    st = np.zeros(K.N_STATE)
    out = np.empty(K.N_OUT)
    ref = np.empty(K.N_REF)
    x = np.zeros(16)
    tmp = np.empty(3)
    if arm_mode == 1:
        for j in range(2):  # arm on its profile at t = 0, body at rest at the origin
            _swing_eval(0.0, arm_prm, j, tmp)
            x[6 + j] = tmp[0]
            x[14 + j] = tmp[1]
    dist = np.zeros(8)
    u = np.zeros(8)
    nxt = np.empty(16)
    bad = 0
    _reference(scen, 0.0, ref, arm_prm, ff, arm_mode)
    for k in range(n):
        t = k * dt  # ref holds r(t): computed for the previous step's error
        ok = K.controller_step(t, dt, x[0:8], x[8:16], ref, prm, g, centers, Wp, Wa, st,
                               True, True, out)
        if not ok:
            bad += 1
        if act == 1:
            for i in range(6):
                u[i] = out[K.OUT.tau_p_nwu_n + i]  # tau_p then tau_Phi: generalised forces
        else:
            u[0] = out[K.OUT.thrust_n]
            for i in range(3):
                u[1 + i] = out[K.OUT.torque_b_flu_nm + i]
        if with_dist:
            paper_disturbance_into(t, dist)
            if dist_body:  # generalised torque of a body torque tau_b: Q(Phi)^T tau_b
                cph, sph = math.cos(x[3]), math.sin(x[3])
                cth, sth = math.cos(x[4]), math.sin(x[4])
                bx, by, bz = dist[3], dist[4], dist[5]
                dist[3] = bx
                dist[4] = cph * by - sph * bz
                dist[5] = -sth * bx + sph * cth * by + cph * cth * bz
        _step(t, x, dt, u, dist, prm, act, arm_mode, arm_prm, arm_prm[0:2], nxt)
        for i in range(16):
            x[i] = nxt[i]
        # errors after the step against r(t + dt), which the next step's control reuses
        _reference(scen, (k + 1) * dt, ref, arm_prm, ff, arm_mode)
        for i in range(3):
            err[k, i] = ref[K.REF.pos_m + i] - x[i]
            e = out[K.OUT.euler_d_filtered_zyx_rad + i] - x[3 + i]
            err[k, 3 + i] = (e + math.pi) % (2.0 * math.pi) - math.pi
        if k % LOG_EVERY == 0:
            r = k // LOG_EVERY
            full[r, 0] = t + dt
            for i in range(3):
                full[r, 1 + i] = x[i]
                full[r, 4 + i] = ref[K.REF.pos_m + i]
                full[r, 7 + i] = x[3 + i]
                full[r, 10 + i] = out[K.OUT.euler_d_filtered_zyx_rad + i]
                full[r, 13 + i] = out[K.OUT.tau_p_nwu_n + i]
                full[r, 16 + i] = out[K.OUT.s_pos_nwu_m_s + i]
            full[r, 19] = out[K.OUT.thrust_n]
            full[r, 20] = out[K.OUT.f_hat_pos_nwu_m_s2]
            full[r, 21] = 1.0 if ok else 0.0
            for i in range(3):
                full[r, 22 + i] = out[K.OUT.e_pos_nwu_m + i]
                full[r, 25 + i] = out[K.OUT.edot_pos_nwu_m_s + i]
        if not (abs(x[0]) < 1e3 and abs(x[1]) < 1e3 and abs(x[2]) < 1e3):
            return -1  # diverged
    return bad


def reference_at(scenario: str, t_s: float) -> np.ndarray:
    ref = np.empty(K.N_REF)
    _reference(SCENARIOS.index(scenario), float(t_s), ref, PAPER_SWING.vector())
    return ref[0:3].copy()


def setpoint_changes(scenario: str, duration_s: float) -> list[tuple[float, float]]:
    """(t_start, t_end) of each set-point segment: the square's corners, else one segment."""
    if scenario == "square":
        return [(5.0 * i, min(5.0 * (i + 1), duration_s)) for i in range(6) if 5.0 * i < duration_s]
    return [(0.0, duration_s)]


@dataclass(frozen=True)
class StudyOptions:
    """Readings of the paper and set-up choices the study can switch (issue 15: each is a
    row of the ablation table, docs/reproduce.md). Defaults = the published study's reading.

    - ``feedforward``: the position law gets the reference's velocity and acceleration
      (Eq. 16-18 as printed: e = p_d - p, its derivative and pddot_d); False = the
      regulation form, e_dot = -pdot and no pddot_d (what the paper's spiral figures show);
    - ``disturbance_frame``: ``generalised`` (Eq. 40 as torques on the Euler coordinates,
      Eq. 12's tau_Phi) or ``body`` (body-frame torques mapped by Q^T, Eq. 2);
    - ``arm``: ``swing`` (Section 5), ``held`` (at rest, hanging) or ``massless``;
    - ``max_tilt_deg`` / ``cmd_filter_wn_rad_s``: override the controller's (None = keep);
    - ``dt_s``: the integration and control step;
    - ``metric``: ``reach`` (first entry into the band after the peak: how Section 5 reads
      convergence off its figures) or ``settle`` (last exit from the band), metrics.py;
    - ``ss_window``: where each segment's steady-state window opens (metrics.py):
      ``arrival`` (the error has arrived at its steady level; how Table 4 reads, the square
      scoring the hover's numbers) or ``settle`` (the last exit from the 5 %-of-peak band,
      the textbook settling criterion); both are computed and reported either way;
    - ``smpid_kp_ki``: SMPID position (kp, ki) override; (10, 25) puts both roots of
      s^2 + kp s + ki at -5 rad/s (the default (8, 4) has a slow root at -0.54 rad/s);
    - ``ngftsm_beta``: NGFTSM/CNGFTSM position beta override (Lambda = 1/beta): with
      Table 2's 400 the fast-terminal term is ~1e-4 of the linear one and NGFTSM with
      alpha = lambda = c = k is SM; beta ~ 1 gives that term a share of the effort.
    """

    feedforward: bool = True
    disturbance_frame: str = "generalised"
    arm: str = "swing"
    max_tilt_deg: float | None = None
    cmd_filter_wn_rad_s: float | None = None
    dt_s: float = DT_S
    metric: str = "reach"
    ss_window: str = "arrival"
    smpid_kp_ki: tuple[float, float] | None = None
    ngftsm_beta: float | None = None

    def __post_init__(self):
        if self.disturbance_frame not in ("generalised", "body"):
            raise ValueError(f"disturbance_frame: expected generalised|body, got {self.disturbance_frame!r}")
        if self.arm not in ("swing", "held", "massless"):
            raise ValueError(f"arm: expected swing|held|massless, got {self.arm!r}")
        if self.metric not in ("settle", "reach"):
            raise ValueError(f"metric: expected settle|reach, got {self.metric!r}")
        if self.ss_window not in ("arrival", "settle"):
            raise ValueError(f"ss_window: expected arrival|settle, got {self.ss_window!r}")
        if self.ngftsm_beta is not None and not self.ngftsm_beta > 0.0:
            raise ValueError(f"ngftsm_beta: expected > 0, got {self.ngftsm_beta!r}")
        if not (0.0 < self.dt_s <= 0.01):
            raise ValueError(f"dt_s: expected 0 < dt_s <= 0.01, got {self.dt_s!r}")

    def config_for(self, cfg: ControllerConfig) -> ControllerConfig:
        ch = {}
        if self.max_tilt_deg is not None:
            ch["max_tilt_deg"] = self.max_tilt_deg
        if self.cmd_filter_wn_rad_s is not None:
            ch["cmd_filter_wn_rad_s"] = self.cmd_filter_wn_rad_s
        if self.ngftsm_beta is not None and cfg.name in ("ngftsm", "cngftsm"):
            ch["position"] = dataclasses.replace(cfg.position, beta=(float(self.ngftsm_beta),) * 3)
        if self.smpid_kp_ki is not None:
            kp, ki = self.smpid_kp_ki
            ch["smpid_position"] = dataclasses.replace(cfg.smpid_position, kp=(float(kp),) * 3,
                                                       ki=(float(ki),) * 3)
        return dataclasses.replace(cfg, **ch) if ch else cfg

    def params_for(self, params: UamParams) -> UamParams:
        if self.arm != "massless":
            return params
        return params.replace(link1_mass_kg=0.0, link2_mass_kg=0.0,
                              link1_inertia_kg_m2=(0.0, 0.0, 0.0),
                              link2_inertia_kg_m2=(0.0, 0.0, 0.0))


DEFAULT_OPTIONS = StudyOptions()


@dataclass(frozen=True)
class Run:
    controller: str
    scenario: str
    variant: str
    disturbance: bool
    duration_s: float = DURATION_S
    dt_s: float = DT_S
    options: StudyOptions = DEFAULT_OPTIONS


@dataclass
class RunResult:
    run: Run
    diverged: bool
    invalid_steps: int
    err: np.ndarray      # (n, 6) position (m) and attitude (rad) errors, 1 kHz
    trace: np.ndarray    # (n // 10, 28) decimated full trace


def run_one(run: Run, config: ControllerConfig | None = None,
            params: UamParams | None = None) -> RunResult:
    opt = run.options
    params = opt.params_for(params or UamParams.paper())
    cfg = opt.config_for(config or default_config(run.controller, run.variant))
    g = pack_gains(cfg)
    rbf = cfg.rbf_position
    centers = np.array([rbf.centers_e, rbf.centers_edot], dtype=np.float64)
    dt = opt.dt_s if opt.dt_s != DT_S else run.dt_s
    n = int(round(run.duration_s / dt))
    err = np.zeros((n, 6))
    full = np.zeros(((n + LOG_EVERY - 1) // LOG_EVERY, 28))
    arm_prm = np.concatenate([PAPER_SWING.vector(), [12.0, 1.0]])
    res = _simulate(SCENARIOS.index(run.scenario), ACTUATION[run.variant], n, dt,
                    run.disturbance, params.as_vector(), g, centers, arm_prm, err, full,
                    opt.feedforward, opt.disturbance_frame == "body",
                    1 if opt.arm == "swing" else 0)
    assert ARM_MODES["swing"] == 1
    return RunResult(run=run, diverged=res < 0, invalid_steps=max(res, 0), err=err,
                     trace=full)
