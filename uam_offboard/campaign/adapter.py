"""The one place a campaign flies: :func:`fly_run` turns a :class:`RunSpec` into a flight of
today's in-process loop (:func:`uam_offboard.app.offline.fly_offline`) and its result record.

Switching the campaign to the flight core's offline driver (the flight-core issue) means
changing this module only: everything else sees ``fly_run(run) -> dict``.

How each factor reaches the loop (the loop and the vehicle are not this branch's files, so
only their public constructors are used):

- transport, loop rate, attitude lead: :class:`OfflineOptions` fields;
- disturbance, turbulence, the estimator profile (``sim.sensors``) and the wind schedule
  (``sim.wind_schedule``): ``dataclasses.replace`` of the mission's ``sim`` section;
- the initial offset: ``dataclasses.replace`` of the mission's start point (the path is
  relative to it), so the app's approach starts that far from where it engages;
- setpoint/telemetry jitter and loss: :class:`OfflineOptions` fields (its link model);
- the controller and its gains: ``dataclasses.replace`` of the mission's controller
  (``gains_from_mapping`` builds and validates the config, as the mission loader does);
- model error (the truth differs from what the controller and the thrust model assume),
  motor lag, arm servo, wind direction/speed/gusts/Dryden intensity, PX4's attitude gains:
  :class:`SimVehicle` constructor arguments, passed as the loop's
  ``OfflineOptions.vehicle_factory`` (:func:`truth_factory`): the loop keeps building the
  vehicle from the controller's ``params``/``propulsion`` and its own options (the mission's
  wind, sensors, schedule), and the factory swaps in the truth's.

Factors declared in :data:`~uam_offboard.campaign.spec.FACTORS` with ``applied=False`` never
get here: the spec loader refuses a file that asks for them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from functools import lru_cache

import numpy as np

from uam_offboard.campaign.spec import FACTORS, RunSpec
from uam_offboard.model.params import UamParams
from uam_offboard.sim.attitude_control import AttitudeControlParams
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import ArmServoParams, SimVehicle
from uam_offboard.sim.wind import WindParams

__all__ = ["fly_run", "fly_batch", "vehicle_kwargs", "truth_factory", "controller_view",
           "twin_factors", "sim_settings", "start_offset_m", "app_hover_thrust_norm",
           "LINK_MODEL_FACTORS", "LOOP_DESCRIPTION"]

#: the factors of the in-process link model: over MAVLink the transport is the real one
#: (loopback UDP, MAVSDK, the event loop), which no file can set (docs/campaigns.md)
LINK_MODEL_FACTORS = ("setpoint_delay_s", "telemetry_delay_s", "setpoint_jitter_s",
                      "setpoint_loss_frac", "telemetry_jitter_s", "telemetry_loss_frac")

#: What the loop models today (labels the campaign tables).
LOOP_DESCRIPTION = ("app/offline.fly_offline (the flight core in process: the app's "
                    "sequencer, setpoint path and safety rules; exact ticks, fixed transport "
                    "delays; the sim's Commander and its estimate as telemetry) on "
                    "sim/vehicle.py")

_SERVO_ZETA = ArmServoParams().zeta


@lru_cache(maxsize=64)
def _mission(path: str):
    from uam_offboard.mission import load_mission
    return load_mission(path)


@lru_cache(maxsize=256)
def _mission_for(path: str, law: str, gains_json: str, disturbance: str | None,
                 turbulence: bool | None, sensors: str | None = None,
                 wind_schedule: str | None = None, offset_m: float = 0.0,
                 offset_dir_deg: float = 0.0):
    import json

    from uam_offboard.control.config import gains_from_mapping
    from uam_offboard.mission.mission import ControllerChoice
    m = _mission(path)
    gains = json.loads(gains_json)
    cc = m.controller
    ctl = ControllerChoice(name=law, gains=gains, config=gains_from_mapping(
        law, gains, file=path, prefix="controller.gains"), handover=cc.handover,
        attitude_lead_s=cc.attitude_lead_s)
    sim = m.sim
    if disturbance is not None:
        sim = dataclasses.replace(sim, disturbance=disturbance)
    if turbulence is not None:
        sim = dataclasses.replace(sim, turbulence=bool(turbulence))
    if sensors is not None:
        sim = dataclasses.replace(sim, sensors=sensors)
    if wind_schedule is not None:
        sim = _with_schedule(sim, wind_schedule)
    start = m.start_pos_m
    if offset_m:
        start = start + np.array([*start_offset_m(offset_m, offset_dir_deg), 0.0])
    return dataclasses.replace(m, controller=ctl, sim=sim, start_pos_m=start, _plan=None)


def start_offset_m(offset_m: float, direction_deg: float) -> tuple[float, float]:
    """The initial offset as the mission's ``takeoff.start_offset_m`` (x north, y west, z-up)
    from its size and NED azimuth."""
    az = math.radians(direction_deg)
    return (offset_m * math.cos(az), -offset_m * math.sin(az))


def app_hover_thrust_norm(f: dict) -> float:
    """The hover thrust the app believes (the truth's is the nominal one)."""
    return controller_view()[1].hover_thrust_norm * (1.0 + float(f["hover_thrust_error_frac"]))


def sim_settings(f: dict) -> dict:
    """The simulator settings file (``sim --config``, ``fly --sim --sim-config``;
    ``sim/server.py`` SimSettings) that makes the simulator fly the truth of the draw ``f``
    as :func:`_fly` does in process: each section holds the keys of :func:`vehicle_kwargs`
    that differ from the sim's own defaults (the paper's vehicle, the default wind, gains
    and servo), which SimSettings lays over those defaults key by key - for the wind over
    the mission's direction, exactly as :func:`_merge_option` does in process;
    ``mpc_thr_hover`` is the app's belief (the in-process Commander is given it too);
    ``arm_telemetry`` false: no joint values are sent; ``disturbance_from: arming``: the
    Eq. (39)-(40) profile's time origin where the in-process flight has it."""
    kw = vehicle_kwargs(f)
    nom, prop = controller_view()
    defaults = {"params": nom, "propulsion": prop, "wind": WindParams(),
                "attitude_gains": AttitudeControlParams(), "arm_servo": ArmServoParams()}
    out: dict = {}
    for key, section in (("params", "model"), ("propulsion", "propulsion"), ("wind", "wind"),
                         ("attitude_gains", "attitude_gains"), ("arm_servo", "arm_servo")):
        mine, base = kw[key], defaults[key]
        moved = {fl.name: _plain(getattr(mine, fl.name)) for fl in dataclasses.fields(mine)
                 if getattr(mine, fl.name) != getattr(base, fl.name)}
        if moved:
            out[section] = moved
    hover = app_hover_thrust_norm(f)
    if hover != prop.hover_thrust_norm:
        out["mpc_thr_hover"] = hover
    if not f["arm_telemetry"]:
        out["arm_telemetry"] = False
    # the in-process flight arms at its time 0, where the Eq. (39)-(40) profile starts;
    # the sim process runs for seconds before the app arms
    out["disturbance_from"] = "arming"
    return out


def _plain(v):
    """YAML-safe: tuples -> lists, numpy scalars -> float (repr round-trips exactly)."""
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, bool | int | str) or v is None:
        return v
    return float(v)


