"""The metrics of the paper's Section 4, defined precisely (docs/reproduce.md repeats this).

Per axis i in (x, y, z) and per set-point segment [t0, t1) (the square has six, hover and
spiral one), on the 1 kHz position error e_i(t) = p_d,i(t) - p_i(t):

- **settling window** W = [t0, min(t1, next switch of the Eq. 39-40 disturbance after t0));
  the square's segments are their own windows, hover and spiral use [0, 10) s.
- **convergence time** ("the time to reach the steady-state error", Section 5). Around the
  steady state e_ss = median of e_i over the last 20 % of W, the band is max(5 % of the peak
  |e_i - e_ss| in W, 0.1 mm, the p95 - p5 spread of that tail, so that a steady state that
  oscillates with the disturbance or the arm swing counts as settled). Default ``reach``:
  T_i = first instant after the peak |e_i - e_ss| at which the error is within the band -
  how a reader takes the time off the paper's Figures 3, 5 and 8, where a curve that has
  come down to its steady level has converged even if it later wanders within a few band
  widths. ``settle`` (option): T_i = last instant in W with |e_i - e_ss| > band. Relative to
  t0, averaged over axes and segments: ``convergence_time_s``.
- **steady-state error**: mean |e_i(t)| over t in [t0 + max(T_settle, 1 s), t1) of every
  segment (the transient excluded for good - the ``settle`` time whatever the convergence
  reading - and at least 1 s). Averaged over axes: ``steady_state_error_m``.
- **robustness error**: mean |p_i,disturbed(t) - p_i,undisturbed(t)| over the whole run,
  the same controller in both. Averaged over axes: ``robustness_error_m``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["AXES", "segment_metrics", "run_metrics", "robustness", "ngftsm_term_shares"]

AXES = ("x", "y", "z")
DISTURBANCE_SWITCHES_S = (10.0, 20.0, 30.0)
SETTLE_FRACTION = 0.05
BAND_FLOOR_M = 1e-4
TAIL_FRACTION = 0.2
MIN_TRANSIENT_S = 1.0


def settling_window(t0: float, t1: float) -> tuple[float, float]:
    nxt = min([s for s in DISTURBANCE_SWITCHES_S if s > t0 + 1e-9] + [t1])
    return t0, min(t1, nxt)


def segment_metrics(e: np.ndarray, dt: float, t0: float, t1: float, metric: str = "reach"):
    """(convergence time, steady-state samples |e|, band) of one axis over one segment;
    ``metric`` ``settle`` (last exit from the band) or ``reach`` (first entry after the peak)."""
    w0, w1 = settling_window(t0, t1)
    i0, i1 = int(round(w0 / dt)), int(round(w1 / dt))
    win = e[i0:i1]
    n = win.shape[0]
    tail = win[int(n * (1.0 - TAIL_FRACTION)):]
    e_ss = float(np.median(tail))
    spread = float(np.percentile(tail, 95) - np.percentile(tail, 5))  # oscillating steady state
    dev = np.abs(win - e_ss)
    band = max(SETTLE_FRACTION * float(dev.max()), BAND_FLOOR_M, spread)
    out = np.nonzero(dev > band)[0]
    settle = 0.0 if out.size == 0 else (out[-1] + 1) * dt
    if metric == "reach":
        k = int(np.argmax(dev))
        inside = np.nonzero(dev[k:] <= band)[0]
        conv = 0.0 if dev[k] <= band else ((k + inside[0]) * dt if inside.size else n * dt)
    elif metric == "settle":
        conv = settle
    else:
        raise ValueError(f"metric: expected settle|reach, got {metric!r}")
    # the steady state starts when the transient is over for good (the settle time), whatever
    # the convergence reading, so that Table 4 does not depend on it
    start = int(round((t0 + max(settle, MIN_TRANSIENT_S)) / dt))
    return conv, np.abs(e[start:int(round(t1 / dt))]), band


def run_metrics(err_pos: np.ndarray, dt: float, segments, metric: str = "reach") -> dict:
    """Per-axis and averaged convergence time and steady-state error of one run."""
    per_axis = {}
    for a, name in enumerate(AXES):
        convs, samples = [], []
        for t0, t1 in segments:
            c, ss, _ = segment_metrics(err_pos[:, a], dt, t0, t1, metric)
            convs.append(c)
            samples.append(ss)
        allss = np.concatenate(samples) if samples else np.zeros(0)
        per_axis[name] = {
            "convergence_time_s": float(np.mean(convs)),
            "convergence_times_s": [float(c) for c in convs],
            "steady_state_error_m": float(np.mean(allss)) if allss.size else float("nan"),
            "max_abs_error_m": float(np.max(np.abs(err_pos[:, a]))),
        }
    return {
        "convergence_time_s": float(np.mean([per_axis[a]["convergence_time_s"] for a in AXES])),
        "steady_state_error_m": float(np.mean([per_axis[a]["steady_state_error_m"] for a in AXES])),
        "per_axis": per_axis,
    }


def robustness(err_dist: np.ndarray, err_nodist: np.ndarray) -> tuple[float, dict]:
    """Mean |p_dist - p_nodist| per axis over the run (errors share p_d, so this is
    mean |e_nodist - e_dist|)."""
    d = np.abs(err_dist[:, 0:3] - err_nodist[:, 0:3]).mean(axis=0)
    return float(d.mean()), {a: float(d[i]) for i, a in enumerate(AXES)}


def ngftsm_term_shares(e: np.ndarray, ed: np.ndarray, alpha, inv_beta, lam, munu: float,
                       k: int = 1) -> dict:
    """Share of each part of the NGFTSM position law (Eq. 17-18, without the switching term
    and the feed-forward) in its effort, per sample and axis:

        u = Gamma dTheta + Lambda dH + lambda s,  s = edot + Gamma Theta + Lambda H
          = [edot (1 + ...)]  +  Gamma (dTheta + lambda Theta)  +  Lambda (dH + lambda H)

    Returns the time series (n,) of the fast-terminal share |Lambda (dH + lambda H)| / sum of
    the three magnitudes (averaged over axes) and its mean and peak; ``global`` is the
    same for the Gamma (Theta) part, ``damping`` for lambda edot."""
    e = np.asarray(e, float)
    ed = np.asarray(ed, float)
    a = np.asarray(alpha, float)
    ib = np.asarray(inv_beta, float)
    lm = np.asarray(lam, float)
    theta = e ** k
    dtheta = k * e ** (k - 1) * ed if k > 1 else ed
    H = np.abs(e) ** munu * np.sign(e)
    dH = munu * np.abs(e) ** (munu - 1.0) * ed
    glob = np.abs(a * (dtheta + lm * theta))
    term = np.abs(ib * (dH + lm * H))
    damp = np.abs(lm * ed)
    tot = glob + term + damp
    with np.errstate(invalid="ignore", divide="ignore"):
        sh_t = np.where(tot > 0, term / tot, 0.0).mean(axis=1)
        sh_g = np.where(tot > 0, glob / tot, 0.0).mean(axis=1)
    return {"terminal": sh_t, "global": sh_g, "terminal_mean": float(sh_t.mean()),
            "terminal_max": float(sh_t.max()), "global_mean": float(sh_g.mean())}
