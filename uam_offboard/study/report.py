"""The markdown report of ``reproduce --out``: our Tables 3-5 beside the paper's, the
figures, and an honest account of where and why the results differ."""

from __future__ import annotations

import math
from pathlib import Path

from uam_offboard.control.config import (
    APPROACH_ACCEL_M_S2,
    CONTROLLERS,
    EQ39_FORCE_BOUND_N,
    ControllerConfig,
    approach_accel_rule,
)
from uam_offboard.model.params import UamParams
from uam_offboard.study.study import PAPER_TABLES

KEYS = (("convergence_time_s", "Table 3 - average convergence time (s)", "{:.3f}"),
        ("steady_state_error_m", "Table 4 - average steady-state error (m)", "{:.2e}"),
        ("robustness_error_m", "Table 5 - average robustness error (m)", "{:.2e}"))


def _braking_text() -> str:
    """The shaped approach's braking, formatted from the shipped constant and its rule."""
    p, tilt_deg, d = UamParams.paper(), ControllerConfig().max_tilt_deg, EQ39_FORCE_BOUND_N
    fz_n = p.total_mass_kg * p.gravity_m_s2 - d
    cap_n = fz_n * math.tan(math.radians(tilt_deg))
    raw = (math.sqrt(cap_n * cap_n - d * d) - d) / p.total_mass_kg
    rule = approach_accel_rule(tilt_deg, d, p.total_mass_kg, p.gravity_m_s2)
    note = "" if rule == APPROACH_ACCEL_M_S2 else f"; the rule gives {rule:g}, the constant differs"
    return (f"a = {APPROACH_ACCEL_M_S2:g} m/s^2 (`approach_accel_rule`, the worst case of Eq. (39)'s "
            f"{d:g} N on every axis against the vehicle: the {tilt_deg:g} deg tilt cone at "
            f"F_z = m g - {d:g} N = {fz_n:.1f} N, braking against {d:g} N with {d:g} N held on the "
            f"other axis leaves {raw:.2f} m/s^2, rounded down to 0.5{note})")


def _fmt(v, fmt):
    return "-" if v is None else fmt.format(v)


def _ranking(per_scen: dict, key: str) -> list[str]:
    return sorted(CONTROLLERS, key=lambda c: per_scen[c][key])


def _findings(data: dict) -> list[str]:
    out = []
    for variant, scen in data["variants"].items():
        for s, per in scen.items():
            if any(per[c]["diverged"] for c in per):
                out.append(f"- **{variant}/{s}: a run diverged** "
                           f"({', '.join(c for c in per if per[c]['diverged'])}).")
                continue
            rk = _ranking(per, "steady_state_error_m")
            sse = {c: per[c]["steady_state_error_m"] for c in per}
            paper_rank = ["cngftsm", "ngftsm", "smpid", "sm"]
            line = (f"- {variant}/{s}: steady-state ranking {' < '.join(c.upper() for c in rk)}"
                    f" (paper: {' < '.join(c.upper() for c in paper_rank)}); "
                    f"CNGFTSM {sse['cngftsm']:.1e} m vs paper {PAPER_TABLES['steady_state_error_m'][s]['cngftsm']:.0e} m, "
                    f"NGFTSM {sse['ngftsm']:.1e} m vs {PAPER_TABLES['steady_state_error_m'][s]['ngftsm']:.1e} m; "
                    f"NGFTSM / CNGFTSM = {sse['ngftsm'] / max(sse['cngftsm'], 1e-12):.0f}x.")
            out.append(line)
            conv = {c: per[c]["convergence_time_s"] for c in per}
            if conv["cngftsm"] < conv["ngftsm"]:
                out.append(f"  - convergence: CNGFTSM {conv['cngftsm']:.2f} s is faster than "
                           f"NGFTSM {conv['ngftsm']:.2f} s here; the paper found it slightly slower "
                           "(0.45 vs 0.36 s). Our band (metrics.py) widens to each controller's own "
                           "steady error, so a controller with a larger steady error 'converges' sooner "
                           "to a wider band - read Table 3 together with Table 4.")
    return out


ABL_KEYS = (("convergence_time_s", "convergence time (s)", "{:.2f}"),
            ("steady_state_error_m", "steady-state error (m)", "{:.1e}"),
            ("robustness_error_m", "robustness error (m)", "{:.1e}"))


