"""The drivers of the flight (``uam_offboard.flight``, the pure logic):

- ``runner``: :class:`FlightRunner` - ``uam-offboard fly``: performs the flight's actions
  over the MAVSDK link (``uam_offboard.link``) on a fixed-rate loop, with signals, the
  watchdog thread, the log and the dashboard; ``options``: :class:`FlyOptions`;
- ``offline``: ``fly_offline`` - the same flight against the simulator's vehicle in process;
- ``tick_io``: what a tick of ``fly`` writes (record, truth, dashboard view) and the summary;
- ``ticker``: ticks on absolute deadlines, overruns and jitter; ``watchdog``: the deadman
  thread; ``dashboard``: the live terminal view; ``cli``: ``fly``.
- ``control_step``, ``safety``, ``summary``: moved to ``uam_offboard.flight`` (re-exports).

See docs/flying.md.
"""
