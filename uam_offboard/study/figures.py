"""PNG figures like the paper's Figures 3-11, from the study's decimated traces."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uam_offboard.control.config import CONTROLLERS

COLORS = {"cngftsm": "tab:red", "ngftsm": "tab:blue", "sm": "tab:green", "smpid": "tab:orange"}
AX_NAMES = ("x", "y", "z")
ATT_NAMES = ("roll", "pitch", "yaw")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _time(r) -> np.ndarray:
    return np.arange(r.err.shape[0]) * 0.01 + 0.001


def write_figures(results, out: Path) -> list[Path]:
    plt = _plt()
    files: list[Path] = []
    groups: dict = {}
    for r in results:
        groups.setdefault((r.task.variant, r.task.scenario), []).append(r)
    for (variant, scen), rs in groups.items():
        stem = f"{variant}_{scen}"
        panels = (
            ("position_error", lambda r: r.err[:, 0:3], [f"e_{a} (m)" for a in AX_NAMES],
             f"Position error - {scen}, {variant} actuation (paper Fig. 3/5/8)", True),
            ("attitude_error", lambda r: np.degrees(r.err[:, 3:6]),
             [f"{a} error (deg)" for a in ATT_NAMES],
             f"Euler-angle tracking error - {scen}, {variant} (paper Fig. 4/6/9)", False),
            ("robustness", lambda r: r.err_nodist - r.err[:, 0:3], [f"d{a} (m)" for a in AX_NAMES],
             f"Disturbed minus undisturbed position - {scen}, {variant} (Fig. 7/10)", False),
        )
        for name, series, ylabels, title, clip in panels:
            files.append(_three_axes(plt, rs, series, ylabels, title, clip,
                                     out / f"{stem}_{name}.png"))
        # 3-D trajectory (Figures 5d, 8d)
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        ref = rs[0].trace
        ax.plot(ref[:, 4], ref[:, 5], ref[:, 6], "k--", lw=1.2, label="desired")
        for r in rs:
            tr = r.trace
            ax.plot(tr[:, 1], tr[:, 2], tr[:, 3], color=COLORS[r.task.controller], lw=0.9,
                    label=r.task.controller.upper())
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(fontsize=7)
        ax.set_title(f"Desired vs actual - {scen}, {variant}")
        files.append(_save(fig, out / f"{stem}_trajectory3d.png", plt))
    # radar chart (Figure 11), one per variant
    by_variant: dict = {}
    for r in results:
        by_variant.setdefault(r.task.variant, []).append(r)
    for variant, rs in by_variant.items():
        files.append(_radar(plt, rs, out / f"{variant}_radar.png", variant))
    files += _term_shares(plt, results, out)
    return files


def _term_shares(plt, results, out: Path) -> list[Path]:
    """Issue 15 item 3: the share of NGFTSM's fast-terminal (Lambda H) and global (Gamma
    Theta) parts in the position law's effort over time, one figure per variant."""
    from uam_offboard.control.config import default_config
    from uam_offboard.study.metrics import ngftsm_term_shares

    files = []
    by_variant: dict = {}
    for r in results:
        if r.task.controller == "ngftsm":
            by_variant.setdefault(r.task.variant, []).append(r)
    for variant, rs in by_variant.items():
        fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for r in rs:
            pg = r.task.options.config_for(default_config("ngftsm", variant)).position
            sh = ngftsm_term_shares(r.trace[:, 22:25], r.trace[:, 25:28], pg.alpha,
                                    [1.0 / b for b in pg.beta], pg.lam, pg.mu / pg.nu, pg.k)
            t = r.trace[:, 0]
            axs[0].semilogy(t, np.maximum(sh["terminal"], 1e-9), lw=0.9,
                            label=f"{r.task.scenario} (mean {sh['terminal_mean']:.1e})")
            axs[1].plot(t, sh["global"], lw=0.9, label=r.task.scenario)
        beta = r.task.options.config_for(default_config("ngftsm", variant)).position.beta[0]
        axs[0].set_ylabel("fast-terminal share")
        axs[0].set_title(f"NGFTSM position law, {variant} (beta = {beta:g}): share in the effort of\n"
                         "the fast-terminal part |Lambda (dH + lambda H)| (top) and the global "
                         "part |Gamma (dTheta + lambda Theta)| (bottom)", fontsize=9)
        axs[1].set_ylabel("global (Gamma) share")
        axs[1].set_xlabel("t (s)")
        for ax in axs:
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
        files.append(_save(fig, out / f"{variant}_ngftsm_term_shares.png", plt))
    return files


def _three_axes(plt, rs, series, ylabels, title, clip, path: Path) -> Path:
    """One figure, three stacked axes, one line per controller."""
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    data = {r.task.controller: series(r) for r in rs}
    for r in rs:
        t = _time(r)
        for i in range(3):
            axs[i].plot(t, data[r.task.controller][:, i], color=COLORS[r.task.controller],
                        lw=0.9, label=r.task.controller.upper())
    for i in range(3):
        axs[i].set_ylabel(ylabels[i])
        axs[i].grid(alpha=0.3)
        if clip:  # the square's 5 m steps would hide the steady errors (the paper clips too)
            axs[i].set_ylim(*_robust_ylim([d[:, i] for d in data.values()]))
    axs[0].legend(ncol=4, fontsize=8)
    axs[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    return _save(fig, path, plt)


def _robust_ylim(series):
    v = np.concatenate([np.abs(s[len(s) // 30:]) for s in series])
    hi = float(np.percentile(v, 99.5)) * 1.3 or 1e-3
    return -hi, hi


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _radar(plt, rs, path: Path, variant: str) -> Path:
    """Scores per (metric, scenario), 1 = best controller, outer = better (as Fig. 11)."""
    keys = [("convergence_time_s", "conv"), ("steady_state_error_m", "acc"),
            ("robustness_error_m", "rob")]
    scen = sorted({r.task.scenario for r in rs}, key=["hover", "square", "spiral"].index)
    labels, scores = [], {c: [] for c in CONTROLLERS}
    for k, short in keys:
        for s in scen:
            vals = {r.task.controller: r.metrics[k] for r in rs if r.task.scenario == s}
            best = min(v for v in vals.values() if np.isfinite(v))
            labels.append(f"{short}:{s}")
            for c in CONTROLLERS:
                v = vals.get(c, np.nan)
                scores[c].append(float(best / v) if v > 0 and np.isfinite(v) else 1.0)
    ang = np.linspace(0, 2 * np.pi, len(labels), endpoint=False)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="polar")
    for c in CONTROLLERS:
        v = np.array(scores[c] + scores[c][:1])
        ax.plot(np.append(ang, ang[0]), np.log10(np.clip(v, 1e-4, 1)) + 4, color=COLORS[c],
                label=c.upper())
    ax.set_xticks(ang)
    ax.set_xticklabels(labels, fontsize=7)
    ax.set_yticks([0, 1, 2, 3, 4])
    ax.set_yticklabels(["1e-4", "1e-3", "1e-2", "0.1", "best"], fontsize=7)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"Comparison of the four controllers - {variant} (paper Fig. 11)\n"
                 "score = best / value, log scale, outer is better", fontsize=9)
    return _save(fig, path, plt)
