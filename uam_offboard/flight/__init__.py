"""The flight's logic, pure (no asyncio, no sockets, no clock), between ``control`` and the
drivers in ``app`` (``fly`` over MAVSDK, the offline loop against the simulator's vehicle)
and ``records.replay``:

- ``vocabulary``: phases, log flags, how a flight ends (exit codes), PX4 mode names;
- ``setpoint``: telemetry -> z-up state, and the setpoint path (law -> PX4 attitude +
  thrust), the one dt clamp and the one thrust-model set-up; the hand-over estimate;
- ``sequencer``: the phase machine ``step(t, observation) -> actions``;
- ``core``: :class:`Flight`, one tick of the flight (the machine + the setpoint path + the
  errors + the safety rules);
- ``safety``: the app-side safety rules; ``summary``: the flight summary.

See docs/flying.md.
"""

from uam_offboard.flight.vocabulary import End, Flag, Phase, exit_code, px4_mode_name

# The rest on first use: ``records`` imports the vocabulary without the control kernels.
_LAZY = {"Flight": "core", "TickOut": "core", "observe": "core", "Sequencer": "sequencer",
         "SequencerOptions": "sequencer", "Observation": "sequencer", "Action": "sequencer",
         "Act": "sequencer", "Step": "sequencer"}

__all__ = ["Flight", "TickOut", "observe", "Sequencer", "SequencerOptions", "Observation",
           "Action", "Act", "Step", "End", "Flag", "Phase", "exit_code", "px4_mode_name"]


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'uam_offboard.flight' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"uam_offboard.flight.{mod}"), name)
