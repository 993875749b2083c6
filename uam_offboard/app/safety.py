"""Moved to :mod:`uam_offboard.flight.safety` (kept so existing imports work)."""

from uam_offboard.flight.safety import (  # noqa: F401
    GEOFENCE_LOW_MARGIN_M,
    SPEED_PERSIST_S,
    TILT_EXCESS_DEG,
    TILT_PERSIST_S,
    SafetyMonitor,
    SafetyTrip,
)

__all__ = ["SafetyMonitor", "SafetyTrip", "SPEED_PERSIST_S", "TILT_PERSIST_S",
           "TILT_EXCESS_DEG", "GEOFENCE_LOW_MARGIN_M"]