def ablation_markdown(ab: dict) -> list[str]:
    """The ablation tables (one per metric: rows = causes, cells = hover / square / spiral)
    and, per row, the numbers it moves by more than 1.5x against the baseline."""
    lines = ["## Ablations: which cause moves which number", "",
             "Variant `full` (the paper's setting); every row switches one cause against "
             "`baseline`. Cells: hover / square / spiral; paper's row first.", ""]
    scen = ("hover", "square", "spiral")
    for key, title, fmt in ABL_KEYS:
        lines += [f"### {title}", "", "| row | cause | " + " | ".join(c.upper() for c in CONTROLLERS) + " |",
                  "|---|---|" + "---|" * len(CONTROLLERS)]
        paper = [" / ".join(_fmt(PAPER_TABLES[key][s][c], fmt) for s in scen) for c in CONTROLLERS]
        lines.append("| paper | - | " + " | ".join(paper) + " |")
        for name, row in ab.items():
            cells = [" / ".join(fmt.format(row[key][s][c]) if s in row[key] else "-" for s in scen)
                     for c in CONTROLLERS]
            lines.append(f"| {name} | {row['cause']} | " + " | ".join(cells) + " |")
        lines.append("")
    base = ab.get("baseline")
    if base:
        lines += ["### What each row moves (more than 1.5x against baseline)", ""]
        for name, row in ab.items():
            if name == "baseline":
                continue
            moved = []
            for key, title, fmt in ABL_KEYS:
                for s in scen:
                    for c in CONTROLLERS:
                        if s not in row[key] or s not in base[key]:
                            continue
                        a, b = base[key][s][c], row[key][s][c]
                        if min(a, b) > 0 and max(a, b) / min(a, b) > 1.5:
                            moved.append((max(a, b) / min(a, b), f"{c.upper()} {s} {title.split(' (')[0]} "
                                          f"{fmt.format(a)} -> {fmt.format(b)}"))
            moved.sort(reverse=True)
            txt = "; ".join(m for _, m in moved[:6]) if moved else "nothing by more than 1.5x"
            more = f" (+{len(moved) - 6} more)" if len(moved) > 6 else ""
            lines.append(f"- **{name}** ({row['what']}): {txt}{more}.")
            if row.get("diverged"):
                lines.append(f"  - diverged: {', '.join(row['diverged'])}")
        lines.append("")
    return lines


def _window_table(scen: dict, chosen: str) -> list[str]:
    """Table 4 under both readings of where the steady-state window opens (metrics.py)."""
    from uam_offboard.study.metrics import SS_WINDOWS

    if not all("steady_state_error_by_window_m" in per[c] for per in scen.values() for c in per):
        return []
    lines = [f"### Table 4 under each steady-state window ({' / '.join(SS_WINDOWS)}; "
             f"`{chosen}` is the one above)", "",
             "| scenario | " + " | ".join(c.upper() for c in CONTROLLERS) + " |",
             "|---|" + "---|" * len(CONTROLLERS)]
    for sc, per in scen.items():
        cells = [" / ".join(f"{per[c]['steady_state_error_by_window_m'][w]:.2e}" for w in SS_WINDOWS)
                 + f" ({_fmt(PAPER_TABLES['steady_state_error_m'][sc][c], '{:.2e}')})"
                 for c in CONTROLLERS]
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    return lines + [""]