def _with_schedule(sim, text: str):
    """The mission's ``sim`` with the wind schedule ``text`` ('none': constant wind at the
    mission's rated gear), through the mission schema's own types and checks."""
    from uam_offboard.mission.schema import WindStepSpec
    from uam_offboard.sim.wind import WindSchedule
    if text == "none":
        return dataclasses.replace(sim, wind_schedule=None)
    steps = tuple(WindStepSpec(at_s=at, gear=g, turbulence=bool(turb))
                  for at, g, turb in WindSchedule.parse(text).steps)
    return dataclasses.replace(sim, wind_schedule=steps, wind_gear=steps[-1].gear)


def _scale3(v, s):
    return tuple(float(x) * s for x in v)


def controller_view() -> tuple[UamParams, PropulsionParams]:
    """What the controller and the app's thrust model assume: the paper's vehicle."""
    return UamParams.paper(), PropulsionParams()


def vehicle_kwargs(f: dict) -> dict:
    """The truth: SimVehicle constructor arguments for the factor values ``f``."""
    nom, prop = controller_view()
    ls, ms = f["link_length_scale"], f["link_mass_scale"]
    truth = nom.replace(
        body_mass_kg=nom.body_mass_kg * f["body_mass_scale"],
        body_inertia_kg_m2=_scale3(nom.body_inertia_kg_m2, f["inertia_scale"]),
        link1_mass_kg=nom.link1_mass_kg * ms, link2_mass_kg=nom.link2_mass_kg * ms,
        link1_length_m=nom.link1_length_m * ls, link2_length_m=nom.link2_length_m * ls,
        # a link's inertia goes with m l^2
        link1_inertia_kg_m2=_scale3(nom.link1_inertia_kg_m2, ms * ls * ls),
        link2_inertia_kg_m2=_scale3(nom.link2_inertia_kg_m2, ms * ls * ls))
    wp = WindParams()
    gust = _scale3(wp.gust_sigma_frac, f["gust_sigma_scale"])
    speeds = wp.gear_speeds_m_s
    if f["wind_speed_m_s"] is not None:
        speeds = (0.0, speeds[1], float(f["wind_speed_m_s"]))
    wind = dataclasses.replace(wp, gear_speeds_m_s=speeds, gust_sigma_frac=gust,
                               wind_to_azimuth_deg=float(f["wind_direction_deg"]),
                               turbulence_w20_m_s=float(f["turbulence_w20_m_s"]))
    ag = AttitudeControlParams()
    att = dataclasses.replace(ag, att_p=_scale3(ag.att_p, f["att_p_scale"]),
                              rate_p=_scale3(ag.rate_p, f["rate_p_scale"]),
                              rate_i=_scale3(ag.rate_i, f["rate_i_scale"]),
                              rate_d=_scale3(ag.rate_d, f["rate_d_scale"]))
    servo = dataclasses.replace(ArmServoParams(),
                                wn_rad_s=2.0 * _SERVO_ZETA / float(f["arm_servo_lag_s"]),
                                rate_max_rad_s=float(f["arm_servo_rate_max_rad_s"]))
    propulsion = dataclasses.replace(prop, motor_time_constant_s=float(
        f["motor_time_constant_s"]))
    return {"params": truth, "propulsion": propulsion, "wind": wind, "attitude_gains": att,
            "arm_servo": servo}


