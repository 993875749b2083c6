"""The flight summary: tracking errors, convergence, loop timing, failsafes (JSON + text).

Errors are computed from each *new* position sample against the reference at the instant
that sample was received (so a sample is counted once and the telemetry latency is not
hidden by prediction): ``e = p_d(t_rx) - p(t_rx)``, z-up world (x north, y west, z up),
home-relative, metres, for the body point p the mission describes.

- ``mean_abs_error_m`` / ``max_abs_error_m`` [x, y, z]: over the **tracking phase** (mission
  time 0 .. duration: from the end of the settle hover at the start point to the end of the
  last segment, before landing).
- ``convergence_time_s``: the paper's "time to reach the steady-state error" (Section 4),
  for the hand-over to our controller: from the instant the approach reference comes to rest
  at the start point (the vehicle lags it, so some error is left) until, per axis, |e_i|
  enters the steady-state band and stays in it for ``HOLD_S``. The band is
  max(5 % of the peak |e_i| after that instant, the steady-state error envelope = the 95th
  percentile of |e_i| over the tracking phase (wind gusts keep the error from settling to
  a constant), ``BAND_FLOOR_M``). The
  mean over the axes is reported, the axes in ``convergence_time_axes_s``; an axis that
  never settles before tracking starts counts the whole window.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["ErrorSeries", "convergence_time", "settling_time", "build_summary",
           "format_summary", "write_summary", "AXES"]

AXES = ("x", "y", "z")
SETTLE_FRACTION = 0.05   # band: 5 % of the peak error (the study's settling rule)
BAND_FLOOR_M = 1e-3      # band floor [m]
HOLD_S = 0.3             # the error must stay in the band this long to count as settled [s]


class ErrorSeries:
    """Growable (t, e[3]) samples without per-sample allocation."""

    def __init__(self, capacity: int = 4096):
        self._t = np.empty(capacity)
        self._e = np.empty((capacity, 3))
        self._ef = self._e.reshape(-1)      # a flat view (one index a float: cheaper)
        self.n = 0

    def add(self, t_s: float, e0: float, e1: float, e2: float) -> None:
        i = self.n
        if i == self._t.shape[0]:
            self._t = np.resize(self._t, 2 * i)
            self._e = np.resize(self._e, (2 * i, 3))
            self._ef = self._e.reshape(-1)
        self._t[i] = t_s
        j = 3 * i
        ef = self._ef
        ef[j], ef[j + 1], ef[j + 2] = e0, e1, e2
        self.n = i + 1

    def __getstate__(self):
        return {"_t": self._t, "_e": self._e, "n": self.n}

    def __setstate__(self, st):
        self._t, self._e, self.n = st["_t"], st["_e"], st["n"]
        self._ef = self._e.reshape(-1)      # a view again (a pickled view is a copy)

    @property
    def t(self) -> np.ndarray:
        return self._t[:self.n]

    @property
    def e(self) -> np.ndarray:
        return self._e[:self.n]


def settling_time(t: np.ndarray, e: np.ndarray, t0: float, steady_m: float) -> float:
    """Time from ``t0`` until ``|e|`` enters the band and stays ``HOLD_S`` (module docstring).
    ``steady_m`` is the steady-state error envelope (p95 of the tracking phase's |e|)."""
    n = e.shape[0]
    if n < 3:
        return math.nan
    a = np.abs(e)
    band = max(SETTLE_FRACTION * float(a.max()), float(steady_m) if math.isfinite(steady_m)
               else 0.0, BAND_FLOOR_M)
    outside = a > band
    i = 0
    while i < n:
        if outside[i]:
            i += 1
            continue
        j = i
        while j < n and not outside[j]:
            if t[j] - t[i] >= HOLD_S:
                return max(0.0, float(t[i] - t0))
            j += 1
        if j == n:      # inside up to the end of the window: settled at t[i]
            return max(0.0, float(t[i] - t0))
        i = j
    return max(0.0, float(t[-1] - t0))


def convergence_time(series: ErrorSeries, t0: float, steady_m) -> tuple[float, list[float]]:
    """(mean over axes, per axis) :func:`settling_time` of ``series`` after ``t0``;
    ``steady_m`` (3,) the steady-state error envelope per axis."""
    if series.n < 3:
        return math.nan, [math.nan] * 3
    per = [settling_time(series.t, series.e[:, i], t0, steady_m[i]) for i in range(3)]
    return float(np.mean(per)), per


def _clean(x):
    """JSON-safe: NaN/inf -> None, numpy -> Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def build_summary(*, completed: bool, tracking: ErrorSeries, settling: ErrorSeries,
                  settle_t0_s: float, loop: dict, failsafes: list[dict], extra: dict) -> dict:
    """The summary document (every number finite or None)."""
    if tracking.n:
        a = np.abs(tracking.e)
        mean = a.mean(axis=0).tolist()
        mx = a.max(axis=0).tolist()
        envelope = np.percentile(a, 95, axis=0).tolist()
        rms = np.sqrt((tracking.e ** 2).mean(axis=0)).tolist()
        span = float(tracking.t[-1] - tracking.t[0])
    else:
        mean = mx = rms = envelope = [math.nan] * 3
        span = 0.0
    conv, conv_axes = convergence_time(settling, settle_t0_s, envelope)
    doc = {
        "completed": bool(completed),
        "mean_abs_error_m": mean,
        "max_abs_error_m": mx,
        "rms_error_m": rms,
        "p95_abs_error_m": envelope,
        "convergence_time_s": conv,
        "convergence_time_axes_s": conv_axes,
        "tracking_samples": tracking.n,
        "tracking_span_s": span,
        "loop": loop,
        "failsafes": failsafes,
    }
    doc.update(extra)
    return _clean(doc)


def _v3(v) -> str:
    if v is None or any(x is None for x in v):
        return "n/a"
    return "[" + ", ".join(f"{x * 1e3:.1f}" for x in v) + "] mm"


def format_summary(d: dict) -> str:
    """A few human lines with the same numbers as the JSON."""
    lp = d.get("loop", {})
    conv = d.get("convergence_time_s")
    lines = [
        f"flight {'completed' if d['completed'] else 'NOT completed'}: "
        f"{d.get('mission', '?')} ({d.get('controller', '?')}), {d.get('end', '')}",
        f"  mean |error| x,y,z  {_v3(d['mean_abs_error_m'])}   "
        f"max {_v3(d['max_abs_error_m'])}   ({d['tracking_samples']} samples, "
        f"{d['tracking_span_s'] or 0:.1f} s)",
        f"  convergence        {conv:.2f} s" if conv is not None else
        "  convergence        n/a",
        f"  loop               {lp.get('rate_hz') or 0:.1f} Hz (target "
        f"{lp.get('target_rate_hz') or 0:.0f}), p99 jitter "
        f"{lp.get('p99_jitter_ms') or 0:.2f} ms, overruns {lp.get('overruns', 0)}, "
        f"compute p99 {lp.get('p99_compute_ms') or 0:.2f} ms",
    ]
    fs = d.get("failsafes") or []
    lines.append("  failsafes          " + ("none" if not fs else
                                          "; ".join(f"{f['kind']}: {f['message']}" for f in fs)))
    tk = d.get("takeover")
    if tk:
        lines.append(f"  takeover           {tk['kind']}: mode {tk['mode']}, "
                     f"{'armed' if tk['armed'] else 'disarmed'}, at {tk['t_s']:.2f} s "
                     "(the app sent nothing after it)")
    if d.get("log_complete") is False:
        lines.append("  flight log         INCOMPLETE (a write error; see the events)")
    if d.get("flight_log"):
        lines.append(f"  flight log         {d['flight_log']}")
    if "exit_code" in d:
        lines.append(f"  exit code          {d['exit_code']} ({d.get('end_kind', '?')})")
    return "\n".join(lines)


def write_summary(path: str | Path, d: dict) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(d, indent=2) + "\n")
    tmp.replace(p)
