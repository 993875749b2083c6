"""Wind of the simulator: fan wind with gusts in three gears (like the paper's flight test),
optional Dryden turbulence (MIL-F-8785C, low-altitude form) and the aerodynamic drag that
turns wind into a force on the vehicle. (The paper's Eq. (39)-(40) profile lives in
uam_offboard/model/disturbances.py and is shared with the paper-reproduction study.)

All randomness comes from one seeded numpy Generator (:class:`NoiseStream`), drawn in fixed
blocks, so the same seed gives bit-identical wind whatever the ``step(n)`` chunking.

Wind model (``WindParams``, numbers chosen for an indoor fan like the paper's test):
- gear 0/1/2 mean speeds 0, 2, 4 m/s (a household/industrial floor fan at 1-2 m: 1.5-5 m/s),
  blowing *towards* ``wind_to_azimuth_deg`` (0 = north, 90 = east; NED azimuth); a gear
  change spins the fan up or down with a first-order lag (``fan_spinup_s``).
- continuous gusts: first-order Gauss-Markov per axis (along, across, vertical), standard
  deviation a fraction of the mean speed (fan-jet turbulence intensity 20 / 10 / 5 %),
  correlation time 1 s;
- discrete gusts: "1 - cos" gusts arriving as a Poisson process (0.1 /s), peak 25-50 % of the
  mean speed, lasting 1-3 s.
- Dryden turbulence (off by default): MIL-F-8785C low altitude, sigma_w = 0.1 W20,
  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4, L_w = h,
  L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (h in ft, clamped to >= 10 ft); airspeed for the
  frozen-field time constants T = L / V is the vehicle's airspeed, floored at 1 m/s.
  Default W20 = 7.7 m/s (15 kt, "light" turbulence).
Drag on the vehicle (applied at the body COM, generalised force on p only):
  rotor (induced) drag  F = -k_rd T v_rel,perp  (k_rd = 0.012 s/m: 0.33 N per m/s at hover
  of the 2.8 kg Table-1 vehicle), plus parasitic drag  F_i = -1/2 rho CdA_i |v_rel| v_rel,i
  (CdA 0.06 m^2 sideways, 0.12 m^2 vertically). At gear 2 (4 m/s) this is about 1.9 N, the
  force of a 4 degree tilt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard.config import param

__all__ = ["WindParams", "WindSchedule", "WIND_SCHEDULE_ORIGINS", "NoiseStream", "drag_force_nb", "wind_update_nb", "NOISE_COLS",
           "WIND_STATE_LEN"]

NOISE_COLS = 9  # per wind update: 6 standard normals, 3 uniforms
WIND_STATE_LEN = 17
FT = 0.3048  # [m/ft]


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class WindParams:
    """Fan wind, gusts, turbulence and drag of the simulated vehicle."""

    gear_speeds_m_s: tuple[float, float, float] = param(
        (0.0, 2.0, 4.0), unit="m/s", doc="mean wind speed of fan gears 0, 1, 2", lo=0.0,
        hi=30.0, length=3)
    wind_to_azimuth_deg: float = param(90.0, unit="deg", doc="direction the wind blows "
                                       "towards (0 north, 90 east)", lo=-360.0, hi=360.0)
    fan_spinup_s: float = param(2.0, unit="s", doc="time constant of a gear change",
                                lo=0.0, hi=60.0)
    gust_sigma_frac: tuple[float, float, float] = param(
        (0.2, 0.1, 0.05), unit="-", doc="continuous gust std / mean speed (along, across, "
        "vertical)", lo=0.0, hi=2.0, length=3)
    gust_time_constant_s: float = param(1.0, unit="s", doc="gust correlation time",
                                        lo=0.01, hi=100.0)
    discrete_gust_rate_hz: float = param(0.1, unit="1/s", doc="mean rate of 1-cos gusts",
                                         lo=0.0, hi=10.0)
    discrete_gust_peak_frac: float = param(0.5, unit="-", doc="largest 1-cos gust peak / mean "
                                           "speed (peaks uniform in [0.5, 1] of it)",
                                           lo=0.0, hi=5.0)
    discrete_gust_duration_s: tuple[float, float] = param(
        (1.0, 3.0), unit="s", doc="range of 1-cos gust durations", lo=0.05, hi=60.0, length=2)
    turbulence_w20_m_s: float = param(7.7, unit="m/s", doc="Dryden: wind speed at 20 ft "
                                      "(7.7 m/s = 15 kt, light)", lo=0.0, hi=40.0)
    turbulence_min_airspeed_m_s: float = param(1.0, unit="m/s", doc="Dryden: airspeed floor "
                                               "for T = L / V", lo=0.1, hi=20.0)
    air_density_kg_m3: float = param(1.225, unit="kg/m^3", doc="air density", lo=0.1, hi=2.0)
    cd_area_xy_m2: float = param(0.06, unit="m^2", doc="drag coefficient x area, sideways",
                                 lo=0.0, hi=5.0)
    cd_area_z_m2: float = param(0.12, unit="m^2", doc="drag coefficient x area, vertical",
                                lo=0.0, hi=5.0)
    rotor_drag_s_m: float = param(0.012, unit="s/m", doc="rotor drag: force per thrust per "
                                  "m/s of airspeed across the rotor disc", lo=0.0, hi=1.0)
    update_dt_s: float = param(0.01, unit="s", doc="wind update period (1 physics-step "
                               "multiple)", lo=1e-4, hi=0.1)

    def vector(self, gear: int, turbulence: bool) -> np.ndarray:
        """Kernel layout (see wind_update_nb / drag_force_nb)."""
        az = math.radians(self.wind_to_azimuth_deg)
        # direction in the z-up world (NWU): north = cos az, west = -east = -sin az
        d = (math.cos(az), -math.sin(az))
        return np.array([self.gear_speeds_m_s[gear], d[0], d[1], *self.gust_sigma_frac,
                         self.gust_time_constant_s, self.discrete_gust_rate_hz,
                         self.discrete_gust_peak_frac, *self.discrete_gust_duration_s,
                         self.fan_spinup_s, self.air_density_kg_m3, self.cd_area_xy_m2,
                         self.cd_area_z_m2, self.rotor_drag_s_m, 1.0 if turbulence else 0.0,
                         self.turbulence_w20_m_s, self.turbulence_min_airspeed_m_s],
                        dtype=np.float64)


# --------------------------------------------------------------------------- schedule
WIND_SCHEDULE_ORIGINS = ("takeoff", "start")


@dataclass(frozen=True)
class WindSchedule:
    """The fan by time: ``steps`` = ((at_s, gear, turbulence), ...), times strictly
    increasing from the origin; before the first step the air is calm (gear 0, no
    turbulence). ``origin`` "takeoff": times count from the vehicle's first lift-off (physical
    loss of ground contact; a vehicle started in the air lifts off at t = 0); "start": from
    sim time 0. A gear change spins the fan with ``WindParams.fan_spinup_s``.

    Text form (``uam-offboard sim --wind-schedule``): ``"0:0,20:1,30:2"``, a ``+turb`` suffix
    switches Dryden turbulence on for that step (``"30:2+turb"``).
    """

    steps: tuple[tuple[float, int, bool], ...]
    origin: str = "takeoff"

    def __post_init__(self):
        if self.origin not in WIND_SCHEDULE_ORIGINS:
            raise ValueError(f"wind schedule origin: expected one of "
                             f"{list(WIND_SCHEDULE_ORIGINS)}, got {self.origin!r}")
        if not self.steps:
            raise ValueError("wind schedule: expected at least one step")
        prev = -math.inf
        for at, gear, turb in self.steps:
            if not (math.isfinite(at) and at >= 0.0):
                raise ValueError(f"wind schedule: expected times >= 0 s, got {at!r}")
            if at <= prev:
                raise ValueError(f"wind schedule: expected increasing times, got {at:g} s "
                                 f"after {prev:g} s")
            if gear not in (0, 1, 2):
                raise ValueError(f"wind schedule: expected gear 0, 1 or 2, got {gear!r}")
            if not isinstance(turb, bool):
                raise ValueError(f"wind schedule: expected turbulence true/false, got {turb!r}")
            prev = at

    @classmethod
    def constant(cls, gear: int, turbulence: bool = False) -> WindSchedule:
        return cls(((0.0, int(gear), bool(turbulence)),), origin="start")

    @classmethod
    def parse(cls, text: str, origin: str = "takeoff") -> WindSchedule:
        """``"0:0,20:1,30:2+turb"`` -> WindSchedule (ValueError naming the bad item)."""
        steps = []
        for item in str(text).split(","):
            item = item.strip()
            body, plus, flag = item.partition("+")
            if plus and flag != "turb":
                raise ValueError(f"wind schedule: {item!r}: expected T:GEAR or T:GEAR+turb")
            at, colon, gear = body.partition(":")
            try:
                if not colon:
                    raise ValueError
                steps.append((float(at), int(gear), bool(plus)))
            except ValueError:
                raise ValueError(f"wind schedule: {item!r}: expected T:GEAR or "
                                 "T:GEAR+turb (T in s, GEAR 0, 1 or 2)") from None
        return cls(tuple(steps), origin=origin)

    def text(self) -> str:
        """The text form (inverse of :meth:`parse`)."""
        return ",".join(f"{at:g}:{gear}{'+turb' if turb else ''}"
                        for at, gear, turb in self.steps)

    def at(self, t_s: float) -> tuple[int, bool]:
        """(gear, turbulence) at ``t_s`` from the origin (calm before the first step)."""
        gear, turb = 0, False
        for at, g, tb in self.steps:
            if t_s + 1e-12 >= at:
                gear, turb = g, tb
            else:
                break
        return gear, turb

    def next_change_s(self, t_s: float) -> float:
        """Time of the first step strictly after ``t_s`` (inf if none)."""
        for at, _, _ in self.steps:
            if at > t_s + 1e-12:
                return at
        return math.inf

    @property
    def final_gear(self) -> int:
        return self.steps[-1][1]


# --------------------------------------------------------------------------- noise
class NoiseStream:
    """Seeded noise for the wind, drawn in fixed blocks (rows of NOISE_COLS) so that the
    sequence of rows is the same whatever the consumers' chunking."""

    BLOCK = 2048

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(int(seed))
        self.buf = np.empty((0, NOISE_COLS))
        self.i = 0

    def ensure(self, rows: int) -> None:
        """Make at least ``rows`` unread rows available (buf[i:])."""
        while self.buf.shape[0] - self.i < rows:
            block = np.hstack([self.rng.standard_normal((self.BLOCK, 6)),
                               self.rng.random((self.BLOCK, 3))])
            self.buf = np.ascontiguousarray(np.vstack([self.buf[self.i:], block]))
            self.i = 0


