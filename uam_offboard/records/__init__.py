"""Flight records: per-tick flight logs (CSV and PX4's ULog), crash-safe, and their reader.

The app fills one preallocated :class:`FlightRecord` per control tick and passes it to
:meth:`FlightLog.record`; :func:`read_flight_log` gives the same named arrays back from either
format. Names, units and ULog topics: ``flightlog.FLIGHT_SCHEMA``, ``flightlog.ULOG_TOPICS``
and docs/records.md.
"""

from uam_offboard.records.flightlog import (
    FLIGHT_SCHEMA,
    TRUTH_SCHEMA,
    ULOG_TOPICS,
    Flag,
    FlightLog,
    FlightRecord,
    Phase,
    TruthRecord,
)
from uam_offboard.records.reader import Event, FlightData, read_flight_log

__all__ = [
    "FlightLog", "FlightRecord", "TruthRecord", "Phase", "Flag", "FLIGHT_SCHEMA",
    "TRUTH_SCHEMA", "ULOG_TOPICS", "read_flight_log", "FlightData", "Event",
]
