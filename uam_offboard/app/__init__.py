"""The flying app (``uam-offboard fly``): the asyncio runner that flies a mission through
the MAVSDK link (``uam_offboard.link``) with the control library (``uam_offboard.control``).

- ``runner``: :class:`FlightRunner` - the sequencer and the fixed-rate control loop;
- ``control_step``: telemetry -> z-up state -> law -> PX4 setpoint (frames converted here);
- ``ticker``: ticks on absolute deadlines, overruns and jitter;
- ``safety``: the safety rules; ``watchdog``: the loop's deadman thread;
- ``summary``: the flight summary; ``dashboard``: the live terminal view; ``cli``: ``fly``.

See docs/flying.md.
"""
