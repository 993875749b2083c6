"""Missions: YAML files -> validated, compiled references r(t) for the tracking phase.

``load_mission(path, overrides=None) -> Mission``; ``Mission.reference(t_s)`` is the pure,
cheap r(t) the control loop calls; ``Mission.plan()`` what the mission asks of the vehicle.
The file format is documented in docs/missions.md and defined in :mod:`.schema`.
"""

from uam_offboard.mission.loader import load_mission
from uam_offboard.mission.mission import Approach, ControllerChoice, Mission
from uam_offboard.mission.plan import Plan, SegmentPlan

__all__ = ["load_mission", "Mission", "ControllerChoice", "Approach", "Plan", "SegmentPlan"]
