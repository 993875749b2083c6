"""The options of ``uam-offboard fly`` (flags -> fields) for ``FlightRunner``.

``side_channels``: the names of the arm-joint and truth streams; the default is the built-in
simulator's (``sim/endpoint.py``). A real arm must send the same names or be given its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uam_offboard.app.preflight import PreflightPolicy
from uam_offboard.errors import UamError
from uam_offboard.link import DEFAULT_URL, SideChannels

__all__ = ["FlyOptions", "SIM_SIDE_CHANNELS", "loop_rate_hz"]


def _sim_side_channels() -> SideChannels:
    from uam_offboard.sim.endpoint import ARM_ARRAY_NAME, ARM_VALUE_NAMES, TRUTH_NAMES

    return SideChannels(arm=tuple(ARM_VALUE_NAMES), truth=tuple(TRUTH_NAMES),
                        arm_array=ARM_ARRAY_NAME)


SIM_SIDE_CHANNELS = _sim_side_channels()


@dataclass(frozen=True)
class FlyOptions:
    """Everything ``uam-offboard fly`` takes besides the mission (flags -> fields)."""

    connect: str = DEFAULT_URL          # MAVSDK connection URL
    rate_hz: float | None = None        # control loop rate (default: the mission's)
    log_dir: str = "logs"               # flight logs go here (created)
    summary_path: str | None = None     # also write the summary JSON here
    quiet: bool = False                 # no dashboard, no summary print
    connect_timeout_s: float = 15.0
    health_timeout_s: float = 30.0
    offboard_retries: int = 5
    precise_timer: bool = True          # Ticker(precise=...)
    spin_s: float | None = None         # Ticker(spin_s=...); None: SPIN_S at >= 200 Hz, else 0
    handle_sigint: bool = True          # SIGINT/SIGTERM/SIGHUP -> hold, land, disarm
    sim_wind_gear: int | None = None    # only for the log/summary (the sim is started outside)
    pilot_watch_s: float = 10.0         # after a takeover, log at most this long [s]
    side_channels: SideChannels = field(default_factory=lambda: SIM_SIDE_CHANNELS)
    preflight: PreflightPolicy = PreflightPolicy()  # --hover-thrust, --allow-unsafe-failsafe
    # the flight clock runs this many times the wall clock (fly --sim --speed; the sim must
    # run at the same speed): 1 on a real vehicle (app/clock.py)
    speed: float = 1.0
    # how ODOMETRY reaches the loop (link/vehicle.py ODOMETRY_PATHS): "poll" (the default,
    # read at each tick's snapshot) or a per-message callback path ("struct", ...; fly
    # --odometry)
    odometry: str = "poll"


def loop_rate_hz(options: FlyOptions, mission) -> float:
    """The control loop's rate [Hz]: ``--rate``, else the mission's. UamError outside
    10 .. 250 Hz, or when the mission's watchdog timeout is shorter than 2 loop periods."""
    rate = float(options.rate_hz or mission.loop_rate_hz)
    if not 10.0 <= rate <= 250.0:
        raise UamError(f"--rate {rate:g}: expected 10 .. 250 Hz")
    if mission.safety.watchdog_timeout_s < 2.0 / rate:
        raise UamError(f"safety.watchdog_timeout_s {mission.safety.watchdog_timeout_s:g} "
                       f"s is shorter than 2 loop periods at {rate:g} Hz")
    return rate
