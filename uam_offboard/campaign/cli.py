"""``uam-offboard campaign SPEC``: fly a robustness campaign (docs/campaigns.md).

Exit codes: 0 done (report written; ``--run``: the re-flown numbers equal the recorded ones
where a record exists); 1 ``--run`` flew different numbers than recorded; 2 bad campaign
file or flags (one line naming the file, key and what was expected).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import yaml

from uam_offboard.campaign.adapter import LINK_MODEL_FACTORS
from uam_offboard.campaign.spec import FACTORS, CampaignSpecError, RunSpec, load_spec

#: where each factor goes in the written run: a key of the mission file, or (``sim-config``)
#: a key of the simulator settings file (SimSettings, ``fly --sim --sim-config``)
EXPRESSIBLE = {
    "wind_gear": "sim.wind_gear", "turbulence": "sim.turbulence",
    "disturbance": "sim.disturbance", "rate_hz": "loop_rate_hz",
    "attitude_lead_s": "controller.attitude_lead_s",
    "estimator_profile": "sim.sensors", "wind_schedule": "sim.wind_schedule",
    "initial_offset_m": "takeoff.start_offset_m",
    "initial_offset_direction_deg": "takeoff.start_offset_m",
    "body_mass_scale": "sim-config model.body_mass_kg",
    "link_mass_scale": "sim-config model.link1/2_mass_kg, link1/2_inertia_kg_m2",
    "link_length_scale": "sim-config model.link1/2_length_m, link1/2_inertia_kg_m2",
    "inertia_scale": "sim-config model.body_inertia_kg_m2",
    "hover_thrust_error_frac": "sim-config mpc_thr_hover (what the app is told; the truth's is "
                               "propulsion.hover_thrust_norm)",
    "motor_time_constant_s": "sim-config propulsion.motor_time_constant_s",
    "arm_servo_lag_s": "sim-config arm_servo.wn_rad_s", "arm_servo_rate_max_rad_s":
        "sim-config arm_servo.rate_max_rad_s",
    "arm_telemetry": "sim-config arm_telemetry",
    "wind_speed_m_s": "sim-config wind.gear_speeds_m_s (gear 2) + sim.wind_gear 2",
    "wind_direction_deg": "sim-config wind.wind_to_azimuth_deg",
    "gust_sigma_scale": "sim-config wind.gust_sigma_frac",
    "turbulence_w20_m_s": "sim-config wind.turbulence_w20_m_s",
    "att_p_scale": "sim-config attitude_gains.att_p", "rate_p_scale": "sim-config attitude_gains.rate_p",
    "rate_i_scale": "sim-config attitude_gains.rate_i", "rate_d_scale": "sim-config attitude_gains.rate_d",
}
#: why the others cannot be: the in-process link model has no MAVLink counterpart
_WHY = {n: "the in-process link model: over MAVLink the transport is the real one (UDP "
           "loopback, MAVSDK, the event loop; its latencies are in the flight summary)"
        for n in LINK_MODEL_FACTORS}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "campaign", help="fly a robustness campaign: missions x controllers x randomized "
        "factors, on all cores or a Ray cluster",
        description="Fly every run of a campaign file in process (faster than real time), "
                    "stream per-run JSON lines to OUT/runs.jsonl, then write statistics, "
                    "figures and OUT/report.md. See docs/campaigns.md.")
    p.add_argument("spec", metavar="SPEC", help="campaign YAML (campaigns/*.yaml)")
    p.add_argument("--runs", type=int, metavar="N", help="number of draws (default: the "
                   "spec's runs); each draw flies every mission x controller")
    p.add_argument("--jobs", type=int, metavar="N", help="local worker processes (default: "
                   "all cores)")
    p.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster: 'auto' (the "
                   "cluster `ray start` made on this machine), host:port, or 'local' (a "
                   "private instance)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: campaign_out/NAME)")
    p.add_argument("--resume", action="store_true", help="continue the results in --out, "
                   "flying only the runs not yet recorded")
    p.add_argument("--batch-s", type=float, default=3.0, metavar="S",
                   help="CPU seconds of work per task (default 3)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report-only", action="store_true", help="fly nothing: write the "
                   "statistics, figures and report.md from the runs already in --out")
    p.add_argument("--run", type=int, metavar="K", help="re-fly draw K only (every mission "
                   "x controller, or --controller) and print its numbers")
    p.add_argument("--controller", metavar="LABEL", help="with --run: this controller only")
    p.add_argument("--write-mission", metavar="DIR", help="with --run: write each run as a "
                   "mission + simulator settings that `fly --sim` flies over MAVLink")
    p.set_defaults(func=run)


def _on_signal(signum, frame):
    raise SystemExit(128 + signum)


def run(args: argparse.Namespace) -> int:
    import signal
    # SIGTERM/SIGHUP unwind like Ctrl-C: the workers are stopped, every finished record is
    # already on disk (--resume continues), exit 128 + signal
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    spec = load_spec(args.spec)
    if args.runs is not None and args.runs < 1:
        raise CampaignSpecError("<command line>", "--runs", "expected N >= 1", args.runs)
    if args.jobs is not None and args.jobs < 1:
        raise CampaignSpecError("<command line>", "--jobs", "expected N >= 1", args.jobs)
    if not args.batch_s > 0:
        raise CampaignSpecError("<command line>", "--batch-s", "expected S > 0", args.batch_s)
    out = Path(args.out) if args.out else Path("campaign_out") / spec.name
    if args.write_mission and args.run is None:
        raise CampaignSpecError("<command line>", "--write-mission", "needs --run K",
                                has_got=False)
    if args.controller and args.run is None:
        raise CampaignSpecError("<command line>", "--controller", "needs --run K",
                                has_got=False)
    if args.run is not None:
        return _rerun(spec, args, out)
    from uam_offboard.campaign.analysis import table, write_report
    from uam_offboard.campaign.execute import RESULTS, read_results, run_campaign
    if args.report_only:
        recs = read_results(out / RESULTS)
        if not recs:
            raise CampaignSpecError("--out", None, f"no results in {out / RESULTS}",
                                    has_got=False)
        wanted = {r.key for r in spec.all_runs(args.runs)} if args.runs else None
        recs = [r for r in recs if wanted is None or r["key"] in wanted]
    else:
        recs = run_campaign(spec, out, n_runs=args.runs, jobs=args.jobs,
                            ray_address=args.ray, resume=args.resume, batch_s=args.batch_s,
                            quiet=args.quiet)
    summary = write_report(spec, recs, out)
    print(table(summary))
    print(f"report: {out / 'report.md'}")
    return 0


def _rerun(spec, args, out: Path) -> int:
    from uam_offboard.campaign.adapter import fly_run
    from uam_offboard.campaign.execute import RESULTS, read_results
    if args.run < 0:
        raise CampaignSpecError("<command line>", "--run", "expected K >= 0", args.run)
    runs = spec.runs_for(args.run)
    if args.controller:
        runs = [r for r in runs if r.controller.label == args.controller]
        if not runs:
            raise CampaignSpecError(spec.file, "controllers", f"no controller labelled "
                                    f"{args.controller!r} (have "
                                    f"{[c.label for c in spec.controllers]})", has_got=False)
    recorded = {r["key"]: r for r in read_results(out / RESULTS)}
    status = 0
    for r in runs:
        rec = fly_run(r)
        old = recorded.get(r.key)
        same = None
        if old is not None:
            same = all(_eq(old.get(k), rec.get(k)) for k in _COMPARED)
            status = status or (0 if same else 1)
        print(json.dumps({"key": r.key, "same_as_recorded": same, **{
            k: rec.get(k) for k in ("mean_abs_error_m", "max_abs_error_m",
                                    "convergence_time_s", "robustness_error_m", "diverged",
                                    "error")}}))
        if args.write_mission:
            path = write_mission(r, Path(args.write_mission))
            print(f"wrote {path} (fly it: uam-offboard fly {path} --sim --sim-config "
                  f"{path.with_suffix('.sim.yaml')})")
    return status


_COMPARED = ("mean_abs_error_m", "max_abs_error_m", "convergence_time_s",
             "robustness_error_m", "diverged")


def _eq(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_eq(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def write_mission(run: RunSpec, out_dir: Path) -> Path:
    """Write ``run`` as a mission file, a simulator settings file (``NAME.sim.yaml``) and
    ``NAME.settings.json`` for ``fly NAME.yaml --sim --sim-config NAME.sim.yaml``: every
    factor of the draw that the mission or the simulator can carry (:data:`EXPRESSIBLE`);
    the in-process link model's delays, jitter and loss cannot be, and are named in both
    files' headers and in ``not_expressed`` when the draw moved them."""
    from uam_offboard.campaign.adapter import _gains_json, _mission, sim_settings, start_offset_m
    from uam_offboard.mission import load_mission
    from uam_offboard.sim.server import load_sim_settings
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignSpecError("--write-mission", None, f"cannot create {out_dir} ({exc})",
                                has_got=False) from None
    raw = yaml.safe_load(Path(run.mission).read_text(encoding="utf-8"))
    base = _mission(run.mission)
    f = run.factors
    raw["name"] = f"{base.name}_{_safe(run.controller.label)}_k{run.k}"
    raw["description"] = (f"campaign run k={run.k}: {base.name}, "
                          f"{run.controller.label} (uam-offboard campaign --run {run.k})")
    ctl = raw.setdefault("controller", {})
    ctl["name"] = run.controller.name
    ctl["gains"] = json.loads(_gains_json(run.mission, run.controller))
    if f["attitude_lead_s"] is not None:
        ctl["attitude_lead_s"] = float(f["attitude_lead_s"])
    if f["rate_hz"] is not None:
        raw["loop_rate_hz"] = float(f["rate_hz"])
    if float(f["initial_offset_m"]):
        off = start_offset_m(float(f["initial_offset_m"]),
                             float(f["initial_offset_direction_deg"]))
        raw.setdefault("takeoff", {})["start_offset_m"] = [float(x) for x in off]
    sim = raw.setdefault("sim", {})
    sim["seed"] = int(run.sim_seed)
    gear = 2 if f["wind_speed_m_s"] is not None else f["wind_gear"]
    if gear is not None:
        sim["wind_gear"] = int(gear)
    if f["turbulence"] is not None:
        sim["turbulence"] = bool(f["turbulence"])
    if f["disturbance"] is not None:
        sim["disturbance"] = f["disturbance"]
    if f["estimator_profile"] is not None:
        sim["sensors"] = f["estimator_profile"]
    if f["wind_schedule"] == "none" or (gear is not None and f["wind_schedule"] is None):
        sim.pop("wind_schedule", None)        # a constant gear (as the in-process run flies)
        sim.pop("wind_schedule_from", None)
    elif f["wind_schedule"] is not None:
        from uam_offboard.sim.wind import WindSchedule
        steps = WindSchedule.parse(f["wind_schedule"]).steps
        sim["wind_schedule"] = [{"at_s": float(at), "gear": int(g), "turbulence": bool(tb)}
                                for at, g, tb in steps]
        sim["wind_gear"] = int(steps[-1][1])
    missing = _not_expressed(f)
    path = out_dir / f"{raw['name']}.yaml"
    sim_path = out_dir / f"{raw['name']}.sim.yaml"
    fly = f"uam-offboard fly {path} --sim --sim-config {sim_path}"
    header = (f"# written by: uam-offboard campaign --run {run.k} --write-mission ({run.key})\n"
              f"# fly it: {fly} [--speed X]\n"
              "# not expressed (the in-process link model; over MAVLink the transport is the "
              "real one): " + (", ".join(f"{n}={f[n]!r}" for n in missing) or "none") + "\n")
    path.write_text(header + yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    load_mission(path)          # what we wrote must be a valid mission
    sim_doc = sim_settings(f)
    sim_path.write_text(header + "# the simulator's settings of the draw (the truth the "
                        "controller does not know): sim/server.py SimSettings\n"
                        + (yaml.safe_dump(sim_doc, sort_keys=False) if sim_doc else "{}\n"),
                        encoding="utf-8")
    load_sim_settings(sim_path)  # and a valid settings file
    settings = {"run": run.key, "k": run.k, "sim_seed": run.sim_seed, "factors": f,
                "expressed": {n: EXPRESSIBLE[n] for n in EXPRESSIBLE
                              if f[n] != FACTORS[n].default},
                "not_expressed": {n: _WHY[n] for n in missing},
                "sim_config": str(sim_path), "fly": fly}
    (out_dir / f"{raw['name']}.settings.json").write_text(json.dumps(settings, indent=1))
    return path


def _not_expressed(f: dict) -> list[str]:
    """Factors away from their default that neither file can carry (the link model's)."""
    return [n for n in FACTORS if n not in EXPRESSIBLE and f[n] != FACTORS[n].default]


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s)


if __name__ == "__main__":  # pragma: no cover
    from uam_offboard.cli import main
    sys.exit(main(["campaign", *sys.argv[1:]]))