def truth_factory(kw: dict, expect_params: UamParams):
    """The ``OfflineOptions.vehicle_factory`` that builds the truth from ``kw`` (see the
    module doc): options the loop sets itself are merged field by field (:func:`_merge_option`)."""

    def factory(params, propulsion, **given):
        if params is not expect_params:      # fly_offline changed: fail loudly, never guess
            raise RuntimeError("campaign adapter: fly_offline built its vehicle from other "
                               "params than the adapter passed; update campaign/adapter.py")
        extra = {k: v for k, v in kw.items() if k not in ("params", "propulsion")}
        args = dict(given)
        for k, mine in extra.items():
            args[k] = _merge_option(k, given[k], mine) if k in given else mine
        return SimVehicle(kw["params"], kw["propulsion"], **args)

    return factory


def _merge_option(name: str, given, mine):
    """``fly_offline`` passes ``name`` itself (e.g. ``wind`` from the mission's ``sim:``
    section): keep its value and lay over it only the fields the campaign's factors moved
    away from the defaults. Anything but a parameter dataclass cannot be merged: fail."""
    if not (dataclasses.is_dataclass(given) and type(given) is type(mine)):
        raise RuntimeError(f"campaign adapter: fly_offline now sets {name!r} itself; "
                           "update campaign/adapter.py")
    default = type(mine)()
    moved = {f.name: getattr(mine, f.name) for f in dataclasses.fields(mine)
             if getattr(mine, f.name) != getattr(default, f.name)}
    return dataclasses.replace(given, **moved)


