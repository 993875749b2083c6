"""Controller gains: typed, documented, with the paper's Table 2 and our tuned underactuated
defaults. See docs/control.md for where every number comes from.

Two variants:
- ``full``: the paper's idealised study (generalised forces on p and Phi applied directly):
  Table 2 gains for every controller that uses them.
- ``underactuated``: what flies through attitude setpoints (thrust along the actual body axis).
  The position loop controls the system COM with a bandwidth well below the attitude loop's
  (docs/control.md, "Underactuated cascade"), and the RBF adaptation rate is limited.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from uam_offboard.config import LineMap, from_mapping, param
from uam_offboard.errors import ConfigError
from uam_offboard.model.params import UamParams

__all__ = [
    "CONTROLLERS", "VARIANTS", "SurfaceGains", "RbfGains", "SmGains", "SmpidGains",
    "ControllerConfig", "default_config", "gains_from_mapping", "baselines_follow_surface",
]

CONTROLLERS = ("cngftsm", "ngftsm", "sm", "smpid")
VARIANTS = ("full", "underactuated")

_V3 = dict(length=3)


@dataclass(frozen=True)
class SurfaceGains:
    """NGFTSM surface and law of Eq. (17)-(18) / (24): s = edot + Gamma e^k + Lambda |e|^(mu/nu) sgn e."""

    alpha: tuple[float, float, float] = param((50.0, 50.0, 50.0), unit="1/s", lo=0.0,
                                              lo_open=True, hi=1e4, doc="Gamma = diag(alpha) (Table 2: 50)", **_V3)
    beta: tuple[float, float, float] = param((400.0, 400.0, 400.0), unit="s m^(mu/nu-1)", lo=0.0,
                                             lo_open=True, hi=1e9, doc="Lambda = diag(1/beta) (Table 2: 1/400)", **_V3)
    lam: tuple[float, float, float] = param((20.0, 20.0, 20.0), unit="1/s", lo=0.0, lo_open=True,
                                            hi=1e4, doc="lambda: reaching gain of Eq. (18) (Table 2: 20)", **_V3)
    eta: tuple[float, float, float] = param((0.01, 0.01, 0.01), unit="m/s^2 or rad/s^2", lo=0.0,
                                            hi=1e3, doc="eta: switching gain (Table 2: 0.01)", **_V3)
    k: int = param(1, unit="-", lo=1, hi=9, doc="odd exponent k of Theta(e) = e^k (not in the paper; 1 keeps a linear term at e = 0)")
    mu: int = param(5, unit="-", lo=1, hi=99, doc="odd numerator of the fast-terminal exponent mu/nu > 1")
    nu: int = param(3, unit="-", lo=1, hi=99, doc="odd denominator of mu/nu")
    boundary_layer: float = param(0.0, unit="m/s or rad/s", lo=0.0, hi=10.0,
                                  doc="sgn(s) -> sat(s / phi) within |s| < phi; 0 keeps the paper's sgn")
    approach_accel: float = param(0.0, unit="m/s^2 or rad/s^2", lo=0.0, hi=100.0,
                                  doc="approach shaping of this loop's surface (every law): beyond "
                                      "|e| = a / slope^2 the slope term becomes sqrt(2 a |e|), so on s = 0 "
                                      "the error closes braking at a; 0 = off (the paper's form)")
    approach_speed: float = param(0.0, unit="m/s or rad/s", lo=0.0, hi=100.0,
                                  doc="cap of that shaped slope term: the approach speed; 0 = no cap")

    def __post_init__(self):
        for name in ("k", "mu", "nu"):
            if getattr(self, name) % 2 != 1:
                raise ValueError(f"{name} must be an odd integer (Eq. 17), got {getattr(self, name)}")
        if self.mu <= self.nu:
            raise ValueError(f"mu must exceed nu (Eq. 17 requires mu > nu), got mu={self.mu}, nu={self.nu}")


@dataclass(frozen=True)
class RbfGains:
    """RBF estimator of Eq. (26)-(28), (36): h_j = exp(-||xi - c_j||^2 / b^2), xi = [e, edot]."""

    centers_e: tuple[float, ...] = param((-1.0, -0.5, 0.0, 0.5, 1.0), unit="m or rad",
                                         doc="c_j first row (Table 2)")
    centers_edot: tuple[float, ...] = param((-1.0, -0.5, 0.0, 0.5, 1.0), unit="m/s or rad/s",
                                            doc="c_j second row (Table 2)")
    width: float = param(5.0, unit="-", lo=0.0, lo_open=True, hi=1e3, doc="b_j (Table 2: 5)")
    delta: float = param(0.01, unit="-", lo=0.0, lo_open=True, hi=1e6,
                         doc="delta: adaptation law What_dot = -(1/delta) s h (Table 2: delta_p 0.01, delta_Phi 15)")
    w_max: float = param(50.0, unit="m/s^2 or rad/s^2", lo=0.0, lo_open=True, hi=1e6,
                         doc="projection bound ||W_i|| <= w_max per channel (flight-worthiness)")
    sigma: float = param(0.0, unit="1/s", lo=0.0, hi=100.0,
                         doc="sigma-modification leakage (0 = off; projection already bounds W)")

    def __post_init__(self):
        if len(self.centers_e) != len(self.centers_edot) or not self.centers_e:
            raise ValueError("centers_e and centers_edot must have the same, nonzero length")


@dataclass(frozen=True)
class SmGains:
    """SM baseline (refs [21]): s = edot + c e, reaching law sdot = -k s - eps sgn(s)."""

    c: tuple[float, float, float] = param((8.0, 8.0, 8.0), unit="1/s", lo=0.0, lo_open=True, hi=1e4, doc="surface slope", **_V3)
    k: tuple[float, float, float] = param((10.0, 10.0, 10.0), unit="1/s", lo=0.0, hi=1e4, doc="exponential reaching gain", **_V3)
    eps: tuple[float, float, float] = param((0.01, 0.01, 0.01), unit="m/s^2 or rad/s^2", lo=0.0, hi=1e3, doc="switching gain", **_V3)
    boundary_layer: float = param(0.0, unit="m/s or rad/s", lo=0.0, hi=10.0, doc="sat(s/phi) instead of sgn(s); 0 = sgn")


@dataclass(frozen=True)
class SmpidGains:
    """SMPID baseline (refs [23]): s = edot + kp e + ki int(e), sdot = -k s - eps sgn(s)."""

    kp: tuple[float, float, float] = param((8.0, 8.0, 8.0), unit="1/s", lo=0.0, lo_open=True, hi=1e4, doc="proportional slope", **_V3)
    ki: tuple[float, float, float] = param((4.0, 4.0, 4.0), unit="1/s^2", lo=0.0, hi=1e5, doc="integral slope", **_V3)
    k: tuple[float, float, float] = param((10.0, 10.0, 10.0), unit="1/s", lo=0.0, hi=1e4, doc="exponential reaching gain", **_V3)
    eps: tuple[float, float, float] = param((0.01, 0.01, 0.01), unit="m/s^2 or rad/s^2", lo=0.0, hi=1e3, doc="switching gain", **_V3)
    i_max: float = param(1.0, unit="m s or rad s", lo=0.0, lo_open=True, hi=1e3, doc="anti-windup clamp of int(e)")
    boundary_layer: float = param(0.0, unit="m/s or rad/s", lo=0.0, hi=10.0, doc="sat(s/phi) instead of sgn(s); 0 = sgn")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller needs besides the vehicle model."""

    name: str = param("cngftsm", unit="-", choices=CONTROLLERS, doc="which control law")
    variant: str = param("full", unit="-", choices=VARIANTS, doc="full (generalised forces) or underactuated")
    position: SurfaceGains = param(default_factory=SurfaceGains, unit="-", doc="NGFTSM position loop, Eq. (16)-(19)")
    attitude: SurfaceGains = param(default_factory=SurfaceGains, unit="-", doc="NGFTSM attitude loop, Eq. (24)-(25)")
    rbf_position: RbfGains = param(default_factory=RbfGains, unit="-", doc="RBF of the position channels (delta_p)")
    rbf_attitude: RbfGains = param(default_factory=lambda: RbfGains(delta=15.0), unit="-", doc="RBF of the attitude channels (delta_Phi)")
    sm_position: SmGains = param(default_factory=SmGains, unit="-", doc="SM baseline, position")
    sm_attitude: SmGains = param(default_factory=lambda: SmGains(c=(50.0,) * 3, k=(20.0,) * 3), unit="-", doc="SM baseline, attitude")
    smpid_position: SmpidGains = param(default_factory=SmpidGains, unit="-", doc="SMPID baseline, position")
    smpid_attitude: SmpidGains = param(default_factory=lambda: SmpidGains(kp=(50.0,) * 3, ki=(100.0,) * 3, k=(20.0,) * 3), unit="-", doc="SMPID baseline, attitude")
    max_tilt_deg: float = param(35.0, unit="deg", lo=1.0, hi=80.0, doc="tilt limit of the desired attitude (keeps the vertical force)")
    thrust_min_n: float = param(1.0, unit="N", lo=0.0, hi=1e4, doc="lowest commanded collective thrust")
    thrust_max_n: float = param(80.0, unit="N", lo=0.0, lo_open=True, hi=1e4, doc="highest commanded collective thrust")
    cmd_filter_wn_rad_s: float = param(60.0, unit="rad/s", lo=1.0, hi=1000.0,
                                       doc="bandwidth of the 2nd-order command filter giving Phi_d, Phidot_d, Phiddot_d")
    cmd_filter_zeta: float = param(1.0, unit="-", lo=0.3, hi=3.0, doc="damping of that filter")
    position_error_limit_m: float = param(0.0, unit="m", lo=0.0, hi=1e3,
                                          doc="clamp of each position error fed to the law (0 = off, the paper's form)")
    use_com: bool = param(True, unit="-", doc="underactuated: control the system COM (docs/control.md); full ignores it")

    def __post_init__(self):
        if self.thrust_min_n >= self.thrust_max_n:
            raise ValueError("thrust_min_n must be below thrust_max_n")