# --------------------------------------------------------------------------- kernels
@njit(cache=True, nogil=True)
def _first_order_shaped(y1, y2, T, K, dt, n):
    """Dryden v/w filter (1 + sqrt3 T s) / (1 + T s)^2 as two cascaded lags driven by white
    noise of intensity K^2 (discrete sample variance K^2 / dt). Returns (y1, y2, output)."""
    a = math.exp(-dt / T)
    w = n * K / math.sqrt(dt)
    y1 = a * y1 + (1.0 - a) * w
    y2 = a * y2 + (1.0 - a) * y1
    return y1, y2, math.sqrt(3.0) * y1 + (1.0 - math.sqrt(3.0)) * y2


@njit(cache=True, nogil=True)
def wind_update_nb(t, dt, wc, ws, nz, alt_m, airspeed_m_s):
    """Advance the wind by dt (s) with one noise row nz; ws[14:17] = wind velocity (m/s,
    z-up world). ws: mean, gust(3), dryden u, v1, v2, w1, w2, 1-cos active, t0, peak,
    duration, wind(3)."""
    target = wc[0]
    spin = wc[11]
    if spin > 0.0:
        ws[0] += (1.0 - math.exp(-dt / spin)) * (target - ws[0])
    else:
        ws[0] = target
    mean = ws[0]
    a = math.exp(-dt / wc[6])
    b = math.sqrt(1.0 - a * a)
    for i in range(3):
        ws[1 + i] = a * ws[1 + i] + wc[3 + i] * mean * b * nz[i]
    # discrete 1-cos gusts (Poisson arrivals)
    if ws[9] == 0.0:
        if mean > 0.0 and nz[6] < wc[7] * dt:
            ws[9] = 1.0
            ws[10] = t
            ws[11] = wc[8] * mean * (0.5 + 0.5 * nz[7])
            ws[12] = wc[9] + (wc[10] - wc[9]) * nz[8]
    dg = 0.0
    if ws[9] != 0.0:
        tau = t - ws[10]
        if tau >= ws[12]:
            ws[9] = 0.0
        else:
            dg = ws[11] * 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / ws[12]))
    du = 0.0
    dv = 0.0
    dw = 0.0
    if wc[16] != 0.0:
        h = max(alt_m / FT, 10.0)  # [ft]
        V = max(airspeed_m_s, wc[18])
        k = 0.177 + 0.000823 * h
        sig_w = 0.1 * wc[17]
        sig_u = sig_w / k ** 0.4
        Lu = h / k ** 1.2 * FT
        Lw = h * FT
        Tu, Tw = Lu / V, Lw / V
        au = math.exp(-dt / Tu)
        ws[4] = au * ws[4] + sig_u * math.sqrt(1.0 - au * au) * nz[3]
        du = ws[4]
        ws[5], ws[6], dv = _first_order_shaped(ws[5], ws[6], Tu, sig_u * math.sqrt(Tu), dt,
                                               nz[4])
        ws[7], ws[8], dw = _first_order_shaped(ws[7], ws[8], Tw, sig_w * math.sqrt(Tw), dt,
                                               nz[5])
    along = mean + ws[1] + dg + du
    across = ws[2] + dv
    vert = ws[3] + dw
    dx, dy = wc[1], wc[2]
    # across = the horizontal direction 90 deg left of the wind (e3 x d)
    ws[14] = dx * along - dy * across
    ws[15] = dy * along + dx * across
    ws[16] = vert


@njit(cache=True, nogil=True)
def drag_force_nb(vel, wind, bz, thrust_n, wc, out):
    """Aerodynamic force (N, z-up world) on the vehicle moving at vel in wind: rotor drag
    across the disc plus parasitic drag. bz = body z axis in the world."""
    vr0, vr1, vr2 = vel[0] - wind[0], vel[1] - wind[1], vel[2] - wind[2]
    vpar = vr0 * bz[0] + vr1 * bz[1] + vr2 * bz[2]
    k = wc[15] * max(thrust_n, 0.0)
    sp = math.sqrt(vr0 * vr0 + vr1 * vr1 + vr2 * vr2)
    q = 0.5 * wc[12] * sp
    out[0] = -k * (vr0 - vpar * bz[0]) - q * wc[13] * vr0
    out[1] = -k * (vr1 - vpar * bz[1]) - q * wc[13] * vr1
    out[2] = -k * (vr2 - vpar * bz[2]) - q * wc[14] * vr2
