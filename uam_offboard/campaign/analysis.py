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
- p95 with a confidence interval: the percentile bootstrap (Efron & Tibshirani 1993,
  ch. 13) over the runs, ``BOOT_N`` resamples, seeded from the campaign seed so a report is
  reproducible. ``p95`` and ``p95_ci_m`` are over the completed runs (as the table's other
  statistics); ``p95_all_m`` counts a diverged run as infinitely bad (a controller that
  diverges in more than 5 % of the draws has no finite p95), the fair basis to rank
  controllers by.
- paired comparison (``summary["paired"]``): every controller against the spec's first
  one on the same draws k (the campaign flies every controller on every draw): the
  difference of ``p95_all`` and its bootstrap interval, resampling the draws (both
  controllers' runs of a draw together), and the fraction of resamples in which the first
  controller's p95 is the lower (ties, e.g. both infinite, count half).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from uam_offboard.campaign.spec import FACTORS, CampaignSpec

__all__ = ["summarize", "spearman", "factor_ranking", "write_report", "figures",
           "quantile", "bootstrap_quantile_ci", "paired_quantile_difference",
           "comparison_table", "cdf_points", "BOOT_N"]

#: bootstrap resamples of the p95 intervals
BOOT_N = 2000
#: two-sided level of the bootstrap intervals
BOOT_LEVEL = 0.95


def _stats(x) -> dict:
    a = np.asarray([v for v in x if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _quantile_sorted(v: np.ndarray, q: float) -> np.ndarray:
    """Quantile q of each row of the row-sorted ``v`` (numpy's default 'linear' method),
    where +-inf may occur: between a finite and an infinite neighbour the quantile is the
    infinite one (a linear interpolation towards infinity)."""
    n = v.shape[-1]
    pos = q * (n - 1)
    i = int(math.floor(pos))
    frac = pos - i
    a = v[..., i]
    b = v[..., min(i + 1, n - 1)]
    if frac == 0.0:
        return a
    with np.errstate(invalid="ignore"):
        lerp = a + frac * (b - a)
    return np.where(a == b, a, np.where(~np.isfinite(a), a, np.where(~np.isfinite(b), b,
                                                                     lerp)))


def quantile(x, q: float = 0.95) -> float:
    """Quantile q of ``x`` (numpy's 'linear' definition) that accepts +inf for a diverged
    run; nan when ``x`` is empty."""
    a = np.sort(np.asarray(x, dtype=float))
    if a.size == 0:
        return math.nan
    if np.isnan(a).any():
        raise ValueError("quantile: nan in the values (a diverged run is +inf, not nan)")
    return float(_quantile_sorted(a, q))


def bootstrap_quantile_ci(x, q: float = 0.95, *, n_boot: int = BOOT_N,
                          level: float = BOOT_LEVEL, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the quantile q of ``x`` (+inf allowed): resample the
    values with replacement ``n_boot`` times, take each resample's quantile, and return the
    (1 - level) / 2 and (1 + level) / 2 quantiles of those. (nan, nan) for fewer than 2
    values."""
    a = np.asarray(x, dtype=float)
    if a.size < 2:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(n_boot, a.size))
    qs = np.sort(_quantile_sorted(np.sort(a[idx], axis=1), q))
    lo = (1.0 - level) / 2.0
    return float(_quantile_sorted(qs, lo)), float(_quantile_sorted(qs, 1.0 - lo))


def paired_quantile_difference(a, b, q: float = 0.95, *, n_boot: int = BOOT_N,
                               level: float = BOOT_LEVEL, seed: int = 0) -> dict:
    """Paired comparison of two controllers flown on the same draws: ``a[i]`` and ``b[i]``
    are the errors of draw i (+inf: diverged). Returns the quantiles, their difference
    ``a - b``, its percentile-bootstrap interval (the draws resampled, a pair kept
    together) and ``p_a_lower``, the fraction of resamples whose quantile of a is below b's
    (equal, e.g. both infinite: half)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError("paired_quantile_difference: a and b must pair up draw for draw")
    out = {"n": int(a.size), "q_a": quantile(a, q), "q_b": quantile(b, q)}
    with np.errstate(invalid="ignore"):
        out["diff"] = out["q_a"] - out["q_b"]
    if a.size < 2:
        out.update(ci=(math.nan, math.nan), p_a_lower=math.nan)
        return out
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(n_boot, a.size))
    qa = _quantile_sorted(np.sort(a[idx], axis=1), q)
    qb = _quantile_sorted(np.sort(b[idx], axis=1), q)
    with np.errstate(invalid="ignore"):
        d = qa - qb
    both_inf = np.isinf(qa) & np.isinf(qb) & (qa == qb)
    d = np.where(both_inf, 0.0, d)
    lo = (1.0 - level) / 2.0
    ds = np.sort(d)
    out["ci"] = (float(_quantile_sorted(ds, lo)), float(_quantile_sorted(ds, 1.0 - lo)))
    out["p_a_lower"] = float(np.mean(np.where(qa < qb, 1.0, np.where(qa == qb, 0.5, 0.0))))
    return out


def _err_or_inf(r: dict) -> float:
    """A run's worst-axis mean error for ranking: +inf when it diverged."""
    v = r.get("mean_error_m")
    if r.get("diverged") or r.get("error") is not None or v is None or not math.isfinite(v):
        return math.inf
    return float(v)


def _jf(x: float):
    """A number for JSON (which has no infinity): a float, "inf" / "-inf" for an infinite
    one (a p95 with more than 5 % of the runs diverged), None for nan (no data)."""
    if x is None or math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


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
    out = {"name": spec.name, "seed": spec.seed, "runs": len(recs), "groups": [],
           "paired": [], "bootstrap": {"n": BOOT_N, "level": BOOT_LEVEL}}
    groups = _groups(recs)
    for (mission, ctl), rs in sorted(groups.items(),
                                     key=lambda kv: (kv[0][0], _order(spec, kv[0][1]))):
        ok = [r for r in rs if r.get("error") is None]
        axes = {a: _stats([r["mean_abs_error_m"][i] for r in ok])
                for i, a in enumerate("xyz")}
        rob = [r.get("robustness_error_m") for r in ok]
        rob_ok = [v for v in rob if v is not None and math.isfinite(v)]
        me = _stats([r["mean_error_m"] for r in ok])
        done = [r["mean_error_m"] for r in ok if r.get("mean_error_m") is not None
                and math.isfinite(r["mean_error_m"])]
        seed = _boot_seed(spec, mission, ctl)
        me["p95_ci"] = [_jf(v) for v in bootstrap_quantile_ci(done, seed=seed)]
        every = [_err_or_inf(r) for r in rs]
        out["groups"].append({
            "mission": mission, "controller": ctl, "runs": len(rs),
            "errors": len(rs) - len(ok),
            "mean_error_axes_m": axes,
            "mean_error_m": me,
            "p95_all_m": _jf(quantile(every)) if every else None,
            "p95_all_ci_m": [_jf(v) for v in bootstrap_quantile_ci(every, seed=seed)],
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
    out["paired"] = _paired(spec, groups)
    return out


def _boot_seed(spec: CampaignSpec, *parts: str) -> list[int]:
    import zlib
    return [int(spec.seed) & 0xFFFFFFFF] + [zlib.crc32(p.encode()) for p in parts]


def _paired(spec: CampaignSpec, groups: dict) -> list[dict]:
    """Each controller against the spec's first on the draws both flew (see the module doc)."""
    labels = [c.label for c in spec.controllers]
    if not labels:
        return []
    ref = labels[0]
    out = []
    for mission in sorted({m for m, _ in groups}):
        if (mission, ref) not in groups:
            continue
        a_by_k = {r["k"]: _err_or_inf(r) for r in groups[(mission, ref)]}
        for lab in labels[1:]:
            if (mission, lab) not in groups:
                continue
            b_by_k = {r["k"]: _err_or_inf(r) for r in groups[(mission, lab)]}
            ks = sorted(set(a_by_k) & set(b_by_k))
            d = paired_quantile_difference([a_by_k[k] for k in ks], [b_by_k[k] for k in ks],
                                           seed=_boot_seed(spec, mission, ref, lab))
            out.append({"mission": mission, "a": ref, "b": lab, "n_pairs": d["n"],
                        "p95_a_m": _jf(d["q_a"]), "p95_b_m": _jf(d["q_b"]),
                        "diff_m": _jf(d["diff"]), "diff_ci_m": [_jf(v) for v in d["ci"]],
                        "p_a_lower": _jf(d["p_a_lower"])})
    return out


def _order(spec: CampaignSpec, label: str) -> int:
    labels = [c.label for c in spec.controllers]
    return labels.index(label) if label in labels else len(labels)


# --------------------------------------------------------------------------- figures
def cdf_points(recs: list[dict], mission: str, label: str):
    """The error CDF of one cell over *all* its runs: (sorted errors of the completed runs
    in mm, fraction of all runs at or below each, runs, diverged runs). A diverged run has
    no error and never arrives, so the curve tops out at 1 - the divergence rate (a CDF of
    the completed runs alone would hide the divergences)."""
    rs = [r for r in recs if r["mission"] == mission and r["controller"] == label]
    v = np.sort([1e3 * r["mean_error_m"] for r in rs if not r.get("diverged")
                 and r.get("error") is None and r.get("mean_error_m") is not None
                 and math.isfinite(r["mean_error_m"])])
    n = len(rs)
    n_div = sum(1 for r in rs if r.get("diverged") or r.get("error") is not None
                or r.get("mean_error_m") is None)
    return v, (np.arange(1, v.size + 1) / n if n else np.zeros(0)), n, n_div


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
            v, frac, n, n_div = cdf_points(recs, mission, lab)
            if v.size:
                ax.step(v, frac, where="post",
                        label=f"{lab} (n={n}" + (f", {n_div} diverged)" if n_div else ")"))
        ax.set_xscale("log")
        ax.set_xlabel("per-run mean error, worst axis (mm)")
        ax.set_ylabel("fraction of all runs (a diverged run never arrives)")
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


def _mmv(v) -> str:
    """mm of a summary number that may be "inf"/"-inf" (see _jf) or None."""
    if isinstance(v, str):
        return "inf" if v == "inf" else "-inf"
    return _mm(v)


def _ci(pair) -> str:
    return "-" if not pair or pair[0] is None else f"[{_mmv(pair[0])}, {_mmv(pair[1])}]"


def comparison_table(summary: dict) -> str:
    """p95 of the worst-axis mean error with its bootstrap interval, per mission and
    controller, and each controller against the first on the same draws (see the module
    doc)."""
    lv = 100 * summary.get("bootstrap", {}).get("level", BOOT_LEVEL)
    pairs = {(p["mission"], p["b"]): p for p in summary.get("paired", [])}
    rows = [f"| mission | controller | runs | diverged | p95, completed runs [{lv:.0f} % CI] "
            f"(mm) | p95, diverged = inf [{lv:.0f} % CI] (mm) | first controller's p95 "
            f"minus this one's [{lv:.0f} % CI] (mm), P(first lower) |",
            "|---|---|---|---|---|---|---|"]
    for g in summary["groups"]:
        me = g["mean_error_m"]
        p = pairs.get((g["mission"], g["controller"]))
        if p is None:
            vs = "-"
        elif p["p95_a_m"] == "inf" and p["p95_b_m"] == "inf":
            vs = "both inf"          # both diverge in more than 5 % of the draws
        elif p["p_a_lower"] is None:
            vs = _mmv(p["diff_m"])
        else:
            vs = f"{_mmv(p['diff_m'])} {_ci(p['diff_ci_m'])}, {p['p_a_lower']:.2f}"
        rows.append(f"| {g['mission']} | {g['controller']} | {g['runs']} | {g['diverged']} | "
                    f"{_mm(me['p95'])} {_ci(me.get('p95_ci'))} | "
                    f"{_mmv(g.get('p95_all_m'))} {_ci(g.get('p95_all_ci_m'))} | {vs} |")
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
             "## p95 with bootstrap intervals, paired against the first controller", "",
             comparison_table(summary), "",
             f"Percentile bootstrap, {BOOT_N} resamples; pairs are the same draw k "
             "flown by both controllers.", "",
             "## Which factors drive the error", "", factor_table(summary), ""]
    for f in figs:
        lines += [f"![{f}]({f})", ""]
    (out / "report.md").write_text("\n".join(lines))
    return summary
