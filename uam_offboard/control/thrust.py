"""PX4's thrust model: collective thrust in newtons <-> normalised thrust 0..1.

PX4 maps a normalised command u to relative thrust rel = f u^2 + (1 - f) u with
f = THR_MDL_FAC, and hovers at u = MPC_THR_HOVER. Taking the hover point as the calibration,
the full-scale thrust is T_max = m g / rel(MPC_THR_HOVER), so thrust_n = T_max rel(u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ThrustModel"]


@dataclass(frozen=True)
class ThrustModel:
    hover_thrust_norm: float = 0.5   # MPC_THR_HOVER [0..1]
    thr_mdl_fac: float = 0.0         # THR_MDL_FAC [0..1]
    mass_kg: float = 2.8             # whole vehicle, arm included
    gravity_m_s2: float = 9.81

    def __post_init__(self):
        if not (0.05 <= self.hover_thrust_norm <= 0.95):
            raise ValueError(f"hover_thrust_norm: expected 0.05..0.95, got {self.hover_thrust_norm}")
        if not (0.0 <= self.thr_mdl_fac <= 1.0):
            raise ValueError(f"thr_mdl_fac: expected 0..1, got {self.thr_mdl_fac}")
        if not self.mass_kg > 0.0:
            raise ValueError(f"mass_kg: expected > 0, got {self.mass_kg}")

    def rel(self, u: float) -> float:
        f = self.thr_mdl_fac
        return f * u * u + (1.0 - f) * u

    @property
    def max_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2 / self.rel(self.hover_thrust_norm)

    def thrust_n(self, thrust_norm: float) -> float:
        return self.max_thrust_n * self.rel(min(max(thrust_norm, 0.0), 1.0))

    def thrust_norm(self, thrust_n: float) -> float:
        """Inverse of :meth:`thrust_n`, clipped to 0..1 (NaN stays NaN)."""
        if thrust_n != thrust_n:
            return math.nan
        r = min(max(thrust_n / self.max_thrust_n, 0.0), 1.0)
        f = self.thr_mdl_fac
        if f < 1e-9:
            return r
        u = (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * r)) / (2.0 * f)
        return min(max(u, 0.0), 1.0)
