"""What a mission is checked against besides its own limits: the vehicle's weight and thrust.

A mission's ``safety.thrust_max_norm`` is a normalised ceiling (0..1). Whether it can hold the
vehicle up depends on the vehicle: its whole mass (body and arm, ``UamParams.total_mass_kg``)
and PX4's thrust curve (hover thrust MPC_THR_HOVER, curve factor THR_MDL_FAC, ceiling
MPC_THR_MAX), see :class:`uam_offboard.control.thrust.ThrustModel`. The rule (docs/missions.md,
"Checks against the vehicle"):

* ceiling: ``thrust_n(min(thrust_max_norm, vehicle max_thrust_norm))`` must be at least
  ``(1 + THRUST_MARGIN) * m * max_t |g e_z + a_ref(t)|`` - the peak thrust the reference needs
  (hover included: a_ref = 0 gives m g) plus a margin for disturbances, wind and the arm's
  reaction (the paper's Eq. (39) force disturbance is about 18 % of the weight);
* floor: ``thrust_n(thrust_min_norm)`` must be at most
  ``(1 - THRUST_MARGIN) * m * min_t |g e_z + a_ref(t)|``, or the vehicle could not descend.
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_offboard.control.thrust import ThrustModel
from uam_offboard.model.params import UamParams

__all__ = ["VehicleLimits", "THRUST_MARGIN"]

THRUST_MARGIN = 0.25  # [-] headroom above (ceiling) and below (floor) the reference's need


@dataclass(frozen=True)
class VehicleLimits:
    """The vehicle a mission is checked against: mass and thrust curve, and its own ceiling.

    ``thrust`` carries the whole vehicle's mass [kg], g [m/s^2], hover thrust (MPC_THR_HOVER)
    and THR_MDL_FAC; ``max_thrust_norm`` is the vehicle's own ceiling (MPC_THR_MAX, 0..1);
    ``source`` says where the figures came from (shown in refusals).
    """

    thrust: ThrustModel
    max_thrust_norm: float = 1.0
    source: str = "the paper's vehicle, hover thrust 0.5"

    def __post_init__(self):
        if not 0.0 < self.max_thrust_norm <= 1.0:
            raise ValueError(f"max_thrust_norm: expected 0 < value <= 1, got "
                             f"{self.max_thrust_norm!r}")

    @classmethod
    def from_params(cls, params: UamParams, *, hover_thrust_norm: float = 0.5,
                    thr_mdl_fac: float = 0.0, max_thrust_norm: float = 1.0,
                    source: str | None = None) -> VehicleLimits:
        """From a vehicle model and PX4's thrust parameters (defaults: PX4's and the sim's)."""
        model = ThrustModel(hover_thrust_norm=hover_thrust_norm, thr_mdl_fac=thr_mdl_fac,
                            mass_kg=params.total_mass_kg, gravity_m_s2=params.gravity_m_s2)
        return cls(model, max_thrust_norm,
                   source or f"{params.total_mass_kg:g} kg, hover thrust {hover_thrust_norm:g}")

    @classmethod
    def paper(cls) -> VehicleLimits:
        """The paper's vehicle (Table 1, 2.8 kg with the arm) at PX4's default hover 0.5."""
        return cls.from_params(UamParams.paper(), source="the paper's vehicle (2.8 kg), hover "
                               "thrust 0.5")