def twin_factors(f: dict) -> dict:
    """The undisturbed twin of a draw for the paper's robustness metric (Section 5: the
    same controller with and without disturbances): every factor at its default (exact
    model, nominal transport, no wind, no Eq. 39-40 disturbance), the loop's own settings
    (rate, attitude lead) kept."""
    t = {n: fac.default for n, fac in FACTORS.items()}
    t.update(rate_hz=f["rate_hz"], attitude_lead_s=f["attitude_lead_s"], wind_gear=0,
             disturbance="none", turbulence=False, wind_speed_m_s=None,
             wind_schedule="none", estimator_profile=f.get("estimator_profile"))
    return t


def _gains_json(mission_path: str, variant) -> str:
    import json
    base = _mission(mission_path)
    return json.dumps(variant.gains_for(base.controller.name, dict(base.controller.gains)),
                      sort_keys=True)


def _fly(mission_path: str, law: str, gains_json: str, f: dict, sim_seed: int,
         keep_trace: bool) -> dict:
    from uam_offboard.app.offline import OfflineOptions, fly_offline
    m = _mission_for(mission_path, law, gains_json, f["disturbance"], f["turbulence"],
                     f["estimator_profile"], f["wind_schedule"], float(f["initial_offset_m"]),
                     float(f["initial_offset_direction_deg"]))
    rate = float(f["rate_hz"] or m.loop_rate_hz)
    if f["telemetry_delay_s"] >= 1.0 / rate - 1e-3:
        raise ValueError(f"telemetry_delay_s {f['telemetry_delay_s']:g} s: expected below "
                         f"one control period ({1.0 / rate:g} s) minus one physics step")
    gear = f["wind_gear"]
    if f["wind_speed_m_s"] is not None and f["wind_schedule"] in (None, "none"):
        gear = 2        # a constant wind at that speed (with a wind_schedule factor: the
                        # schedule's gear 2 blows at that speed)
    params, prop = controller_view()
    prop_app = dataclasses.replace(prop, hover_thrust_norm=app_hover_thrust_norm(f))
    opts = OfflineOptions(rate_hz=rate, setpoint_delay_s=float(f["setpoint_delay_s"]),
                          telemetry_delay_s=float(f["telemetry_delay_s"]), seed=sim_seed,
                          wind_gear=gear, attitude_lead_s=f["attitude_lead_s"],
                          keep_trace=keep_trace, land=False,
                          setpoint_jitter_s=float(f["setpoint_jitter_s"]),
                          setpoint_loss_frac=float(f["setpoint_loss_frac"]),
                          telemetry_jitter_s=float(f["telemetry_jitter_s"]),
                          telemetry_loss_frac=float(f["telemetry_loss_frac"]),
                          arm_telemetry=bool(f["arm_telemetry"]),
                          vehicle_factory=truth_factory(vehicle_kwargs(f), params))
    # the truth's hover thrust is the nominal one; the app believes prop_app's
    return fly_offline(m, params, prop_app, opts)


def _tracking_errors(doc: dict) -> np.ndarray:
    tr = doc["trace"]
    mask = np.array([p == "tracking" for p in tr["phase"]], dtype=bool)
    e = np.asarray(tr["e_m"], dtype=float)
    return e[mask] if e.ndim == 2 else np.zeros((0, 3))


@lru_cache(maxsize=64)
def _twin(mission_path: str, law: str, gains_json: str, rate_hz, lead_s,
          sim_seed: int, sensors: str | None = None) -> np.ndarray:
    """The undisturbed twin flies the run's own seed: the simulator's estimator noise (the
    mission's ``sim.sensors`` profile) is then the same realisation in both flights, so the
    difference is the disturbances' doing alone, as the paper's metric means it."""
    f = twin_factors({"rate_hz": rate_hz, "attitude_lead_s": lead_s,
                      "estimator_profile": sensors})
    return _tracking_errors(_fly(mission_path, law, gains_json, f, sim_seed, True))


