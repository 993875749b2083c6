"""The campaign file: missions x controllers (x gain sets) x randomized factors.

A campaign spec is YAML (see docs/campaigns.md)::

    name: robustness
    seed: 20261216            # campaign seed: run k's draw = f(seed, k) only
    runs: 250                 # number of draws (``--runs`` overrides)
    missions: [../missions/polygon_1m8.yaml]   # relative to the spec file
    controllers:              # each flies every draw (paired comparison)
      - cngftsm                               # the mission's gains (as fly --controller)
      - {name: sm, gains: {...}, label: sm_x} # explicit gains (over the library defaults)
    gains_grid:               # optional: controllers x gain sets (a tuning campaign)
      - {name: cngftsm, base: mission, grid: {position.alpha: [2, 3], position.lam: [2, 3]}}
    divergence: {max_error_m: 2.0}   # |e_i| beyond this: diverged
    factors:
      setpoint_delay_s: {dist: uniform, low: 0.005, high: 0.03}
      arm_servo_lag_s: {dist: lognormal, median: 0.17, sigma: 0.3, low: 0.05, high: 0.6}
      wind_gear: {dist: choice, values: [0, 1, 2]}
      body_mass_scale: 1.05   # a bare number: fixed

Each factor is a distribution (``fixed``, ``uniform``, ``normal``, ``lognormal``,
``choice``); a factor the file does not name stays at its documented default (``FACTORS``).
A factor the in-process loop cannot apply yet is declared here with its default, and a spec
that asks for anything else is refused with one line naming the factor (``applied=False``).

Seeding: factor f of run k is drawn from ``numpy.random.SeedSequence(seed, spawn_key=(k,
crc32(f)))``: a pure function of (campaign seed, k, factor name), independent of the jobs,
the order of execution and the other factors in the file.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uam_offboard.config import LineMap, load_yaml
from uam_offboard.errors import ConfigError
from uam_offboard.mission.schema import CONTROLLERS

__all__ = ["FACTORS", "Factor", "Distribution", "ControllerVariant", "CampaignSpec",
           "CampaignSpecError", "RunSpec", "load_spec", "spec_from_mapping", "DISTRIBUTIONS"]

DISTRIBUTIONS = ("fixed", "uniform", "normal", "lognormal", "choice")


class CampaignSpecError(ConfigError):
    """A campaign file is wrong: names the file, the key (and line) and what was expected."""


@dataclass(frozen=True)
class Factor:
    """One randomizable quantity of a run, with its documented default."""

    name: str
    default: Any                # None: "the mission's value"
    unit: str
    doc: str
    kind: type = float          # float, int, bool or str
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    applied: bool = True        # False: declared, but the loop cannot apply it yet
    needs: str = ""             # for applied=False: what must exist first
    check: Any = None           # str factors: callable(value) raising ValueError if bad


def _f(name, default, unit, doc, **kw) -> tuple[str, Factor]:
    return name, Factor(name, default, unit, doc, **kw)


def _check_schedule(text: str) -> None:
    """A ``wind_schedule`` factor value: 'none' or ``uam-offboard sim --wind-schedule``
    text (``T:GEAR[+turb],...``, times increasing)."""
    if text == "none":
        return
    from uam_offboard.sim.wind import WindSchedule
    steps = WindSchedule.parse(text).steps
    if any(b[0] <= a[0] for a, b in zip(steps, steps[1:], strict=False)):
        raise ValueError(f"wind schedule {text!r}: expected increasing times")
    if any(g not in (0, 1, 2) or at < 0 for at, g, _ in steps):
        raise ValueError(f"wind schedule {text!r}: expected times >= 0 and gears 0, 1, 2")

#: Every factor a campaign may randomize, with its default and where it acts.
FACTORS: dict[str, Factor] = dict([
    # ---- transport (OfflineOptions)
    _f("setpoint_delay_s", 0.01, "s", "tick -> setpoint in force on the vehicle (10 ms "
       "reproduces real `fly --sim` flights)", lo=0.0, hi=0.5),
    _f("telemetry_delay_s", 0.002, "s", "age of the telemetry sample a tick reads (must be "
       "below one control period)", lo=0.0, hi=0.1),
    _f("setpoint_jitter_s", 0.0, "s", "std of a random extra setpoint latency |N(0, s)| "
       "per setpoint (first in, first out)", lo=0.0, hi=0.5),
    _f("setpoint_loss_frac", 0.0, "-", "probability that a setpoint is lost", lo=0.0,
       hi=1.0),
    _f("telemetry_jitter_s", 0.0, "s", "std of a random extra age |N(0, s)| of each tick's "
       "telemetry sample (a period or more: overtaken, counts as lost)", lo=0.0, hi=0.5),
    _f("telemetry_loss_frac", 0.0, "-", "probability that a tick's telemetry sample is "
       "lost (the tick reads the previous one, older)", lo=0.0, hi=1.0),
    # ---- sensors
    _f("estimator_profile", None, "-", "sensor noise + delay profile of the simulated "
       "estimator (sim/estimator.py; default: the mission's sim.sensors)", kind=str,
       choices=("ideal", "indoor_mocap", "gps_outdoor")),
    # ---- model error: the truth (SimVehicle) differs from what the controller assumes
    _f("body_mass_scale", 1.0, "-", "true body mass / the model's", lo=0.5, hi=2.0),
    _f("link_mass_scale", 1.0, "-", "true link masses / the model's (both links)",
       lo=0.1, hi=5.0),
    _f("link_length_scale", 1.0, "-", "true link lengths / the model's (both links)",
       lo=0.5, hi=2.0),
    _f("inertia_scale", 1.0, "-", "true body inertia / the model's (all axes)",
       lo=0.3, hi=3.0),
    _f("hover_thrust_error_frac", 0.0, "-", "the app's hover-thrust estimate (MPC_THR_HOVER "
       "it believes) / the true hover thrust - 1", lo=-0.3, hi=0.3),
    _f("motor_time_constant_s", 0.03, "s", "true motor lag (the controller does not model "
       "it)", lo=0.0, hi=0.3),
    # ---- arm
    _f("arm_servo_lag_s", 2.0 / 12.0, "s", "effective lag of the joint servos, 2 zeta / wn "
       "of the critically damped servo (the sim's default wn 12 rad/s: 0.167 s)",
       lo=0.01, hi=2.0),
    _f("arm_servo_rate_max_rad_s", 3.0, "rad/s", "servo slew-rate limit", lo=0.05, hi=50.0),
    _f("arm_telemetry", True, "-", "the telemetry carries the measured joint angles (false: "
       "a vehicle without joint encoders; the flight's state uses the commanded joints)",
       kind=bool),
    # ---- wind
    _f("wind_gear", None, "-", "fan gear 0, 1, 2 (default: the mission's sim.wind_gear)",
       kind=int, choices=(0, 1, 2)),
    _f("wind_speed_m_s", None, "m/s", "mean wind speed (replaces the gear: flown as gear 2 "
       "at this speed; default: the gear's speed)", lo=0.0, hi=30.0),
    _f("wind_direction_deg", 90.0, "deg", "direction the wind blows towards (0 north, 90 "
       "east)", lo=-360.0, hi=360.0),
    _f("gust_sigma_scale", 1.0, "-", "continuous gust intensity / the sim's default "
       "(0.2, 0.1, 0.05 of the mean speed)", lo=0.0, hi=5.0),
    _f("turbulence", None, "-", "Dryden turbulence on (default: the mission's "
       "sim.turbulence)", kind=bool),
    _f("turbulence_w20_m_s", 7.7, "m/s", "Dryden intensity: wind speed at 20 ft "
       "(7.7 light, 15 moderate)", lo=0.0, hi=40.0),
    _f("disturbance", None, "-", "Eq. (39)-(40) disturbances 'paper' or 'none' (default: "
       "the mission's sim.disturbance)", kind=str, choices=("paper", "none")),
    _f("wind_schedule", None, "-", "the fan by time, 'T:GEAR[+turb],...' from the "
       "mission's sim.wind_schedule_from (as `sim --wind-schedule`), or 'none' (constant: "
       "the mission's wind_gear); with wind_speed_m_s its gear 2 blows at that speed "
       "(default: the mission's sim.wind_schedule)", kind=str, check=_check_schedule),
    # ---- initial conditions
    _f("initial_offset_m", 0.0, "m", "horizontal offset of the mission's start point (and "
       "path) from where PX4's takeoff ends and the controller engages: the app's approach "
       "must cover it", lo=0.0, hi=5.0),
    _f("initial_offset_direction_deg", 0.0, "deg", "direction of initial_offset_m (NED "
       "azimuth: 0 north, 90 east)", lo=-360.0, hi=360.0),
    # ---- PX4's attitude loop (the sim's AttitudeControlParams)
    _f("att_p_scale", 1.0, "-", "PX4 MC_ROLL_P/MC_PITCH_P/MC_YAW_P / default", lo=0.1,
       hi=5.0),
    _f("rate_p_scale", 1.0, "-", "PX4 rate-loop P / default", lo=0.1, hi=5.0),
    _f("rate_i_scale", 1.0, "-", "PX4 rate-loop I / default", lo=0.0, hi=5.0),
    _f("rate_d_scale", 1.0, "-", "PX4 rate-loop D / default", lo=0.0, hi=5.0),
    # ---- the app's loop
    _f("rate_hz", None, "Hz", "control loop rate (default: the mission's loop_rate_hz)",
       lo=10.0, hi=1000.0),
    _f("attitude_lead_s", None, "s", "attitude setpoint lead (default: the mission's "
       "controller.attitude_lead_s)", lo=0.0, hi=0.5),
])


def _crc(name: str) -> int:
    return zlib.crc32(name.encode())


# --------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Distribution:
    """A factor's distribution. ``normal``/``lognormal`` are clipped to [low, high]."""

    dist: str
    value: Any = None                  # fixed
    low: float | None = None           # uniform; clip for normal/lognormal
    high: float | None = None
    mean: float | None = None          # normal
    std: float | None = None
    median: float | None = None        # lognormal: exp(N(log median, sigma))
    sigma: float | None = None
    values: tuple | None = None        # choice
    weights: tuple | None = None

    def draw(self, rng: np.random.Generator, kind: type) -> Any:
        d = self.dist
        if d == "fixed":
            return self.value
        if d == "choice":
            p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
            return self.values[int(rng.choice(len(self.values), p=p))]
        if d == "uniform":
            x = float(rng.uniform(self.low, self.high))
        elif d == "normal":
            x = float(rng.normal(self.mean, self.std))
        else:  # lognormal
            x = float(self.median * math.exp(self.sigma * rng.standard_normal()))
        lo = -math.inf if self.low is None else self.low
        hi = math.inf if self.high is None else self.high
        x = min(max(x, lo), hi)
        return int(round(x)) if kind is int else x

    def support(self) -> tuple[float, float]:
        if self.dist == "uniform":
            return self.low, self.high
        if self.dist == "normal":
            return (-math.inf if self.low is None else self.low,
                    math.inf if self.high is None else self.high)
        if self.dist == "lognormal":
            return (0.0 if self.low is None else self.low,
                    math.inf if self.high is None else self.high)
        return math.nan, math.nan

    def describe(self) -> str:
        d = self.dist
        if d == "fixed":
            return f"fixed {self.value!r}"
        if d == "choice":
            w = "" if self.weights is None else f" weights {list(self.weights)}"
            return f"choice {list(self.values)}{w}"
        clip = ""
        if d in ("normal", "lognormal") and (self.low is not None or self.high is not None):
            clip = f", clipped to [{self.low}, {self.high}]"
        if d == "uniform":
            return f"uniform [{self.low:g}, {self.high:g}]"
        if d == "normal":
            return f"normal mean {self.mean:g} std {self.std:g}{clip}"
        return f"lognormal median {self.median:g} sigma {self.sigma:g}{clip}"


