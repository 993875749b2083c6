"""What a campaign's records say: per-controller statistics, which factors drive the error,
figures and ``report.md``.

Definitions (docs/campaigns.md):

- per-axis mean error: the flight summary's ``mean_abs_error_m`` (x, y, z) over the tracking
  phase; ``mean_error_m`` of a run is its worst axis.
- max error: ``max_abs_error_m``, worst axis. Convergence time: the summary's
  ``convergence_time_s`` (the paper's time to reach the steady-state error, Section 4).
- diverged: the tracking phase did not complete, an error is not finite, |e_i| exceeded
  ``divergence.max_error_m`` (default 2 m), or the flight raised. Divergence rate = diverged
  runs / runs.
- robustness (the paper's Section 5 metric, Table 5): mean over the tracking phase of
  |e(t) - e_0(t)| per axis, e_0 the same controller flying the undisturbed twin of the draw
  (adapter.twin_factors), averaged over the axes; the paper calls a controller robust below
  1 mm (``robust_threshold_m``): reported as the fraction of runs below it.
- factor ranking: Spearman's rank correlation rho between each randomized factor (and each
  quantity of ``DERIVED`` built from them, e.g. the total lag) and
  ``mean_error_m`` over one controller's runs, with a two-sided p-value from Fisher's z
  (z = atanh(rho) sqrt((n - 3) / 1.06), Fieller, Hartley & Pearson 1957; no SciPy needed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from uam_offboard.campaign.spec import FACTORS, CampaignSpec

__all__ = ["summarize", "spearman", "factor_ranking", "write_report", "figures"]


def _stats(x) -> dict:
    a = np.asarray([v for v in x if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _rank(a: np.ndarray) -> np.ndarray:
    """Average ranks (ties share the mean rank)."""
    order = np.argsort(a, kind="mergesort")
    r = np.empty(len(a))
    r[order] = np.arange(len(a), dtype=float)
    s = a[order]
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        if j > i:
            r[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return r


def spearman(x, y) -> tuple[float, float]:
    """(rho, two-sided p) of Spearman's rank correlation; (nan, nan) when undefined."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = len(x)
    if n < 4:
        return math.nan, math.nan
    rx, ry = _rank(x), _rank(y)
    if rx.std() == 0 or ry.std() == 0:
        return math.nan, math.nan
    rho = float(np.corrcoef(rx, ry)[0, 1])
    rc = min(max(rho, -0.999999), 0.999999)
    z = math.atanh(rc) * math.sqrt((n - 3) / 1.06)
    return rho, float(math.erfc(abs(z) / math.sqrt(2.0)))


#: quantities derived from several factors, ranked beside them (name -> (unit, doc, fn))
DERIVED = {
    "lag_total_s": ("s", "setpoint delay + telemetry delay + motor time constant: the lag "
                    "between the controller's decision and the force it asks for",
                    lambda f: f["setpoint_delay_s"] + f["telemetry_delay_s"]
                    + f["motor_time_constant_s"]),
}
_DERIVED_FROM = {"lag_total_s": ("setpoint_delay_s", "telemetry_delay_s",
                                 "motor_time_constant_s")}


def _value(r: dict, name: str):
    if name in DERIVED:
        return DERIVED[name][2](r["factors"])
    return r["factors"].get(name)


def _unit(name: str) -> str:
    return DERIVED[name][0] if name in DERIVED else FACTORS[name].unit


def ranked_factors(spec: CampaignSpec) -> list[str]:
    """The randomized factors, plus each derived quantity one of whose parts varies."""
    rand = spec.randomized()
    return rand + [d for d, parts in _DERIVED_FROM.items() if set(parts) & set(rand)]


def _numeric(v):
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float):
        return float(v)
    return math.nan


def factor_ranking(recs: list[dict], factors: list[str]) -> list[dict]:
    """Spearman rho of each factor against the run's mean error, strongest first."""
    y = [r.get("mean_error_m") if r.get("mean_error_m") is not None else math.nan
         for r in recs]
    out = []
    for f in factors:
        x = [_numeric(_value(r, f)) for r in recs]
        rho, p = spearman(x, y)
        if math.isfinite(rho):
            out.append({"factor": f, "rho": rho, "p": p, "n": len(recs)})
    out.sort(key=lambda d: -abs(d["rho"]))
    return out


