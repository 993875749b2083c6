"""A battery that drains with flight, and PX4's low-battery levels.

The charge drains while armed at a rate proportional to the collective thrust (full hover
thrust: a full battery lasts ``UAM_BAT_FLIGHT_S``); disarmed it does not drain. The pack
voltage is linear in the remaining charge between ``BAT1_V_EMPTY`` and ``BAT1_V_CHARGED``
per cell, minus the sag ``current * BAT1_R_INTERNAL``. PX4's warning levels
(``src/lib/battery/battery.cpp``): remaining below ``BAT_LOW_THR`` = LOW, below
``BAT_CRIT_THR`` = CRITICAL, below ``BAT_EMERGEN_THR`` = EMERGENCY; a level only rises
(PX4 keeps the worst level until disarmed and recharged).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["Battery", "WARNING_NONE", "WARNING_LOW", "WARNING_CRITICAL", "WARNING_EMERGENCY"]

WARNING_NONE, WARNING_LOW, WARNING_CRITICAL, WARNING_EMERGENCY = 0, 1, 2, 3
_CHARGE_STATE = {WARNING_NONE: mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                 WARNING_LOW: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                 WARNING_CRITICAL: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                 WARNING_EMERGENCY: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}
LABEL = {WARNING_LOW: "low", WARNING_CRITICAL: "critical", WARNING_EMERGENCY: "emergency"}


@dataclass
class Battery:
    remaining: float = 1.0          # 0..1
    consumed_mah: float = 0.0
    current_a: float = 0.0
    warning: int = WARNING_NONE
    _t: float | None = None
    # (ParamStore.version, the numbers update() derives from the parameters)
    _k: tuple = field(default=(None,), init=False, repr=False, compare=False)

    def update(self, t_s: float, armed: bool, thrust_norm: float, p) -> int | None:
        """Advance to ``t_s``; returns the new warning level when it rose, else None.

        ``p``: the parameters (``ParamStore``, or a mapping); the numbers derived from them
        are kept until ``p.version`` changes (a mapping without one: every call)."""
        t0 = self._t
        self._t = t_s
        if t0 is None:
            dt = 0.0
        else:                           # min(max(t_s - t0, 0.0), 1.0)
            dt = t_s - t0
            dt = 0.0 if 0.0 > dt else dt
            dt = 1.0 if 1.0 < dt else dt
        k = self._k
        version = getattr(p, "version", None)
        if version is None or k[0] != version:
            k = self._constants(p, version)
        _, hover, cap_mah, hover_a, emerg, crit, low, worst = k
        if armed:
            u = 0.0 if 0.0 > thrust_norm else thrust_norm          # max(thrust_norm, 0.0)
            self.current_a = hover_a * u / hover
            if dt > 0.0:
                used = self.current_a * dt / 3.6                    # mAh
                self.consumed_mah += used
                r = self.remaining - used / cap_mah
                self.remaining = 0.0 if 0.0 > r else r              # max(r, 0.0)
        else:
            self.current_a = 0.3
        rem = self.remaining
        if not rem < worst and self.warning >= WARNING_NONE:
            return None                 # above every threshold: level NONE, nothing rose
        level = WARNING_NONE
        if rem < emerg:
            level = WARNING_EMERGENCY
        elif rem < crit:
            level = WARNING_CRITICAL
        elif rem < low:
            level = WARNING_LOW
        if level > self.warning:
            self.warning = level
            return level
        return None

    def _constants(self, p, version) -> tuple:
        cap_mah = p["BAT1_CAPACITY"]
        emerg, crit, low = p["BAT_EMERGEN_THR"], p["BAT_CRIT_THR"], p["BAT_LOW_THR"]
        k = (version, max(p["MPC_THR_HOVER"], 0.05), cap_mah,
             cap_mah * 3.6 / max(p["UAM_BAT_FLIGHT_S"], 1.0),       # mAh -> A over the time
             emerg, crit, low, max(emerg, crit, low))
        self._k = k
        return k

    def voltage_v(self, p) -> float:
        cells = int(p["BAT1_N_CELLS"])
        v_cell = p["BAT1_V_EMPTY"] + (p["BAT1_V_CHARGED"] - p["BAT1_V_EMPTY"]) * self.remaining
        return max(cells * v_cell - self.current_a * p["BAT1_R_INTERNAL"], 0.0)

    def status_message(self, p):
        v_mv = int(round(self.voltage_v(p) * 1000))
        cells = [min(v_mv, 65534)] + [65535] * 9
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            int(round(self.current_a * 100)), int(round(self.consumed_mah)), -1,
            int(round(self.remaining * 100)), 0, _CHARGE_STATE[self.warning])
