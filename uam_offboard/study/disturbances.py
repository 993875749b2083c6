"""Deprecated location: the disturbance profiles of Eq. (39)-(40) live with the model
(``uam_offboard.model.disturbances``, issue 14 item 4). This thin re-export keeps old imports
(``sim/vehicle.py``) working until they move; new code imports from the model."""

from uam_offboard.model.disturbances import paper_disturbance, paper_disturbance_into

__all__ = ["paper_disturbance", "paper_disturbance_into"]