def write_report(data: dict, figures: list[Path], out: Path) -> Path:
    lines = ["# Reproduction of the paper's simulation study", "",
             "Generated by `uam-offboard reproduce --out DIR`. Our values, with the paper's in "
             "parentheses (Tables 3-5 give one number per simulation: 1 = hover, 2 = square, "
             "3 = spiral). Metrics are defined in `uam_offboard/study/metrics.py` and "
             "docs/reproduce.md.", ""]
    timing = data.get("timing", {})
    s = data["settings"]
    lines += [f"Runs: {timing.get('runs', '?')} of {s['duration_s']:g} s at {1 / s['dt_s']:.0f} Hz "
              f"({s['integrator']}), wall {timing.get('wall_s', float('nan')):.1f} s on "
              f"{timing.get('jobs', '?')} processes. Quick mode: {s['quick']}.", ""]
    for variant, scen in data["variants"].items():
        lines += [f"## Variant `{variant}`", ""]
        for key, title, fmt in KEYS:
            lines += [f"### {title}", "", "| scenario | " + " | ".join(c.upper() for c in CONTROLLERS) + " |",
                      "|---|" + "---|" * len(CONTROLLERS)]
            for sc, per in scen.items():
                cells = []
                for c in CONTROLLERS:
                    m = per[c]
                    ours = "diverged" if m["diverged"] else fmt.format(m[key])
                    cells.append(f"{ours} ({_fmt(PAPER_TABLES[key][sc][c], fmt)})")
                lines.append(f"| {sc} | " + " | ".join(cells) + " |")
            lines.append("")
        lines += _window_table(scen, s.get("options", {}).get("ss_window", "arrival"))
    lines += ["## Findings", ""] + _findings(data) + [""]
    if data.get("ablations"):
        lines += ablation_markdown(data["ablations"])
    lines += ["## Where and why we differ from the paper", "",
              "- **The arm's geometry is ours.** The paper does not give it; we use a planar 2-link "
              "arm hanging from the body COM (docs/model.md). The coupling the RBF must learn therefore "
              "differs from the paper's, which shifts every number somewhat.",
              "- **CNGFTSM's steady error is not 1e-6 m.** Ours is of order 1e-5 to 1e-4 m in the full "
              "variant. The RBF network with Table 2's centres (+-1) and width (5) is nearly constant "
              "near e = 0, so it acts as a fast integral of s: it removes the constant part of Eq. (39) "
              "but only attenuates the 1 rad/s sinusoids of (10, 30] s and the disturbance switches "
              "at 10 s and 20 s. A 1e-6 m average would need far faster adaptation than delta_p = 0.01 "
              "gives, or a different metric window.",
              "- **The square's 5 m steps.** With the paper's gains a 5 m step asks for ~5000 m/s^2 in "
              "the full variant; the idealised plant obeys, which is why the full-variant square has "
              "large transients (and why the paper's Fig. 5 clips them). In the underactuated variant "
              "the tilt and thrust limits bound the response: convergence to a 5 m step takes seconds, "
              "not 0.45 s, for every controller. The position surface is shaped beyond "
              "|e| = a / alpha^2 so that the approach brakes at " + _braking_text() + " instead of "
              "overshooting against the tilt limit. Where a step's steady-state window opens is a "
              "reading (`--ss-window`): `arrival` (default) opens it when the error has reached its "
              "steady level, as Table 4 reads (the square scores the hover's numbers); `settle` at the "
              "last exit from the 5 % band (0.25 m of a 5 m step), which keeps the last 0.25 m of "
              "braking inside: an ideal point mass braking at the tilt limit scores 1.57e-3 m there, "
              "1.6e-8 m under `arrival` (`uam_offboard.study.metrics.step_floor_m`, docs/reproduce.md).",
              "- **Underactuated variant = our design, not the paper's.** The paper's Table 2 position "
              "gains diverge through attitude setpoints (docs/control.md explains the +-j14 rad/s zeros "
              "from M12); our cascade controls the system COM with position poles at -10 rad/s and the "
              "baselines get the same linear gains. Its errors are larger than the idealised study's, "
              "as they must be, and its ranking is what we check.",
              "- **Disturbance reading.** Eq. (39)-(40) are garbled in print; our reading is in "
              "`uam_offboard/model/disturbances.py`. Reading Eq. (40) as body torques instead of "
              "Euler-coordinate torques (`--disturbance-frame body`, ablation `dist_body`) changes "
              "no number by more than 1 %.",
              "- **Convergence metric and the attitude coupling.** The paper defines convergence "
              "only as 'the time to reach the steady-state error'; we read it as the figures do "
              "(`reach`, the default: first entry into the band after the peak). With the last "
              "exit from the band (`--metric settle`) CNGFTSM and NGFTSM take 0.35-1.8 s; removing "
              "the arm's M12 coupling (1 deg tilt limit, or no arm: ablations) brings them back "
              "to 0.17-0.33 s in hover. SMPID's slow convergence is its integral root at "
              "-0.54 rad/s (ablation `smpid_ki25`).",
              "- **The spiral.** The paper's spiral errors (SM 0.12 m, NGFTSM 0.037 m, CNGFTSM "
              "0.010 m peaks) are what the regulation form of Eq. 16-18 gives "
              "(`--no-feedforward`): the paper's controllers evidently did not feed the "
              "reference's velocity and acceleration forward.",
              "- **NGFTSM vs SM.** With Table 2's Lambda = 1/400 the fast-terminal term carries "
              "~1e-5 of the effort (`fast_terminal_share`): in the underactuated variant, where "
              "alpha = lambda = c = k, NGFTSM and SM are the same law. `--ngftsm-beta 0.05` makes "
              "the term work.", ""]
    lines += ["## Figures", ""]
    for f in figures:
        lines.append(f"![{f.stem}]({f.name})")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
