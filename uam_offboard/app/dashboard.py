"""The live terminal dashboard (rich): mode, armed, phase and progress, position and attitude
error, thrust, loop rate and jitter, warnings.

Rendering happens on the event loop, right after a control tick (the loop calls
:meth:`Dashboard.maybe_render` with the tick's time), at most ``refresh_hz`` times a second,
so it uses the idle time before the next deadline instead of racing the loop from a
refresh thread. When stdout is not a terminal the dashboard prints only the event lines
(phase changes, warnings), one per line; ``enabled=False`` (``--quiet``) prints nothing.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

__all__ = ["Dashboard", "DashboardView"]


@dataclass
class DashboardView:
    """What the dashboard shows; the runner updates the fields in place."""

    mission: str = ""
    controller: str = ""
    connection: str = ""
    mode: str = "UNKNOWN"
    armed: bool = False
    landed_state: str = "UNKNOWN"
    phase: str = "PREFLIGHT"
    mission_t_s: float = math.nan
    mission_duration_s: float = math.nan
    segment: str = ""
    pos_error_m: tuple[float, float, float] = (math.nan,) * 3
    att_error_deg: tuple[float, float, float] = (math.nan,) * 3
    height_m: float = math.nan
    thrust_norm: float = math.nan
    tilt_cmd_deg: float = math.nan
    rate_hz: float = math.nan
    target_rate_hz: float = math.nan
    p99_jitter_ms: float = math.nan
    overruns: int = 0
    wind_gear: int | None = None
    takeover: str = ""                 # set when the pilot / PX4 took the vehicle
    log_fault: str = ""                # set when the flight log lost records
    warnings: deque = field(default_factory=lambda: deque(maxlen=6))


def _f(x: float, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt % x


class Dashboard:
    """See the module docstring. ``note(text, level)`` adds an event line."""

    def __init__(self, *, enabled: bool = True, refresh_hz: float = 4.0, console=None):
        self.enabled = enabled
        self.view = DashboardView()
        self._period = 1.0 / refresh_hz
        self._next = 0.0
        self._live = None
        self._console = None
        if not enabled:
            return
        from rich.console import Console

        self._console = console or Console()
        self.interactive = self._console.is_terminal

    def start(self) -> None:
        if not self.enabled or not self.interactive or self._live is not None:
            return
        from rich.live import Live

        self._live = Live(self._render(), console=self._console, auto_refresh=False,
                          transient=False, redirect_stdout=False, redirect_stderr=False)
        self._live.start()

    def stop(self) -> None:
        if self._live is not None:
            self._live.update(self._render(), refresh=True)
            self._live.stop()
            self._live = None

    def note(self, text: str, level: str = "info") -> None:
        """An event line (phase change, warning, failsafe)."""
        if level in ("warning", "error", "critical"):
            self.view.warnings.append(f"{time.strftime('%H:%M:%S')} {text}")
        if not self.enabled:
            return
        style = {"warning": "yellow", "error": "bold red", "critical": "bold red"}.get(level)
        if self._live is not None:
            self._live.console.print(text, style=style, highlight=False)
        else:
            self._console.print(text, style=style, highlight=False, soft_wrap=True)

    def maybe_render(self, now_s: float) -> None:
        if self._live is None or now_s < self._next:
            return
        self._next = now_s + self._period
        self._live.update(self._render(), refresh=True)

    def _render(self):
        """A few fixed-width lines (a rich Text, no table layout: about 0.3 ms to render)."""
        from rich.text import Text

        v = self.view
        prog = "-"
        if math.isfinite(v.mission_t_s) and math.isfinite(v.mission_duration_s) and \
                v.mission_duration_s > 0:
            frac = min(max(v.mission_t_s / v.mission_duration_s, 0.0), 1.0)
            n = int(20 * frac)
            prog = (f"[{'#' * n}{'.' * (20 - n)}] {v.mission_t_s:5.1f}/"
                    f"{v.mission_duration_s:.1f} s {v.segment}")
        wind = "" if v.wind_gear is None else f"  (sim wind gear {v.wind_gear})"
        ex, ey, ez = (x * 1e3 for x in v.pos_error_m)
        ar, ap, ay = v.att_error_deg
        t = Text()
        rows = (
            ("mission", f"{v.mission} / {v.controller}{wind}", None),
            ("link", v.connection, None),
            ("mode", f"{v.mode:<12} {'ARMED' if v.armed else 'disarmed':<9} landed: "
             f"{v.landed_state}", "bold red" if v.armed else None),
            ("phase", f"{v.phase:<12} {prog}", "bold"),
            ("pos error", f"x {_f(ex, '%+7.1f')}  y {_f(ey, '%+7.1f')}  z {_f(ez, '%+7.1f')} mm"
             f"    height {_f(v.height_m, '%.2f m')}", None),
            ("att error", f"roll {_f(ar, '%+6.2f')}  pitch {_f(ap, '%+6.2f')}  yaw "
             f"{_f(ay, '%+6.2f')} deg    tilt cmd {_f(v.tilt_cmd_deg, '%.1f deg')}", None),
            ("thrust", _f(v.thrust_norm, "%.3f"), None),
            ("loop", f"{_f(v.rate_hz, '%.1f')} / {_f(v.target_rate_hz, '%.0f')} Hz, jitter p99 "
             f"{_f(v.p99_jitter_ms, '%.2f ms')}, {v.overruns} overruns", None),
        )
        if v.takeover:
            rows = (("PILOT", f"{v.takeover} - the app sends nothing", "bold red"), *rows)
        if v.log_fault:
            rows = (*rows, ("LOG", f"incomplete: {v.log_fault}", "bold red"))
        for label, value, style in rows:
            t.append(f"{label:>10}  ", style="bold cyan")
            t.append(value + "\n", style=style)
        for w in v.warnings:
            t.append(f"{'warning':>10}  ", style="bold yellow")
            t.append(w + "\n", style="yellow")
        return t
