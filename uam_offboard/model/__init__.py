"""Vehicle model: parameters (Table 1), M/C/G of Eq. (11), plant integrator."""

from uam_offboard.model.dynamics import UamModel
from uam_offboard.model.params import UamParams, load_vehicle_file

__all__ = ["UamModel", "UamParams", "load_vehicle_file"]
