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
- **steady-state error**: mean |e_i(t)| over t in [t0 + max(T_open, 1 s), t1) of every
  segment, averaged over axes: ``steady_state_error_m``. Where the window opens, T_open, is
  a reading of the paper (``ss_window``; both are always computed, key
  ``steady_state_error_by_window_m``):
  ``arrival`` (default): the error has arrived at its steady level - the first instant at
  or after T_settle at which |e_i - e_ss| is within the steady state's own band
  max(0.1 mm, the tail's p95 - p5 spread), i.e. the same band without the 5 %-of-peak
  term (T_settle if it never gets there inside W). Everything after the arrival counts:
  an overshoot, a wobble, the disturbance's effect. This is how Table 4 reads: the square
  (5 m steps) scores the hover's numbers for all four controllers (docs/reproduce.md).
  ``settle``: T_open = T_settle, the last exit from the convergence band (5 % of the peak:
  0.25 m of a 5 m step, so the last 0.25 m of braking is inside the window).
  Either way T_open does not depend on the convergence reading (``metric``).
- **robustness error**: mean |p_i,disturbed(t) - p_i,undisturbed(t)| over the whole run,
  the same controller in both. Averaged over axes: ``robustness_error_m``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AXES", "SS_WINDOWS", "DEFAULT_SS_WINDOW", "segment_metrics", "window_opens", "run_metrics", "robustness", "ngftsm_term_shares",
           "time_optimal_step_errors", "step_floor_m"]

AXES = ("x", "y", "z")
DISTURBANCE_SWITCHES_S = (10.0, 20.0, 30.0)
SETTLE_FRACTION = 0.05
BAND_FLOOR_M = 1e-4
TAIL_FRACTION = 0.2
MIN_TRANSIENT_S = 1.0
SS_WINDOWS = ("arrival", "settle")   # where the steady-state window opens; first = default
DEFAULT_SS_WINDOW = SS_WINDOWS[0]


def settling_window(t0: float, t1: float) -> tuple[float, float]:
    nxt = min([s for s in DISTURBANCE_SWITCHES_S if s > t0 + 1e-9] + [t1])
    return t0, min(t1, nxt)


def _bands(e: np.ndarray, dt: float, t0: float, t1: float):
    """(window samples, e_ss, |e - e_ss|, convergence band, steady band) of one segment."""
    w0, w1 = settling_window(t0, t1)
    i0, i1 = int(round(w0 / dt)), int(round(w1 / dt))
    win = e[i0:i1]
    n = win.shape[0]
    tail = win[int(n * (1.0 - TAIL_FRACTION)):]
    e_ss = float(np.median(tail))
    spread = float(np.percentile(tail, 95) - np.percentile(tail, 5))  # oscillating steady state
    dev = np.abs(win - e_ss)
    steady_band = max(BAND_FLOOR_M, spread)
    band = max(SETTLE_FRACTION * float(dev.max()), steady_band)
    return win, e_ss, dev, band, steady_band


def _settle_index(dev: np.ndarray, band: float) -> int:
    """Samples before the last exit from the band (0 if never outside)."""
    out = np.nonzero(dev > band)[0]
    return 0 if out.size == 0 else int(out[-1] + 1)


def window_opens(dev: np.ndarray, dt: float, band: float, steady_band: float,
                 ss_window: str = DEFAULT_SS_WINDOW) -> float:
    """T_open relative to the segment's start, before the 1 s minimum (module docstring):
    ``settle`` the last exit from ``band``; ``arrival`` the first entry into ``steady_band``
    at or after it (the settle time if there is none)."""
    k = _settle_index(dev, band)
    if ss_window == "settle":
        return k * dt
    if ss_window == "arrival":
        inside = np.nonzero(dev[k:] <= steady_band)[0]
        return (k + int(inside[0])) * dt if inside.size else k * dt
    raise ValueError(f"ss_window: expected {'|'.join(SS_WINDOWS)}, got {ss_window!r}")


def _segment(e: np.ndarray, dt: float, t0: float, t1: float, metric: str, windows):
    """(convergence time, {reading: steady-state samples |e|}, band) of one axis, one segment."""
    win, e_ss, dev, band, steady_band = _bands(e, dt, t0, t1)
    n = win.shape[0]
    if metric == "reach":
        k = int(np.argmax(dev))
        inside = np.nonzero(dev[k:] <= band)[0]
        conv = 0.0 if dev[k] <= band else ((k + inside[0]) * dt if inside.size else n * dt)
    elif metric == "settle":
        conv = _settle_index(dev, band) * dt
    else:
        raise ValueError(f"metric: expected settle|reach, got {metric!r}")
    ss = {}
    for w in windows:
        opens = window_opens(dev, dt, band, steady_band, w)
        # the steady state starts when the transient is over (T_open, at least 1 s), whatever
        # the convergence reading, so that Table 4 does not depend on it
        start = int(round((t0 + max(opens, MIN_TRANSIENT_S)) / dt))
        ss[w] = np.abs(e[start:int(round(t1 / dt))])
    return conv, ss, band