def fly_run(run: RunSpec) -> dict:
    """Fly one run; return its record (one JSON line). Never raises for a failed flight:
    an exception becomes ``error`` and counts as a divergence."""
    _maybe_crash_for_test(run)
    t_cpu = time.process_time()
    t_wall = time.perf_counter()
    f = run.factors
    rec: dict = {"key": run.key, "k": run.k, "mission_file": run.mission,
                 "mission": os.path.splitext(os.path.basename(run.mission))[0],
                 "controller": run.controller.label, "law": run.controller.name,
                 "sim_seed": run.sim_seed, "factors": dict(f), "error": None}
    try:
        gj = _gains_json(run.mission, run.controller)
        doc = _fly(run.mission, run.controller.name, gj, f, run.sim_seed, run.robustness)
        completed = bool(doc["completed"])
        mean = _floats(doc["mean_abs_error_m"])
        mx = _floats(doc["max_abs_error_m"])
        have = completed and None not in mean + mx
        rec.update(completed=completed, mean_abs_error_m=mean,
                   mean_error_m=max(mean) if have else None, max_abs_error_m=mx,
                   max_error_m=max(mx) if have else None,
                   rms_error_m=_floats(doc["rms_error_m"]),
                   convergence_time_s=_float(doc["convergence_time_s"]) if have else None,
                   failsafes=len(doc.get("failsafes") or []),
                   invalid_setpoints=int(doc["offline"]["invalid_setpoints"]),
                   setpoints_lost=int(doc["offline"].get("setpoints_lost", 0)),
                   telemetry_samples_lost=int(doc["offline"].get("telemetry_samples_lost",
                                                                 0)),
                   tracking_samples=int(doc["tracking_samples"]))
        if run.robustness and have:
            e = _tracking_errors(doc)
            e0 = _twin(run.mission, run.controller.name, gj, f["rate_hz"],
                       f["attitude_lead_s"], run.sim_seed, f["estimator_profile"])
            n = min(len(e), len(e0))
            rob = (np.mean(np.abs(e[:n] - e0[:n]), axis=0) if n else np.full(3, math.nan))
            rec["robustness_axes_m"] = [float(x) for x in rob]
            rec["robustness_error_m"] = float(np.mean(rob))
        reason = None
        if not rec["completed"]:
            reason = "tracking phase not completed"
        elif not have or not all(math.isfinite(x) for x in mean + mx):
            reason = "non-finite error"
        elif rec["max_error_m"] > run.divergence_max_error_m:
            reason = f"max error {rec['max_error_m']:.3f} m > {run.divergence_max_error_m} m"
        rec["diverged"] = reason is not None
        rec["divergence_reason"] = reason
    except Exception as exc:            # noqa: BLE001 - a failed flight is a result
        rec.update(completed=False, diverged=True, error=f"{type(exc).__name__}: {exc}",
                   divergence_reason="exception")
    rec["cpu_s"] = round(time.process_time() - t_cpu, 4)
    rec["wall_s"] = round(time.perf_counter() - t_wall, 4)
    rec["pid"] = os.getpid()
    return rec


def _float(x):
    return None if x is None else float(x)


def _floats(xs) -> list:
    return [_float(x) for x in xs]


def fly_batch(runs: list[RunSpec]) -> list[dict]:
    """Fly several runs in one worker call (a Ray task, a pool job)."""
    return [fly_run(r) for r in runs]


# --------------------------------------------------------------------------- test hook
def _maybe_crash_for_test(run: RunSpec) -> None:
    """``UAM_CAMPAIGN_CRASH_ONCE=PATH``: the first worker to fly run k=0 creates PATH and
    kills its own process (os._exit), as a lost worker would; used by the tests of the
    retry paths only."""
    path = os.environ.get("UAM_CAMPAIGN_CRASH_ONCE")
    if not path or run.k != 0:
        return
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os._exit(17)
