"""The control library (pure: no asyncio, sockets, clock or logging).

``UamController(config, params).step(t_s, state, ref, dt_s)`` runs CNGFTSM / NGFTSM / SM /
SMPID (paper Section 3) with the desired-attitude extraction of Eq. (20)-(23);
``default_config(name, variant)`` gives the documented gains; ``ThrustModel`` maps thrust in
newtons to PX4's normalised thrust.
"""

from uam_offboard.control.config import (
    CONTROLLERS,
    VARIANTS,
    ControllerConfig,
    default_config,
    gains_from_mapping,
)
from uam_offboard.control.controller import (
    ControlOutput,
    UamController,
    desired_attitude_from_force,
)
from uam_offboard.control.types import Reference, VehicleState

__all__ = [
    "CONTROLLERS", "VARIANTS", "ControllerConfig", "default_config", "gains_from_mapping",
    "UamController", "ControlOutput", "desired_attitude_from_force", "Reference",
    "VehicleState",
]