def segment_metrics(e: np.ndarray, dt: float, t0: float, t1: float, metric: str = "reach",
                    ss_window: str = DEFAULT_SS_WINDOW):
    """(convergence time, steady-state samples |e|, band) of one axis over one segment;
    ``metric`` ``settle`` (last exit from the band) or ``reach`` (first entry after the peak);
    ``ss_window`` where the steady-state samples start (``arrival`` | ``settle``)."""
    conv, ss, band = _segment(e, dt, t0, t1, metric, (ss_window,))
    return conv, ss[ss_window], band


def run_metrics(err_pos: np.ndarray, dt: float, segments, metric: str = "reach",
                ss_window: str = DEFAULT_SS_WINDOW) -> dict:
    """Per-axis and averaged convergence time and steady-state error of one run; the
    steady-state error under every ``SS_WINDOWS`` reading is under
    ``steady_state_error_by_window_m`` (``steady_state_error_m`` is the ``ss_window`` one),
    the window's opening times (s after each segment's start, 1 s minimum applied) under
    ``ss_window_opens_s``."""
    if ss_window not in SS_WINDOWS:
        raise ValueError(f"ss_window: expected {'|'.join(SS_WINDOWS)}, got {ss_window!r}")
    per_axis = {}
    for a, name in enumerate(AXES):
        convs = []
        samples: dict = {w: [] for w in SS_WINDOWS}
        opens: dict = {w: [] for w in SS_WINDOWS}
        for t0, t1 in segments:
            c, ss, _ = _segment(err_pos[:, a], dt, t0, t1, metric, SS_WINDOWS)
            for w in SS_WINDOWS:
                samples[w].append(ss[w])
                opens[w].append(float(t1 - t0 - ss[w].shape[0] * dt))
            convs.append(c)
        by_w = {}
        for w in SS_WINDOWS:
            allss = np.concatenate(samples[w]) if samples[w] else np.zeros(0)
            by_w[w] = float(np.mean(allss)) if allss.size else float("nan")
        per_axis[name] = {
            "convergence_time_s": float(np.mean(convs)),
            "convergence_times_s": [float(c) for c in convs],
            "steady_state_error_m": by_w[ss_window],
            "steady_state_error_by_window_m": by_w,
            "ss_window_opens_s": opens,
            "max_abs_error_m": float(np.max(np.abs(err_pos[:, a]))),
        }
    by_w = {w: float(np.mean([per_axis[a]["steady_state_error_by_window_m"][w] for a in AXES]))
            for w in SS_WINDOWS}
    return {
        "convergence_time_s": float(np.mean([per_axis[a]["convergence_time_s"] for a in AXES])),
        "steady_state_error_m": by_w[ss_window],
        "steady_state_error_by_window_m": by_w,
        "ss_window": ss_window,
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


def time_optimal_step_errors(points, accel_m_s2, dt: float = 1e-3, duration_s: float = 30.0,
                             segment_s: float = 5.0) -> np.ndarray:
    """Position errors (n, 3) of an ideal point mass that follows a piecewise-constant set-point
    (``points``, one row per ``segment_s``) time-optimally: bang-bang at ``accel_m_s2`` per axis
    (x, y, z), no speed limit, no disturbance, no lag; at rest at every switch. The errors are
    sampled as the study's (at t = (k + 1) dt). Any vehicle whose acceleration is bounded by
    ``accel_m_s2`` has a tail at least this long after each step."""
    pts = np.asarray(points, float)
    acc = np.broadcast_to(np.asarray(accel_m_s2, float), (3,))
    n = int(round(duration_s / dt))
    t = (np.arange(n) + 1) * dt
    e = np.zeros((n, 3))
    for k in range(1, pts.shape[0]):
        t0 = segment_s * k
        sl = (t > t0) & (t <= t0 + segment_s)
        tau = t[sl] - t0
        for i in range(3):
            d = pts[k, i] - pts[k - 1, i]
            if d == 0.0:
                continue
            a, dist = acc[i], abs(d)
            th = math.sqrt(dist / a)
            x = np.where(tau < th, 0.5 * a * tau ** 2,
                         dist - 0.5 * a * np.clip(2.0 * th - tau, 0.0, None) ** 2)
            e[sl, i] = math.copysign(1.0, d) * (dist - x)
    return e


def step_floor_m(points, accel_m_s2, dt: float = 1e-3, duration_s: float = 30.0,
                 segment_s: float = 5.0, metric: str = "reach",
                 ss_window: str = DEFAULT_SS_WINDOW) -> dict:
    """The steady-state error (this module's definition, reading ``ss_window``) of
    :func:`time_optimal_step_errors`: the floor that no acceleration-bounded vehicle can beat
    on these steps. Under ``settle`` it is well above zero, because the window of a step
    opens when the error enters a band of 5 % of the step and the vehicle still has that
    distance to brake over; under ``arrival`` it opens when the vehicle is within 0.1 mm,
    and the floor is ~0. Per axis and averaged."""
    e = time_optimal_step_errors(points, accel_m_s2, dt, duration_s, segment_s)
    segs = [(segment_s * i, min(segment_s * (i + 1), duration_s))
            for i in range(int(math.ceil(duration_s / segment_s)))]
    m = run_metrics(e, dt, segs, metric, ss_window)
    return {"steady_state_error_m": m["steady_state_error_m"],
            "per_axis": {a: m["per_axis"][a]["steady_state_error_m"] for a in AXES}}
