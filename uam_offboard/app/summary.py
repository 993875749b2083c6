"""Moved to :mod:`uam_offboard.flight.summary` (kept so existing imports work)."""

from uam_offboard.flight.summary import (  # noqa: F401
    AXES,
    ErrorSeries,
    build_summary,
    convergence_time,
    format_summary,
    settling_time,
    write_summary,
)

__all__ = ["ErrorSeries", "convergence_time", "settling_time", "build_summary",
           "format_summary", "write_summary", "AXES"]
