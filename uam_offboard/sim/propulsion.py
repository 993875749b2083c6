"""The simulator's motor and thrust model: it lives with the vehicle model
(:mod:`uam_offboard.model.propulsion`), since the vehicle file's ``propulsion:`` section is read
by the mission checks and the app as well as the simulator; re-exported here."""

from uam_offboard.model.propulsion import (
    PropulsionParams,
    max_thrust_n,
    rel_thrust,
    thrust_norm_from_rel,
)

__all__ = ["PropulsionParams", "rel_thrust", "thrust_norm_from_rel", "max_thrust_n"]