def _groups(recs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    g: dict[tuple[str, str], list[dict]] = {}
    for r in recs:
        g.setdefault((r["mission"], r["controller"]), []).append(r)
    return g


def summarize(spec: CampaignSpec, recs: list[dict]) -> dict:
    """Per (mission, controller): statistics and the factor ranking."""
    rand = ranked_factors(spec)
    out = {"name": spec.name, "seed": spec.seed, "runs": len(recs), "groups": []}
    for (mission, ctl), rs in sorted(_groups(recs).items(),
                                     key=lambda kv: (kv[0][0], _order(spec, kv[0][1]))):
        ok = [r for r in rs if r.get("error") is None]
        axes = {a: _stats([r["mean_abs_error_m"][i] for r in ok])
                for i, a in enumerate("xyz")}
        rob = [r.get("robustness_error_m") for r in ok]
        rob_ok = [v for v in rob if v is not None and math.isfinite(v)]
        out["groups"].append({
            "mission": mission, "controller": ctl, "runs": len(rs),
            "errors": len(rs) - len(ok),
            "mean_error_axes_m": axes,
            "mean_error_m": _stats([r["mean_error_m"] for r in ok]),
            "max_error_m": _stats([r["max_error_m"] for r in ok]),
            "convergence_time_s": _stats([r["convergence_time_s"] for r in ok]),
            "failsafes": int(sum(r.get("failsafes", 0) for r in ok)),
            "runs_with_invalid_setpoints": int(sum(1 for r in ok
                                                   if r.get("invalid_setpoints", 0) > 0)),
            "diverged": int(sum(1 for r in rs if r.get("diverged"))),
            "divergence_rate": float(np.mean([bool(r.get("diverged")) for r in rs])),
            "robustness_error_m": _stats(rob),
            "robust_fraction": (float(np.mean([v < spec.robust_threshold_m
                                               for v in rob_ok])) if rob_ok else None),
            "cpu_s": _stats([r.get("cpu_s") for r in rs]),
            "factors": factor_ranking(ok, rand),
        })
    return out


def _order(spec: CampaignSpec, label: str) -> int:
    labels = [c.label for c in spec.controllers]
    return labels.index(label) if label in labels else len(labels)


# --------------------------------------------------------------------------- figures
def figures(spec: CampaignSpec, recs: list[dict], summary: dict, out_dir: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    made = []
    missions = sorted({r["mission"] for r in recs})
    labels = [c.label for c in spec.controllers]
    for mission in missions:
        rs = [r for r in recs if r["mission"] == mission and r.get("mean_error_m") is not None]
        if not rs:
            continue
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for lab in labels:
            v = np.sort([1e3 * r["mean_error_m"] for r in rs if r["controller"] == lab])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post",
                        label=f"{lab} (n={v.size})")
        ax.set_xscale("log")
        ax.set_xlabel("per-run mean error, worst axis (mm)")
        ax.set_ylabel("fraction of runs")
        ax.set_title(f"{spec.name}: error CDF, {mission}")
        ax.axhline(0.95, color="0.6", lw=0.8, ls="--")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"error_cdf_{mission}.png"
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        made.append(name)
        # error against the top factors (by the strongest |rho| over the controllers)
        best: dict[str, float] = {}
        for g in summary["groups"]:
            if g["mission"] != mission:
                continue
            for f in g["factors"]:
                best[f["factor"]] = max(best.get(f["factor"], 0.0), abs(f["rho"]))
        top = sorted(best, key=lambda k: -best[k])[:4]
        if not top:
            continue
        fig, axs = plt.subplots(1, len(top), figsize=(3.6 * len(top), 3.6), squeeze=False)
        for ax, fac in zip(axs[0], top, strict=True):
            for lab in labels:
                pts = [(_numeric(_value(r, fac)), 1e3 * r["mean_error_m"]) for r in rs
                       if r["controller"] == lab]
                if pts:
                    x, y = zip(*pts, strict=True)
                    ax.scatter(x, y, s=8, alpha=0.6, label=lab)
            ax.set_yscale("log")
            ax.set_xlabel(f"{fac} ({_unit(fac)})")
            ax.set_title(f"max |rho| {best[fac]:.2f}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
        axs[0][0].set_ylabel("mean error, worst axis (mm)")
        axs[0][0].legend(fontsize=7)
        fig.suptitle(f"{spec.name}: error against the top factors, {mission}", fontsize=10)
        fig.tight_layout()
        name = f"factors_{mission}.png"
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        made.append(name)
    return made


# --------------------------------------------------------------------------- report
def _mm(v) -> str:
    return "-" if v is None else f"{1e3 * v:.2f}"


def table(summary: dict) -> str:
    """The markdown table of a campaign (one row per mission and controller)."""
    rows = ["| mission | controller | runs | mean err x/y/z median (mm) | worst-axis mean err "
            "mean / median / p95 / max (mm) | max err median / p95 (mm) | conv. time median "
            "/ p95 (s) | diverged | failsafes | robustness median / p95 (mm), robust < 1 mm |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for g in summary["groups"]:
        ax = g["mean_error_axes_m"]
        me, mx, ct, rb = g["mean_error_m"], g["max_error_m"], g["convergence_time_s"], \
            g["robustness_error_m"]
        rf = "-" if g["robust_fraction"] is None else f"{100 * g['robust_fraction']:.0f} %"
        ctm = "-" if ct["median"] is None else f"{ct['median']:.2f} / {ct['p95']:.2f}"
        rows.append(
            f"| {g['mission']} | {g['controller']} | {g['runs']} | "
            f"{_mm(ax['x']['median'])} / {_mm(ax['y']['median'])} / {_mm(ax['z']['median'])} | "
            f"{_mm(me['mean'])} / {_mm(me['median'])} / {_mm(me['p95'])} / {_mm(me['max'])} | "
            f"{_mm(mx['median'])} / {_mm(mx['p95'])} | {ctm} | "
            f"{g['diverged']} ({100 * g['divergence_rate']:.1f} %) | {g['failsafes']} | "
            f"{_mm(rb['median'])} / {_mm(rb['p95'])}, {rf} |")
    return "\n".join(rows)


def factor_table(summary: dict, top: int = 5) -> str:
    rows = ["| mission | controller | top factors: Spearman rho (p) |", "|---|---|---|"]
    for g in summary["groups"]:
        fs = ", ".join(f"{f['factor']} {f['rho']:+.2f} ({_p(f['p'])})"
                       for f in g["factors"][:top]) or "-"
        rows.append(f"| {g['mission']} | {g['controller']} | {fs} |")
    return "\n".join(rows)


def _p(p: float) -> str:
    return "p<1e-4" if p < 1e-4 else f"p={p:.2g}"


def write_report(spec: CampaignSpec, recs: list[dict], out_dir: str | Path,
                 *, with_figures: bool = True) -> dict:
    """summary.json, figures and report.md in ``out_dir``; returns the summary."""
    from uam_offboard.campaign.adapter import LOOP_DESCRIPTION
    out = Path(out_dir)
    summary = summarize(spec, recs)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    figs = figures(spec, recs, summary, out) if with_figures else []
    lines = [f"# Campaign `{spec.name}`", "",
             f"Spec `{spec.file}`, seed {spec.seed}, {len(recs)} flights "
             f"({len({r['k'] for r in recs})} draws x {len(spec.missions)} missions x "
             f"{len(spec.controllers)} controllers).", "",
             f"Loop: {LOOP_DESCRIPTION}.", "",
             "Randomized factors: " + (", ".join(
                 f"`{n}` {spec.factors[n].describe()}" for n in spec.randomized()) or "none")
             + ".", "",
             "Fixed factors (not the default): " + (", ".join(
                 f"`{n}` = {d.value!r}" for n, d in spec.factors.items()
                 if d.dist == "fixed") or "none") + ".", "",
             "## Results", "", table(summary), "",
             "Diverged: tracking not completed, a non-finite error, |e_i| > "
             f"{spec.divergence_max_error_m:g} m, or the flight raised. Robustness: the "
             "paper's Section 5 metric against each draw's undisturbed twin.", "",
             "## Which factors drive the error", "", factor_table(summary), ""]
    for f in figs:
        lines += [f"![{f}]({f})", ""]
    (out / "report.md").write_text("\n".join(lines))
    return summary
