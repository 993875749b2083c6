"""``uam-offboard report LOG`` and ``uam-offboard replay LOG --controller NAME``."""

from __future__ import annotations

import sys

from uam_offboard.control.config import CONTROLLERS, VARIANTS


def register(sub) -> None:
    p = sub.add_parser(
        "report", help="plots and a summary of a flight log (CSV or ULog, even cut by a crash)",
        description="Write PNG plots (position error, 3-D path, attitude, thrust, sliding "
        "variables, RBF estimate vs truth, loop timing), report.md / report.html and "
        "metrics.json for one flight log.")
    p.add_argument("log", metavar="LOG", help="S.csv, S.ulg or the stem S of a flight log")
    p.add_argument("--out", metavar="DIR", help="output directory (default: S-report beside "
                   "the log)")
    p.add_argument("--no-html", action="store_true", help="write report.md only")
    p.set_defaults(func=run_report)

    r = sub.add_parser(
        "replay", help="re-run a controller on a flight log and compare its commands",
        description="Re-run a controller offline on the recorded states and references, tick "
        "by tick with the recorded time step, and compare its attitude setpoints and thrust "
        "with the recorded ones. With the flight's controller and gains the difference stays "
        "within the stated tolerance (docs/report_replay.md).")
    r.add_argument("log", metavar="LOG", help="S.csv, S.ulg or the stem S of a flight log")
    r.add_argument("--controller", required=True, choices=CONTROLLERS, metavar="NAME",
                   help=f"control law: {', '.join(CONTROLLERS)}")
    r.add_argument("--gains", metavar="FILE_OR_MISSION",
                   help="gains: a mission file (its controller.gains) or a YAML with 'gains:'; "
                   "default: the gains the log records, else the defaults")
    r.add_argument("--variant", choices=VARIANTS, help="default: the log's, else underactuated")
    r.add_argument("--vehicle", metavar="FILE", help="vehicle YAML (default: the log's)")
    r.add_argument("--hover-thrust", type=float, metavar="U",
                   help="MPC_THR_HOVER for the normalised thrust (default: the log's)")
    r.add_argument("--thr-mdl-fac", type=float, metavar="F",
                   help="THR_MDL_FAC (default: the log's, else 0)")
    r.add_argument("--dt-source", choices=("t_s", "period"), default="t_s",
                   help="time step: differences of t_s (default) or the period_ms column")
    r.add_argument("--out", metavar="DIR", help="write replay.md, replay.csv and plots here")
    r.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    r.add_argument("--check", action="store_true",
                   help="exit 1 when the commands differ beyond the tolerance")
    r.set_defaults(func=run_replay)


def _read(args):
    from uam_offboard.records.reader import read_flight_log

    try:
        return read_flight_log(args.log)
    except (FileNotFoundError, ValueError) as exc:
        print(f"uam-offboard {args.command}: error: {exc}", file=sys.stderr)
        return None


def run_report(args) -> int:
    from uam_offboard.records.report import write_report

    data = _read(args)
    if data is None:
        return 2
    rep = write_report(data, args.out, html_page=not args.no_html)
    m = rep.metrics
    print(f"{data.path}: {m['log']['status']}; {m['log']['records']} records")
    tr = m["tracking"]
    if "per_axis" in tr:
        axes = ", ".join(f"{a} {v['mean_abs_error_m'] * 1e3:.1f}/{v['max_abs_error_m'] * 1e3:.1f}"
                         for a, v in tr["per_axis"].items())
        print(f"tracking ({tr['window']}): mean/max |e| per axis [mm]: {axes}")
    lp = m["loop"]
    if lp:
        print(f"loop: {lp['rate_hz']:.1f} Hz, p99 jitter {lp['jitter_p99_ms']:.2f} ms, "
              f"{lp['overruns']} overruns; {m.get('warnings', 0)} warnings")
    print(f"report: {rep.markdown}")
    return 0


def run_replay(args) -> int:
    from uam_offboard.records.replay import replay, setup_from_log, summary_text, write_replay

    data = _read(args)
    if data is None:
        return 2
    setup = setup_from_log(data, args.controller, gains_file=args.gains, variant=args.variant,
                           vehicle_file=args.vehicle, hover=args.hover_thrust,
                           thr_mdl_fac=args.thr_mdl_fac)
    res = replay(data, setup, dt_source=args.dt_source)
    files = write_replay(res, args.out, args.json)
    print(summary_text(res), end="")
    for name, path in files.items():
        if name in ("markdown", "json"):
            print(f"{name}: {path}")
    if res.summary["ticks_compared"] == 0:
        print("uam-offboard replay: no tick to compare (no valid recorded command)",
              file=sys.stderr)
        return 1
    return 1 if args.check and not res.summary["within_tolerance"] else 0