# Eq. (39)'s force disturbance tau_p-ext, bound per axis: 5 N in x, y and z on every segment
# (the constant [5 5 5] of [0, 10] s, amplitude-5 sinusoids on (10, 30] s); pinned against
# model/disturbances.py by tests/unit/test_ss2_approach_rule.py
EQ39_FORCE_BOUND_N = 5.0


def approach_accel_rule(max_tilt_deg: float, force_bound_n: float, total_mass_kg: float,
                        gravity_m_s2: float, step_m_s2: float = 0.5) -> float:
    """Braking acceleration of the shaped approach that stays feasible with the worst
    disturbance bounded by ``force_bound_n`` = d on each axis (Eq. 39) acting against the
    vehicle, rounded DOWN to ``step_m_s2``.

    The extraction's tilt limit (Eq. 20-22, kernels.py ``desired_attitude_kernel``) is a cone
    on the force vector: |F_h| <= F_z tan(max_tilt). Paper frame z-up, the disturbance adds
    to the thrust (m pddot = F + d - m g e_z), so the worst case is:
    - d_z = +d: the law lowers the vertical force to F_z = m g - d, shrinking the cone;
    - braking along one horizontal axis with d against it (F_1 = m a + d) while holding the
      other against d (F_2 = d): |(m a + d, d)| <= F_z tan(max_tilt), i.e.
      a = (sqrt((F_z tan(max_tilt))^2 - d^2) - d) / m.
    Raises ValueError on bad input or when that a is below one step (infeasible)."""
    if not (0.0 < max_tilt_deg < 90.0 and force_bound_n >= 0.0 and total_mass_kg > 0.0
            and gravity_m_s2 > 0.0 and step_m_s2 > 0.0
            and all(math.isfinite(v) for v in (max_tilt_deg, force_bound_n, total_mass_kg,
                                               gravity_m_s2, step_m_s2))):
        raise ValueError("approach_accel_rule: need finite 0 < max_tilt_deg < 90, force_bound_n >= 0, "
                         "total_mass_kg > 0, gravity_m_s2 > 0, step_m_s2 > 0; got "
                         f"{max_tilt_deg}, {force_bound_n}, {total_mass_kg}, {gravity_m_s2}, {step_m_s2}")
    d, m = force_bound_n, total_mass_kg
    fz_n = m * gravity_m_s2 - d
    if fz_n <= 0.0:
        raise ValueError(f"approach_accel_rule: the disturbance's {d} N along z lifts the "
                         f"{m} kg vehicle (m g = {m * gravity_m_s2:.3f} N): no vertical thrust left "
                         "for the tilt limit to act on")
    fh_cap_n = fz_n * math.tan(math.radians(max_tilt_deg))
    if fh_cap_n <= d:
        raise ValueError(f"approach_accel_rule: the tilt limit's F_z tan({max_tilt_deg} deg) = "
                         f"{fh_cap_n:.3f} N at F_z = m g - d = {fz_n:.3f} N does not cover the "
                         f"disturbance's {d} N on the held axis")
    a = (math.sqrt(fh_cap_n * fh_cap_n - d * d) - d) / m
    steps = math.floor(a / step_m_s2 + 1e-9)   # 1e-9: an exact multiple stays itself
    if steps < 1:
        raise ValueError(f"approach_accel_rule: the tilt limit at F_z = {fz_n:.3f} N does not "
                         f"cover the disturbance's {d} N per axis plus {step_m_s2} m/s^2 of "
                         f"braking (a = {a:.3f} m/s^2)")
    return steps * step_m_s2