@dataclass(frozen=True)
class ControllerVariant:
    """One controller column: a control law and its gains (``None``: the mission's gains,
    whatever law the mission names, as ``fly --controller NAME`` does)."""

    label: str
    name: str
    gains: dict | None = None
    on_mission_gains: bool = False     # gains layered over the mission's (gains_grid base)

    def gains_for(self, mission_controller: str, mission_gains: dict) -> dict:
        own = dict(mission_gains)
        if self.gains is None:
            return own
        if not self.on_mission_gains:
            return self.gains
        return _deep_merge(own, self.gains)


def _deep_merge(a: dict, b: dict) -> dict:
    out = json.loads(json.dumps(a))
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(
            out.get(k), dict) else v
    return out


@dataclass(frozen=True)
class RunSpec:
    """One flight of a campaign: draw ``k`` of the factors, one mission, one controller.
    Plain data (pickled to workers, written to the JSON lines)."""

    k: int
    mission: str                       # path of the mission file
    controller: ControllerVariant
    factors: dict                      # every factor's value for this draw
    sim_seed: int
    divergence_max_error_m: float = 2.0
    robustness: bool = True            # also fly the undisturbed twin for the paper's metric

    @property
    def mission_name(self) -> str:
        return Path(self.mission).stem

    @property
    def key(self) -> str:
        return f"{self.k}|{self.mission_name}|{self.controller.label}"


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    file: str
    seed: int
    runs: int
    missions: tuple[str, ...]
    controllers: tuple[ControllerVariant, ...]
    factors: dict[str, Distribution]   # only the factors the file names
    divergence_max_error_m: float = 2.0
    robust_threshold_m: float = 0.001
    robustness: bool = True
    lines: LineMap = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ draws
    def draw(self, k: int) -> dict:
        """Every factor's value for run ``k``: a pure function of (seed, k)."""
        if k < 0:
            raise ValueError(f"run index: expected k >= 0, got {k}")
        out = {}
        for name, fac in FACTORS.items():
            dist = self.factors.get(name)
            if dist is None:
                out[name] = fac.default
                continue
            rng = np.random.default_rng(np.random.SeedSequence(self.seed,
                                                               spawn_key=(k, _crc(name))))
            out[name] = dist.draw(rng, fac.kind)
        return out

    def sim_seed(self, k: int) -> int:
        ss = np.random.SeedSequence(self.seed, spawn_key=(k, _crc("sim_seed")))
        return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)

    def runs_for(self, k: int) -> list[RunSpec]:
        f = self.draw(k)
        seed = self.sim_seed(k)
        return [RunSpec(k=k, mission=m, controller=c, factors=f, sim_seed=seed,
                        divergence_max_error_m=self.divergence_max_error_m,
                        robustness=self.robustness)
                for m in self.missions for c in self.controllers]

    def all_runs(self, n_runs: int | None = None) -> list[RunSpec]:
        n = self.runs if n_runs is None else n_runs
        return [r for k in range(n) for r in self.runs_for(k)]

    def randomized(self) -> list[str]:
        """Names of the factors that vary between runs."""
        return [n for n, d in self.factors.items() if d.dist != "fixed"]

    def fingerprint(self) -> str:
        """What must match for ``--resume`` to append to an existing results file."""
        doc = {"seed": self.seed, "missions": [Path(m).stem for m in self.missions],
               "controllers": [dataclasses.asdict(c) for c in self.controllers],
               "factors": {k: dataclasses.asdict(v) for k, v in sorted(self.factors.items())},
               "divergence_max_error_m": self.divergence_max_error_m,
               "robustness": self.robustness}
        return f"{zlib.crc32(json.dumps(doc, sort_keys=True, default=str).encode()):08x}"


