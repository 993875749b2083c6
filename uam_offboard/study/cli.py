"""``uam-offboard reproduce``: the paper's simulation study, Tables 3-5 and Figures 3-11."""

from __future__ import annotations

import json
from pathlib import Path

from uam_offboard.control.config import CONTROLLERS, VARIANTS

TABLES = (("convergence_time_s", "Table 3: average convergence time (s)", "{:.3f}"),
          ("steady_state_error_m", "Table 4: average steady-state error (m)", "{:.2e}"),
          ("robustness_error_m", "Table 5: average robustness error (m)", "{:.2e}"))


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's simulation study (Tables 3-5)")
    p.add_argument("--out", metavar="DIR", help="write PNG figures and a markdown report here")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--quick", action="store_true", help="short smoke run (3 s per run)")
    p.add_argument("--only", metavar="SCENARIO", choices=("hover", "square", "spiral"),
                   action="append", help="run only this scenario (repeatable)")
    p.add_argument("--variant", choices=VARIANTS, action="append",
                   help="run only this actuation variant (repeatable)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes (default: all cores)")
    p.add_argument("--ablations", action="store_true",
                   help="also run the ablation table (full variant, one cause switched per row; "
                        "~10x the study's runs) into the report and the JSON key 'ablations'")
    o = p.add_argument_group("study options (readings of the paper; docs/reproduce.md)")
    o.add_argument("--metric", choices=("reach", "settle"), default="reach",
                   help="convergence time: first entry into the band after the peak (reach, how the "
                        "paper's figures read) or last exit from the band (settle)")
    o.add_argument("--ss-window", choices=("arrival", "settle"), default="arrival",
                   help="where the steady-state window opens: when the error has arrived at its "
                        "steady level (arrival, how Table 4 reads) or at the last exit from the "
                        "5%%-of-peak band (settle); both are in the JSON either way")
    o.add_argument("--no-feedforward", action="store_true",
                   help="regulation form of Eq. 16-18: no reference velocity / acceleration")
    o.add_argument("--disturbance-frame", choices=("generalised", "body"), default="generalised",
                   help="Eq. (40) as Euler-coordinate torques or as body torques")
    o.add_argument("--arm", choices=("swing", "held", "massless"), default="swing",
                   help="the arm: the Section 5 swing, held hanging, or no arm")
    o.add_argument("--max-tilt-deg", type=float, default=None,
                   help="override the desired attitude's tilt limit")
    o.add_argument("--dt", type=float, default=1e-3, metavar="S", help="integration / control step")
    o.add_argument("--ngftsm-beta", type=float, default=None, metavar="B",
                   help="NGFTSM/CNGFTSM position beta (Lambda = 1/B; Table 2: 400, where the "
                        "fast-terminal term is idle and NGFTSM = SM at equal linear gains)")
    p.set_defaults(func=run)


def _table(results, variant, key, title, fmt):
    from rich.table import Table

    from uam_offboard.study.study import PAPER_TABLES

    t = Table(title=f"{title} - {variant}", title_justify="left")
    t.add_column("scenario")
    for c in CONTROLLERS:
        t.add_column(c.upper(), justify="right")
    for scen, per in results.items():
        row = [scen]
        for c in CONTROLLERS:
            m = per.get(c)
            ours = "-" if m is None else ("DIVERGED" if m["diverged"] else fmt.format(m[key]))
            paper = PAPER_TABLES[key][scen][c]
            row.append(ours if paper is None else f"{ours} [dim]({fmt.format(paper)})[/dim]")
        t.add_row(*row)
    return t


def _ablation_table(ab):
    from rich.table import Table

    t = Table(title="Ablations (full variant): hover / square / spiral", title_justify="left")
    t.add_column("row")
    t.add_column("metric")
    for c in CONTROLLERS:
        t.add_column(c.upper(), justify="right")
    for name, row in ab.items():
        for key, label, fmt in (("convergence_time_s", "conv s", "{:.2f}"),
                                ("steady_state_error_m", "ss m", "{:.1e}"),
                                ("robustness_error_m", "rob m", "{:.1e}")):
            cells = ["/".join(fmt.format(row[key][s][c]) for s in row[key]) for c in CONTROLLERS]
            t.add_row(name if key == "convergence_time_s" else "", label, *cells)
    return t


def run(args) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from uam_offboard.study.runner import StudyOptions
    from uam_offboard.study.study import results_json, run_study

    console = Console(stderr=False)
    try:
        options = StudyOptions(feedforward=not args.no_feedforward,
                               disturbance_frame=args.disturbance_frame, arm=args.arm,
                               max_tilt_deg=args.max_tilt_deg, dt_s=args.dt, metric=args.metric,
                               ss_window=args.ss_window,
                               ngftsm_beta=args.ngftsm_beta)
    except ValueError as exc:
        console.print(f"[red]reproduce: {exc}[/red]")
        return 2
    scenarios = tuple(args.only) if args.only else ("hover", "square", "spiral")
    variants = tuple(args.variant) if args.variant else VARIANTS
    duration = 3.0 if args.quick else 30.0
    n_tasks = len(scenarios) * len(variants) * len(CONTROLLERS)
    with Progress(TextColumn("[bold]reproduce"), BarColumn(), TextColumn("{task.completed}/{task.total} runs"),
                  TimeElapsedColumn(), console=console, transient=True) as prog:
        bar = prog.add_task("runs", total=2 * n_tasks)
        results, info = run_study(scenarios=scenarios, variants=variants, duration_s=duration,
                                  jobs=args.jobs, progress=lambda r: prog.advance(bar, 2),
                                  options=options)
    data = results_json(results, info, quick=args.quick, options=options)
    if args.ablations:
        from uam_offboard.study.ablation import ABLATIONS, ablation_tables

        with Progress(TextColumn("[bold]ablations"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} runs"), TimeElapsedColumn(),
                      console=console, transient=True) as prog:
            bar = prog.add_task("runs", total=2 * len(scenarios) * len(CONTROLLERS) * len(ABLATIONS))
            ab, ab_info = run_study(scenarios=scenarios, variants=("full",), duration_s=duration,
                                    jobs=args.jobs, progress=lambda r: prog.advance(bar, 2),
                                    options=[a.options for a in ABLATIONS])
        data["ablations"] = ablation_tables(ab)
        data["timing"]["ablations_wall_s"] = ab_info["wall_s"]
        console.print(_ablation_table(data["ablations"]))
    for variant, per in data["variants"].items():
        for key, title, fmt in TABLES:
            console.print(_table(per, variant, key, title, fmt))
    console.print(f"{info['runs']} runs of {duration:g} s at 1 kHz in {info['wall_s']:.1f} s wall "
                  f"on {info['jobs']} process(es) (sum of run times {info['cpu_s']:.1f} s); "
                  "paper's values in parentheses")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(data, indent=2))
        console.print(f"results: {args.json}")
    if args.out:
        from uam_offboard.study.figures import write_figures
        from uam_offboard.study.report import write_report

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        figs = write_figures(results, out)
        rep = write_report(data, figs, out)
        console.print(f"figures and report: {rep}")
    bad = [f"{r.task.variant}/{r.task.scenario}/{r.task.controller}" for r in results if r.diverged]
    if bad:
        console.print(f"[red]diverged: {', '.join(bad)}[/red]")
        return 1
    return 0