# braking acceleration of the shaped approach (SurfaceGains.approach_accel), from the paper's
# vehicle (Table 1: m = 1.8 + 0.5 + 0.5 = 2.8 kg, g = 9.81 m/s^2), the default 35 deg tilt limit
# and Eq. (39)'s 5 N per axis: F_z = 27.47 - 5 = 22.47 N, F_z tan 35 deg = 15.73 N,
# (sqrt(15.73^2 - 5^2) - 5) / 2.8 = 3.54 -> 3.5 m/s^2 (docs/reproduce.md, "Underactuated square";
# was 5.5 by an arbitrary 80 % margin, then 5.0 by the one-axis reading at F_z = m g)
_PAPER = UamParams.paper()
APPROACH_ACCEL_M_S2 = approach_accel_rule(ControllerConfig().max_tilt_deg, EQ39_FORCE_BOUND_N,
                                          _PAPER.total_mass_kg, _PAPER.gravity_m_s2)


def _underactuated_defaults(name: str) -> dict:
    """Tuned for the cascade through attitude setpoints (docs/control.md): the position loop
    controls the system COM with both surface poles at -10 rad/s (Kp = 100 s^-2,
    Kd = 20 s^-1), the attitude loop keeps Table 2 (poles at -20 and -50 rad/s), every
    baseline gets the same linear position gains so that only the law differs, and
    delta_p = 0.05 (Table 2: 0.01) gives the RBF an adaptation gain sum(h^2)/delta ~ 92 s^-2,
    which keeps every closed-loop pole damped (zeta >= 0.45, tools/linear_analysis.py).
    Large errors: the 0.5 m clamp bounds the approach speed and, beyond |e| = a / alpha^2
    (0.035 m here; 0.56 m with the missions' alpha = 2.5, 0.875 m with the polygon's 2, i.e.
    never below the clamp; an alpha above sqrt(a / 0.5 m) = 2.65 would bring it inside),
    the position surface is shaped so that every law brakes at
    a = APPROACH_ACCEL_M_S2 = 3.5 m/s^2: what the 35 deg tilt cone leaves with Eq. (39)'s
    5 N on every axis against the vehicle (vertical thrust m g - 5 N, 5 N held on the other
    horizontal axis, 5 N against the braking), rounded down to 0.5 m/s^2
    (``approach_accel_rule``)."""
    pos = SurfaceGains(alpha=(10.0,) * 3, beta=(400.0,) * 3, lam=(10.0,) * 3, eta=(0.01,) * 3,
                       boundary_layer=0.05, approach_accel=APPROACH_ACCEL_M_S2)
    att = SurfaceGains(boundary_layer=0.05)
    return dict(
        position=pos, attitude=att,
        rbf_position=RbfGains(delta=0.05, w_max=20.0),
        rbf_attitude=RbfGains(delta=15.0, w_max=20.0),
        sm_position=SmGains(c=(10.0,) * 3, k=(10.0,) * 3, eps=(0.01,) * 3, boundary_layer=0.05),
        sm_attitude=SmGains(c=(50.0,) * 3, k=(20.0,) * 3, boundary_layer=0.05),
        smpid_position=SmpidGains(kp=(10.0,) * 3, ki=(4.0,) * 3, k=(10.0,) * 3, boundary_layer=0.05),
        smpid_attitude=SmpidGains(kp=(50.0,) * 3, ki=(100.0,) * 3, k=(20.0,) * 3, boundary_layer=0.05),
        cmd_filter_wn_rad_s=60.0,
        position_error_limit_m=0.5,
    )


