"""Moved to :mod:`uam_offboard.flight.setpoint` (kept so existing imports work)."""

from uam_offboard.flight.setpoint import (  # noqa: F401
    ARM_STALE_S,
    MAX_PREDICT_S,
    HandoverEstimate,
    OffboardControl,
    Setpoint,
    state_from_telemetry,
)

__all__ = ["Setpoint", "OffboardControl", "HandoverEstimate", "state_from_telemetry",
           "MAX_PREDICT_S", "ARM_STALE_S"]