# --------------------------------------------------------------------------- loading
_TOP = {"name", "description", "seed", "runs", "missions", "controllers", "gains_grid",
        "factors", "divergence", "robust_threshold_m", "robustness"}


class _Ctx:
    def __init__(self, file: str, lines: LineMap):
        self.file, self.lines = file, lines

    def fail(self, key: str, expected: str, got: Any = None, *, has_got: bool = True):
        raise CampaignSpecError(self.file, key, expected, got, line=self.lines.get(key),
                                has_got=has_got)

    def number(self, key: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            self.fail(key, "expected a finite number", v)
        if not lo <= v <= hi:
            self.fail(key, f"expected a number in [{lo:g}, {hi:g}]", v)
        return float(v)

    def integer(self, key: str, v: Any, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, "expected an integer", v)
        if not lo <= v <= hi:
            self.fail(key, f"expected an integer in [{lo}, {hi}]", v)
        return int(v)

    def mapping(self, key: str, v: Any) -> dict:
        if not isinstance(v, dict):
            self.fail(key, "expected a mapping", v)
        return v


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign file; every mistake raises CampaignSpecError naming the
    file, the key, the line where known, and what was expected."""
    p = Path(path)
    try:
        data, lines = load_yaml(p)
    except ConfigError as exc:
        raise CampaignSpecError(exc.file, exc.key, exc.expected, exc.got, line=exc.line,
                                has_got=False) from None
    return spec_from_mapping(data, file=str(p), base_dir=p.parent, lines=lines)


def spec_from_mapping(data: Any, *, file: str = "<campaign>", base_dir: Path | str = ".",
                      lines: LineMap | None = None) -> CampaignSpec:
    c = _Ctx(file, lines or {})
    base = Path(base_dir)
    if not isinstance(data, dict):
        c.fail("", "expected a mapping at the top level (name, seed, missions, controllers, "
               "factors)", data)
    for key in data:
        if key not in _TOP:
            c.fail(str(key), f"unknown key (expected one of {sorted(_TOP)})", has_got=False)
    name = data.get("name", Path(file).stem)
    if not isinstance(name, str) or not name:
        c.fail("name", "expected a non-empty string", name)
    seed = c.integer("seed", data.get("seed", 0), 0, 2**63 - 1)
    runs = c.integer("runs", data.get("runs", 100), 1, 10_000_000)
    # ---- missions
    ms = data.get("missions")
    if not isinstance(ms, list) or not ms:
        c.fail("missions", "expected a non-empty list of mission files", ms)
    missions = []
    for i, m in enumerate(ms):
        if not isinstance(m, str):
            c.fail(f"missions[{i}]", "expected a mission file path", m)
        mp = Path(m) if Path(m).is_absolute() else base / m
        if not mp.is_file():
            c.fail(f"missions[{i}]", f"expected an existing mission file (looked for {mp})", m)
        if Path(mp).stem in {Path(x).stem for x in missions}:
            c.fail(f"missions[{i}]", "expected mission files with distinct names", m)
        missions.append(str(mp.resolve()))
    # ---- controllers
    variants: list[ControllerVariant] = []
    cs = data.get("controllers", [] if "gains_grid" in data else None)
    if not isinstance(cs, list) or (not cs and "gains_grid" not in data):
        c.fail("controllers", f"expected a list of controllers ({', '.join(CONTROLLERS)})", cs)
    for i, item in enumerate(cs):
        key = f"controllers[{i}]"
        if isinstance(item, str):
            item = {"name": item}
        item = c.mapping(key, item)
        for k in item:
            if k not in ("name", "gains", "label"):
                c.fail(f"{key}.{k}", "unknown key (expected name, gains, label)",
                       has_got=False)
        nm = item.get("name")
        if nm not in CONTROLLERS:
            c.fail(f"{key}.name", f"expected one of {list(CONTROLLERS)}", nm)
        gains = item.get("gains")
        if gains is not None and gains != "mission":
            gains = c.mapping(f"{key}.gains", gains)
        variants.append(ControllerVariant(label=str(item.get("label", nm)), name=nm,
                                          gains=None if gains in (None, "mission") else gains))
    for i, g in enumerate(data.get("gains_grid") or []):
        variants += _gains_grid(c, f"gains_grid[{i}]", g)
    labels = [v.label for v in variants]
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        c.fail("controllers", f"expected unique labels (give 'label:'), duplicated: "
               f"{sorted(dup)}", has_got=False)
    for v in variants:
        if v.gains:
            from uam_offboard.control.config import gains_from_mapping
            try:
                gains_from_mapping(v.name, v.gains, file=file,
                                   prefix=f"controllers[{v.label}].gains")
            except ConfigError as exc:
                raise CampaignSpecError(exc.file, exc.key, exc.expected, exc.got,
                                        line=exc.line, has_got=exc.got is not None) from None
    # ---- factors
    fs = data.get("factors") or {}
    fs = c.mapping("factors", fs)
    factors: dict[str, Distribution] = {}
    for fname, raw in fs.items():
        key = f"factors.{fname}"
        fac = FACTORS.get(fname)
        if fac is None:
            c.fail(key, f"unknown factor (expected one of {sorted(FACTORS)})", has_got=False)
        dist = _distribution(c, key, fac, raw)
        if not fac.applied and not (dist.dist == "fixed" and dist.value == fac.default):
            c.fail(key, f"factor '{fname}' cannot be applied by the in-process loop yet "
                   f"(needs {fac.needs}); only its default {fac.default!r} is accepted",
                   has_got=False)
        factors[fname] = dist
    if "wind_schedule" in factors and "wind_gear" in factors:
        c.fail("factors.wind_schedule", "expected either wind_gear (a constant gear) or "
               "wind_schedule, not both", has_got=False)
    if "wind_speed_m_s" in factors and "wind_gear" in factors:
        c.fail("factors.wind_speed_m_s", "expected either wind_gear or wind_speed_m_s, not "
               "both (a wind speed is flown as gear 2 at that speed)", has_got=False)
    dv = c.mapping("divergence", data.get("divergence") or {})
    for k in dv:
        if k != "max_error_m":
            c.fail(f"divergence.{k}", "unknown key (expected max_error_m)", has_got=False)
    div = c.number("divergence.max_error_m", dv.get("max_error_m", 2.0), 0.001, 1000.0)
    rob_thr = c.number("robust_threshold_m", data.get("robust_threshold_m", 0.001), 0.0, 10.0)
    rob = data.get("robustness", True)
    if not isinstance(rob, bool):
        c.fail("robustness", "expected true or false", rob)
    return CampaignSpec(name=name, file=file, seed=seed, runs=runs, missions=tuple(missions),
                        controllers=tuple(variants), factors=factors,
                        divergence_max_error_m=div, robust_threshold_m=rob_thr,
                        robustness=rob, lines=c.lines)


def _distribution(c: _Ctx, key: str, fac: Factor, raw: Any) -> Distribution:
    if not isinstance(raw, dict):
        raw = {"dist": "fixed", "value": raw}
    dist = raw.get("dist")
    if dist not in DISTRIBUTIONS:
        c.fail(f"{key}.dist", f"expected one of {list(DISTRIBUTIONS)}", dist)
    allowed = {"fixed": {"value"}, "uniform": {"low", "high"},
               "normal": {"mean", "std", "low", "high"},
               "lognormal": {"median", "sigma", "low", "high"},
               "choice": {"values", "weights"}}[dist]
    for k in raw:
        if k != "dist" and k not in allowed:
            c.fail(f"{key}.{k}", f"unknown key for dist {dist} (expected {sorted(allowed)})",
                   has_got=False)
    numeric = fac.kind in (float, int)
    if dist in ("uniform", "normal", "lognormal") and not numeric:
        c.fail(f"{key}.dist", f"expected fixed or choice for a {fac.kind.__name__} factor",
               dist)

    def val(k, v):
        return _check_value(c, k, fac, v)

    def num(k, lo=-math.inf, hi=math.inf):
        if k not in raw:
            c.fail(f"{key}.{k}", f"missing (dist {dist} needs {sorted(allowed)})",
                   has_got=False)
        return c.number(f"{key}.{k}", raw[k], lo, hi)

    def opt(k):
        return None if raw.get(k) is None else c.number(f"{key}.{k}", raw[k])

    if dist == "fixed":
        if "value" not in raw:
            c.fail(f"{key}.value", "missing", has_got=False)
        return Distribution("fixed", value=val(f"{key}.value", raw["value"]))
    if dist == "choice":
        vs = raw.get("values")
        if not isinstance(vs, list) or not vs:
            c.fail(f"{key}.values", "expected a non-empty list", vs)
        vs = tuple(val(f"{key}.values[{i}]", v) for i, v in enumerate(vs))
        ws = raw.get("weights")
        if ws is not None:
            if not isinstance(ws, list) or len(ws) != len(vs):
                c.fail(f"{key}.weights", f"expected a list of {len(vs)} weights", ws)
            ws = tuple(c.number(f"{key}.weights[{i}]", w, 0.0) for i, w in enumerate(ws))
            if sum(ws) <= 0:
                c.fail(f"{key}.weights", "expected weights with a positive sum", list(ws))
        return Distribution("choice", values=vs, weights=ws)
    if dist == "uniform":
        d = Distribution("uniform", low=num("low"), high=num("high"))
        if d.low > d.high:
            c.fail(f"{key}.high", f"expected high >= low ({d.low:g})", d.high)
    elif dist == "normal":
        d = Distribution("normal", mean=num("mean"), std=num("std", 0.0), low=opt("low"),
                         high=opt("high"))
    else:
        d = Distribution("lognormal", median=num("median", 0.0), sigma=num("sigma", 0.0),
                         low=opt("low"), high=opt("high"))
        if d.median <= 0:
            c.fail(f"{key}.median", "expected a number > 0", d.median)
    lo, hi = d.support()
    flo = -math.inf if fac.lo is None else fac.lo
    fhi = math.inf if fac.hi is None else fac.hi
    if lo < flo or hi > fhi:
        c.fail(key, f"expected values within the factor's range [{flo:g}, {fhi:g}] {fac.unit}"
               f" (dist {dist} reaches [{lo:g}, {hi:g}]; give low/high to clip)",
               has_got=False)
    return d


def _check_value(c: _Ctx, key: str, fac: Factor, v: Any) -> Any:
    if v is None and fac.default is None:
        return None
    if fac.kind is bool:
        if not isinstance(v, bool):
            c.fail(key, "expected true or false", v)
        return v
    if fac.kind is str:
        if not isinstance(v, str):
            c.fail(key, "expected a string", v)
        if fac.choices and v not in fac.choices:
            c.fail(key, f"expected one of {list(fac.choices)}", v)
        if fac.check is not None:
            try:
                fac.check(v)
            except ValueError as exc:
                c.fail(key, f"expected a valid value ({exc})", v)
        return v
    if fac.kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            c.fail(key, "expected an integer", v)
    lo = -math.inf if fac.lo is None else fac.lo
    hi = math.inf if fac.hi is None else fac.hi
    x = c.number(key, v, lo, hi)
    if fac.choices and v not in fac.choices:
        c.fail(key, f"expected one of {list(fac.choices)}", v)
    return int(v) if fac.kind is int else x


def _gains_grid(c: _Ctx, key: str, g: Any) -> list[ControllerVariant]:
    """``{name, base, grid: {dotted.gain: [values]}, label}`` -> one variant per point of
    the Cartesian product (label ``name[alpha=3,lam=2]`` unless a label prefix is given)."""
    g = c.mapping(key, g)
    for k in g:
        if k not in ("name", "base", "grid", "label"):
            c.fail(f"{key}.{k}", "unknown key (expected name, base, grid, label)",
                   has_got=False)
    nm = g.get("name")
    if nm not in CONTROLLERS:
        c.fail(f"{key}.name", f"expected one of {list(CONTROLLERS)}", nm)
    base = g.get("base", "mission")
    if base != "mission":
        base = c.mapping(f"{key}.base", base)
    grid = c.mapping(f"{key}.grid", g.get("grid"))
    if not grid:
        c.fail(f"{key}.grid", "expected at least one gain with a list of values",
               has_got=False)
    axes = []
    for gk, vs in grid.items():
        if not isinstance(vs, list) or not vs:
            c.fail(f"{key}.grid.{gk}", "expected a non-empty list of values", vs)
        axes.append((str(gk), vs))
    out = []
    prefix = g.get("label", nm)
    for combo in itertools.product(*[vs for _, vs in axes]):
        gains: dict = {} if base == "mission" else json.loads(json.dumps(base))
        parts = []
        for (gk, _), v in zip(axes, combo, strict=True):
            d = gains
            path = gk.split(".")
            for p in path[:-1]:
                d = d.setdefault(p, {})
                if not isinstance(d, dict):
                    c.fail(f"{key}.grid.{gk}", "expected a path of gain sections", gk)
            d[path[-1]] = v
            parts.append(f"{path[-1]}={_short(v)}")
        label = f"{prefix}[{','.join(parts)}]"
        out.append(ControllerVariant(label=label, name=nm, gains=gains,
                                     on_mission_gains=base == "mission"))
    return out


def _short(v: Any) -> str:
    if isinstance(v, list) and len(set(map(str, v))) == 1:
        return _short(v[0])
    return json.dumps(v, separators=(",", ":")) if not isinstance(v, str | int | float) \
        else f"{v:g}" if isinstance(v, float) else str(v)