def default_config(name: str = "cngftsm", variant: str = "full") -> ControllerConfig:
    """The documented defaults of one controller in one variant."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller name: expected one of {list(CONTROLLERS)}, got {name!r}")
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    base = ControllerConfig(name=name, variant=variant)
    if variant == "underactuated":
        base = dataclasses.replace(base, **_underactuated_defaults(name))
    return base


def _deep_from_mapping(cls, data, base, *, file, prefix, lines):
    if not isinstance(data, Mapping):
        raise ConfigError(file, prefix, "expected a mapping", data, lines.get(prefix))
    nested = {}
    flat = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k, v in data.items():
        f = fields.get(k)
        if f is not None and dataclasses.is_dataclass(getattr(base, k)) and isinstance(v, Mapping):
            sub = getattr(base, k)
            nested[k] = _deep_from_mapping(type(sub), v, sub, file=file, prefix=f"{prefix}.{k}",
                                           lines=lines)
        else:
            flat[k] = v
    obj = from_mapping(cls, flat, file=file, prefix=prefix, lines=lines, base=base)
    return dataclasses.replace(obj, **nested) if nested else obj


def gains_from_mapping(name: str, mapping: Mapping | None, *, file: str | None = None,
                       prefix: str = "controller.gains", lines: LineMap | None = None,
                       variant: str = "underactuated") -> ControllerConfig:
    """Layer a (mission file's) gains mapping over :func:`default_config` (name, variant).

    Nested sections (``position``, ``rbf_position``, ...) override field by field; unknown
    keys, wrong types and out-of-range values raise ConfigError naming file, key and line.
    A ``position`` (``attitude``) section also sets the SM/SMPID gains of that loop to its
    linear equivalent (:func:`baselines_follow_surface`) before the mapping's own
    ``sm_*``/``smpid_*`` keys are laid over them.
    """
    lines = lines or {}
    try:
        base = default_config(name, variant)
    except ValueError as exc:
        raise ConfigError(file, prefix.rsplit(".", 1)[0] + ".name", str(exc), has_got=False) from None
    if not mapping:
        return base
    data = dict(mapping)
    for k in ("name", "variant"):
        if k in data:
            raise ConfigError(file, f"{prefix}.{k}", "set the controller's name/variant outside "
                              "its gains", has_got=False, line=lines.get(f"{prefix}.{k}"))
    # the surfaces first: a loop whose NGFTSM surface the mapping retunes hands its linear
    # gains to the baselines' sections of that loop (baselines_follow_surface), and the
    # baselines' own keys, if any, are then laid over those
    surf = {k: data.pop(k) for k in _SURFACE_OF if isinstance(data.get(k), Mapping)}
    if surf:
        base = _deep_from_mapping(ControllerConfig, surf, base, file=file, prefix=prefix,
                                  lines=lines)
        base = baselines_follow_surface(base, loops=tuple(surf))
    return _deep_from_mapping(ControllerConfig, data, base, file=file, prefix=prefix, lines=lines)


# the NGFTSM surface section of each loop -> that loop's SM and SMPID sections
_SURFACE_OF = {"position": ("sm_position", "smpid_position"),
               "attitude": ("sm_attitude", "smpid_attitude")}
# SMPID's integral slope in units of kp^2: every shipped SMPID set has ki = 0.04 kp^2
# (position 4 at kp 10, attitude 100 at kp 50), i.e. surface poles at -0.042 kp and
# -0.958 kp; keeping the ratio scales the whole SMPID loop with the bandwidth
SMPID_KI_PER_KP2 = 0.04


def baselines_follow_surface(cfg: ControllerConfig,
                             loops: tuple[str, ...] = ("position", "attitude")) -> ControllerConfig:
    """Give the SM and SMPID sections of ``loops`` the linear gains of that loop's NGFTSM
    surface, so that a mission's tuning of ``position`` reaches every law, not only NGFTSM.

    Linear parts: NGFTSM (k = 1, e -> 0: the |e|^(mu/nu) term vanishes) s = edot + alpha e,
    u = alpha edot + lam s; SM s = edot + c e, u = c edot + k s. So c = alpha, k = lam,
    eps = eta give the same Kp = alpha lam, Kd = alpha + lam (the same closed loop up to
    the fast-terminal term). SMPID: kp = alpha, k = lam, ki = SMPID_KI_PER_KP2 kp^2.
    The boundary layer goes with them. Without this, a mission tuned for PX4's attitude
    loop (alpha = lam = 3: Kp 9 s^-2) flew its baselines at the study's cascade gains
    (Kp 100 s^-2), which PX4's slower attitude loop cannot follow: a growing 1 Hz
    oscillation that trips the speed rule (docs/control.md, "Baselines follow the surface").
    """
    rep = {}
    for loop in loops:
        sf = getattr(cfg, loop)
        sm_name, pid_name = _SURFACE_OF[loop]
        rep[sm_name] = dataclasses.replace(getattr(cfg, sm_name), c=sf.alpha, k=sf.lam,
                                           eps=sf.eta, boundary_layer=sf.boundary_layer)
        rep[pid_name] = dataclasses.replace(
            getattr(cfg, pid_name), kp=sf.alpha, k=sf.lam, eps=sf.eta,
            ki=tuple(SMPID_KI_PER_KP2 * a * a for a in sf.alpha),
            boundary_layer=sf.boundary_layer)
    return dataclasses.replace(cfg, **rep)

