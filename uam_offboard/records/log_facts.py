"""What a flight log says about how its flight was flown, read the same way by ``report``
and ``replay``: which records the law ran at, which vehicle flew. And the one home of the
plotting helpers both draw with (matplotlib, headless)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from uam_offboard.flight.vocabulary import Flag
from uam_offboard.model.params import UamParams, load_vehicle_file
from uam_offboard.records.reader import FlightData

__all__ = ["controller_ran", "log_vehicle", "pyplot", "save_figure"]


def controller_ran(data: FlightData) -> np.ndarray:
    """Records at which the flight's law produced an output (and so updated its state).

    The app logs the law's ``thrust_n`` whenever it ran (NaN when the law refused its input,
    e.g. stale telemetry) and flags CONTROL_INVALID when the output was not sent; outside
    the phases it flies (no reference) it leaves ``ctrl_valid`` 0 without that flag. So: a
    finite ``thrust_n`` and either a sent command or the flag.
    """
    if len(data) == 0:
        return np.zeros(0, dtype=bool)
    thrust = np.asarray(data["thrust_n"], dtype=float)
    sent = np.asarray(data["ctrl_valid"]) == 1
    flagged = (np.asarray(data["flags"], dtype=np.int64) & int(Flag.CONTROL_INVALID)) != 0
    return (np.isfinite(thrust) & np.all(np.isfinite(data["tau_p_zup_n"]), axis=1)
            & (sent | flagged))


def log_vehicle(data: FlightData, vehicle_file: str | os.PathLike | None = None
                ) -> tuple[UamParams, str]:
    """Vehicle parameters of a flight: ``vehicle_file`` if given, else the log's
    ``vehicle_params``, ``vehicle_file`` or ``vehicle`` meta, else the paper's Table 1."""
    if vehicle_file is not None:
        return load_vehicle_file(vehicle_file)[0], f"file {vehicle_file}"
    vp = data.meta.get("vehicle_params")
    if isinstance(vp, Mapping):
        from uam_offboard.config import from_mapping

        return (from_mapping(UamParams, dict(vp), file=f"{data.path} meta",
                             prefix="vehicle_params"), "log meta vehicle_params")
    for key in ("vehicle_file", "vehicle"):
        vf = data.meta.get(key)
        if vf == "paper":
            return UamParams.paper(), f"log meta {key} = paper (Table 1)"
        if isinstance(vf, str) and Path(vf).is_file():
            return load_vehicle_file(vf)[0], f"log meta {key} {vf}"
    return UamParams.paper(), "assumed: paper Table 1 (the log names no vehicle)"


def pyplot():
    """matplotlib.pyplot on the headless Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path, plt) -> Path:
    """Lay out, write (100 dpi) and close ``fig``; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
