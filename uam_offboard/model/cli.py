"""``uam-offboard demo``: a plant demonstration (no MAVLink): the arm swings as in the
paper's Section 5 while the body is held by the generalised forces that balance gravity at
the initial pose, showing the arm's reaction on the body and the plant's speed."""

from __future__ import annotations

import time

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("demo", help="plant demo: the paper's arm swing on a free-floating body")
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="seconds [30]")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle YAML file (default: Table 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from uam_offboard.model import UamModel, UamParams
    from uam_offboard.model.plant import Plant

    params = UamParams.from_yaml(args.vehicle) if args.vehicle else UamParams.paper()
    plant = Plant(params, actuation="full", arm="swing")
    x0 = plant.initial_state()
    u = plant.hover_input(x0)
    plant.simulate_constant(x0, u, 0.01)  # compile / load the cache
    t0 = time.perf_counter()
    traj = plant.simulate_constant(x0, u, args.duration)
    wall = time.perf_counter() - t0
    model = UamModel(params)
    c_end = model.com(traj[-1, 0:8], traj[-1, 8:16])[0]
    table = Table(title=f"Arm swing for {args.duration:g} s (body held by hover forces)")
    for col in ("quantity", "value"):
        table.add_column(col)
    table.add_row("body displacement |p| (m)", f"{np.linalg.norm(traj[-1, 0:3]):.4f}")
    table.add_row("max |roll|, |pitch| (deg)",
                  f"{np.degrees(np.abs(traj[:, 3]).max()):.2f}, "
                  f"{np.degrees(np.abs(traj[:, 4]).max()):.2f}")
    table.add_row("system COM at end (m)", np.array2string(c_end, precision=4))
    table.add_row("clip events", str(plant.events))
    table.add_row("wall time (s)", f"{wall:.3f} ({args.duration / wall:.0f}x real time)")
    Console().print(table)
    return 0
