"""Benchmarks of the simulator's physics (issue #5 targets: real time at 1 kHz physics on
<= 15 % of one core including the MAVLink work, >= 20x real time headless).
Run: python tools/bench.py --only sim_physics

Figures: microseconds per physics step (plant RK4 + PX4-like loops + wind + ground) for a
position hold with the arm swinging in gear-2 wind with Dryden turbulence and the Eq. 39-40
disturbance, the headless real-time factor, and the CPU share of the physics alone when a
real-time server advances it in small chunks (step(1) every 1 ms, step(4) every 4 ms).

``physics_pieces`` (issue 13 item 5; ``python tools/bench.py --only physics_pieces``, or this
file as a script): the CPU cost of each compiled piece of the 1 kHz kernel and of the whole
``SimVehicle.step(10)`` a campaign tick makes, with the load average;
``python tools/bench_sim_physics.py --compare OLD_TREE [--rounds N]``: the whole-step figures
on another source tree and on this one, alternated in fresh processes (medians, ratios).
"""

from __future__ import annotations

import statistics
import time


def _vehicle(**kw):
    from uam_offboard.model import UamParams
    from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle

    v = SimVehicle(UamParams.paper(), PropulsionParams(), wind_gear=2, turbulence=True,
                   disturbance="paper", arm_mode="swing", seed=1, **kw)
    v.command_position([0.0, 0.0, -2.0], max_speed_m_s=1.5)
    v.step(2000)  # compiled, airborne
    return v


def _per_step_us(v, chunk: int, total: int, repeat: int = 5) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(total // chunk):
            v.step(chunk)
        runs.append((time.perf_counter() - t0) / total)
    return statistics.median(runs) * 1e6


def bench_sim_physics_step():
    v = _vehicle()
    out = {}
    big = _per_step_us(v, 1000, 20000)
    out["us_per_step_chunk_1000"] = round(big, 2)
    out["realtime_factor_headless"] = round(1e6 / (big * 1000.0), 1)
    s4 = _per_step_us(v, 4, 4000)
    s1 = _per_step_us(v, 1, 2000)
    out["us_per_step_chunk_4"] = round(s4, 2)
    out["us_per_step_chunk_1"] = round(s1, 2)
    # real time at 1 kHz: busy time per second of flight, as a share of one core
    out["cpu_pct_realtime_chunk_4"] = round(s4 * 1000.0 / 1e6 * 100.0, 2)
    out["cpu_pct_realtime_chunk_1"] = round(s1 * 1000.0 / 1e6 * 100.0, 2)
    return out


def bench_sim_physics_readouts():
    """Cost of what a telemetry tick reads (pos, vel, q, euler, omega, truth)."""
    v = _vehicle()
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        _ = (v.pos_ned_m, v.vel_ned_m_s, v.q_ned, v.euler_ned_rad, v.omega_frd_rad_s, v.landed)
    basic = (time.perf_counter() - t0) / n
    m = n // 4
    t0 = time.perf_counter()
    for _ in range(m):
        v.step(1)
        _ = v.truth  # fresh each step (it is cached within a step)
    with_truth = (time.perf_counter() - t0) / m
    t0 = time.perf_counter()
    for _ in range(m):
        v.step(1)
    step_only = (time.perf_counter() - t0) / m
    return {"readouts_us": round(basic * 1e6, 2),
            "truth_us": round((with_truth - step_only) * 1e6, 2)}


def bench_sim_physics_external_attitude():
    """With a Python attitude_controller callable (called at 250 Hz)."""
    import numpy as np

    def pd(t_s, x, q_sp, thrust_norm):
        return -np.array([40.0, 40.0, 20.0]) * x[3:6] - np.array([12.0, 12.0, 8.0]) * x[11:14]

    v = _vehicle(attitude_controller=pd)
    us = _per_step_us(v, 1000, 10000, repeat=3)
    return {"us_per_step_python_attitude_250hz": round(us, 2),
            "realtime_factor_headless": round(1e6 / (us * 1000.0), 1)}


def bench_sim_physics_estimator():
    """Cost of the state estimate (sim/estimator.py) per physics step: each sensor profile
    against 'ideal' (the truth), in 1000-step and 20-step (50 Hz telemetry) chunks."""
    out = {}
    for prof in ("ideal", "indoor_mocap", "gps_outdoor"):
        v = _vehicle(sensors=prof)
        out[f"us_per_step_{prof}_chunk_1000"] = round(_per_step_us(v, 1000, 20000), 2)
        out[f"us_per_step_{prof}_chunk_20"] = round(_per_step_us(v, 20, 10000), 2)
    for c in (1000, 20):
        out[f"estimator_us_per_step_chunk_{c}"] = round(
            out[f"us_per_step_indoor_mocap_chunk_{c}"] - out[f"us_per_step_ideal_chunk_{c}"], 2)
    return out


BENCHES = {"sim_physics_step": bench_sim_physics_step,
           "sim_physics_readouts": bench_sim_physics_readouts,
           "sim_physics_external_attitude": bench_sim_physics_external_attitude,
           "sim_physics_estimator": bench_sim_physics_estimator}


# --------------------------------------------------------------------------- physics_pieces
# Issue 13 item 5: the 1 kHz physics' cost, piece by piece. Every compiled piece runs in a
# compiled loop whose inputs change each iteration (so LLVM cannot hoist the work out of the
# loop) and whose outputs feed a sink (so it cannot drop it); the loop's own cost (the input
# perturbation and the sink, measured with the piece left out) is subtracted. CPU time
# (thread_time), median of 5 repeats; the load average is printed beside.

def _load() -> str:
    import os
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _cpu_per_iter_ns(fn, args, n: int, repeat: int = 5) -> float:
    fn(*args, 10)                                 # compiled
    runs = []
    for _ in range(repeat):
        c0 = time.thread_time_ns()
        fn(*args, n)
        runs.append((time.thread_time_ns() - c0) / n)
    return statistics.median(runs)


def _hover_vehicle(sensors: str, mode: str = "attitude"):
    """A hovering vehicle as a campaign run flies it: servo arm, gear-1 wind, the sensor
    profile, attitude setpoints (the offline loop's SET_ATTITUDE_TARGET) or PX4's
    position hold."""
    import numpy as np

    from uam_offboard.model import UamParams
    from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle

    v = SimVehicle(UamParams.paper(), PropulsionParams(), wind_gear=1, seed=3,
                   sensors=sensors)
    v.reset((0.0, 0.0, -1.0))
    v.command_arm(np.array([0.4, -0.3]))
    if mode == "attitude":
        v.command_attitude(np.array([1.0, 0.0, 0.0, 0.0]), 0.5)
    else:
        v.command_position(np.array([0.0, 0.0, -1.0]))
    v.step(3000)
    return v


def whole_step_figures(repeat: int = 5) -> dict:
    """``SimVehicle.step(10)`` per call (a 100 Hz control tick) and per step in one long
    call, per sensor profile and mode, CPU time, median of ``repeat``."""
    out = {}
    for sensors in ("ideal", "indoor_mocap"):
        for mode in ("attitude", "position"):
            v = _hover_vehicle(sensors, mode)
            calls, longs = [], []
            for _ in range(repeat):
                c0 = time.thread_time_ns()
                for _ in range(300):
                    v.step(10)
                calls.append((time.thread_time_ns() - c0) / 300 / 1e3)
                c0 = time.thread_time_ns()
                v.step(3000)
                longs.append((time.thread_time_ns() - c0) / 3000 / 1e3)
            call, long_ = statistics.median(calls), statistics.median(longs)
            tag = f"{sensors}_{mode}"
            out[f"step10_us_per_call_{tag}"] = round(call, 2)
            out[f"step3000_us_per_step_{tag}"] = round(long_, 3)
            out[f"wrapper_us_per_call_{tag}"] = round(call - 10 * long_, 2)
    return out


def _piece_kernels():
    """The compiled loops (built on first use; names of this tree's kernels)."""
    import numpy as np
    from numba import njit

    from uam_offboard.model import _generated as G_
    from uam_offboard.model import plant as P
    from uam_offboard.model._generated import mcg_into
    from uam_offboard.sim import attitude_control as A
    from uam_offboard.sim import estimator as E
    from uam_offboard.sim import ground as Gd
    from uam_offboard.sim import position_control as Pc
    from uam_offboard.sim import wind as W

    @njit
    def wiggle(x, x0, k):
        # every component changes every iteration: nothing of the piece is loop-invariant
        for i in range(x.shape[0]):
            x[i] = x0[i] + 1e-9 * (k % 1000)

    @njit
    def loop_none(x, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            s += x[3]
        return s

    @njit
    def loop_mcg(x, prm, M, C, G, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            mcg_into(x[0:8], x[8:16], prm, M, C, G)
            s += M[3, 4] + C[2, 5] + G[4]
        return s

    @njit
    def loop_deriv6(x, prm, u, te, xdot, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            G_.deriv6_thrust_into(x, prm, u, te, 0.01, -0.02, xdot)
            s += xdot[10] + xdot[13]
        return s

    @njit
    def loop_deriv(x, u, te, prm, arm_prm, arm, xdot, ws8, ws88, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            P._deriv(0.0, x, u, te, prm, 0, 2, arm_prm, arm, xdot, 0.0, ws8, ws88)
            s += xdot[10] + xdot[13]
        return s

    @njit
    def loop_gen_force(x, u, te, tau, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            P._gen_force(x, u, te, 0, tau)
            s += tau[0] + tau[5]
        return s

    @njit
    def loop_chol6(x, prm, M, C, G, b, out, L, y, n):
        mcg_into(x[0:8], x[8:16], prm, M, C, G)
        b0 = b.copy()
        s = 0.0
        for k in range(n):
            wiggle(b, b0, k)
            P._chol_solve_ws(M, b, 6, out, L, y)
            s += out[0] + out[5]
        return s

    @njit
    def loop_rk4(x, u, te, prm, arm_prm, arm, out, ws16, ws8, ws88, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            P._rk4(0.0, x, 1e-3, u, te, prm, 0, 2, arm_prm, arm, out, ws16, ws8, ws88)
            s += out[3] + out[10]
        return s

    @njit
    def loop_step(x, u, te, prm, arm_prm, arm, out, ws16, ws8, ws88, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            P._step_ws(0.0, x, 1e-3, u, te, prm, 0, 2, arm_prm, arm, out, ws16, ws8, ws88)
            s += out[3] + out[10]
        return s

    @njit
    def loop_est(x, es, hist, ep, nz, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            E.estimator_update_nb(x, 1e-3, es, hist, ep, nz[k % nz.shape[0]])
            s += es[0] + es[6] + es[10]
        return s

    @njit
    def loop_rate(om, st, gains, inertia, taumax, sp, tau, n):
        om0 = om.copy()
        s = 0.0
        for k in range(n):
            wiggle(om, om0, k)
            A.rate_control(sp, om, st, gains, inertia, taumax, 1e-3, False, tau)
            s += tau[0] + tau[2]
        return s

    @njit
    def loop_att(q, qd, gains, rate, n):
        q0 = q.copy()
        s = 0.0
        for k in range(n):
            wiggle(q, q0, k)
            A.attitude_rate_setpoint(q, qd, np.nan, gains, rate)
            s += rate[0] + rate[2]
        return s

    @njit
    def loop_pos(pos, vel, psp, vff, lim, st, gains, qs, vsp, n):
        p0 = pos.copy()
        s = 0.0
        for k in range(n):
            wiggle(pos, p0, k)
            s += Pc.position_control(pos, vel, psp, vff, 0.0, lim, st, gains, 0.5, 0.1, 1.0,
                                     0.78, 9.81, 1e-2, qs, vsp)
            s += qs[1]
        return s

    @njit
    def loop_wind(wc, ws, nz, n):
        s = 0.0
        for k in range(n):
            W.wind_update_nb(k * 1e-2, 1e-2, wc, ws, nz[k % nz.shape[0]], 1.0,
                             1.0 + 1e-9 * k)
            s += ws[14]
        return s

    @njit
    def loop_drag(vel, wind, bz, wc, out, n):
        v0 = vel.copy()
        s = 0.0
        for k in range(n):
            wiggle(vel, v0, k)
            W.drag_force_nb(vel, wind, bz, 27.0, wc, out)
            s += out[0]
        return s

    @njit
    def loop_ground(xp, x, fh, st, vel, n):
        x0 = x.copy()
        s = 0.0
        for k in range(n):
            wiggle(x, x0, k)
            s += Gd.ground_contact_nb(xp, x, 0.0, 27.0, fh, 2.8, 9.81, 0.8, 0.6, 1e-3, 0.0)
            Gd.land_detector_nb(False, 0.0, vel, 0.5, 0.0, 0.5, 0.12, 0.5, 1.5, 1.0, 1e-3, st)
            s += x[2] + st[0]
        return s

    return locals()


def bench_physics_pieces():
    """The per-piece table of the 1 kHz kernel's cost (ns per call, CPU) and what one
    physics step contains of each, beside the whole ``SimVehicle.step`` figures."""
    import numpy as np

    from uam_offboard.model import UamParams
    from uam_offboard.model import _generated as generated
    from uam_offboard.model.plant import Plant
    from uam_offboard.sim.attitude_control import AttitudeControlParams
    from uam_offboard.sim.estimator import (
        EST_LEN,
        EST_NOISE_COLS,
        estimator_reset_nb,
        sensor_profile,
    )
    from uam_offboard.sim.position_control import PositionControlParams
    from uam_offboard.sim.wind import WindParams

    K = _piece_kernels()
    rng = np.random.default_rng(0)
    plant = Plant(UamParams.paper(), actuation="underactuated", arm="servo")
    prm, arm_prm = plant.prm, plant.arm_prm
    x = plant.initial_state(pos_m=(0.0, 0.0, 1.0), euler_rad=(0.02, -0.01, 0.3))
    x[6:8] = (0.4, -0.3)
    x[8:16] = rng.normal(scale=0.05, size=8)
    u = np.zeros(8)
    u[0:4] = (27.5, 0.01, -0.02, 0.003)
    te = rng.normal(scale=0.1, size=8)
    arm = np.array([0.4, -0.3])
    M, C, G = np.empty((8, 8)), np.empty((8, 8)), np.empty(8)
    ws16, ws8, ws88 = np.empty((6, 16)), np.empty((6, 8)), np.empty((3, 8, 8))
    out = np.empty(16)
    n = 200_000
    base = _cpu_per_iter_ns(K["loop_none"], (x.copy(),), n)
    rows = {}

    def piece(name, fn, args, per_step, nn=n):
        ns = _cpu_per_iter_ns(fn, args, nn) - base
        rows[name] = (ns, per_step)

    piece("mcg_into (M, C, G of Eq. 11)", K["loop_mcg"], (x.copy(), prm, M, C, G), 4)
    piece("_gen_force (thrust R_b e3, Q^T tau_b)", K["loop_gen_force"],
          (x.copy(), u, te, np.empty(8)), 4)
    piece("_chol_solve_ws 6x6", K["loop_chol6"],
          (x.copy(), prm, M, C, G, rng.normal(size=8), np.empty(8), np.empty((8, 8)),
           np.empty(8)), 4)
    if hasattr(generated, "deriv6_thrust_into"):     # this tree's kernels (not the old tree)
        piece("deriv6_thrust_into (generated: force, M, rhs, Cholesky)", K["loop_deriv6"],
              (x.copy(), prm, u, te, np.empty(16)), 4)
    piece("_deriv (one RK4 stage)", K["loop_deriv"],
          (x.copy(), u, te, prm, arm_prm, arm, np.empty(16), ws8, ws88), 4)
    piece("_rk4 (4 x _deriv)", K["loop_rk4"],
          (x.copy(), u, te, prm, arm_prm, arm, out, ws16, ws8, ws88), 1)
    piece("_step_ws (plant step, servo arm)", K["loop_step"],
          (x.copy(), u, te, prm, arm_prm, arm, out, ws16, ws8, ws88), 1)
    ep = sensor_profile("indoor_mocap").vector(1e-3)
    hist = np.zeros((sensor_profile("indoor_mocap").history_len(1e-3), 10))
    es = np.zeros(EST_LEN)
    xe = x.copy()
    estimator_reset_nb(xe, es, hist, ep)
    nz = rng.standard_normal((4096, EST_NOISE_COLS))
    piece("estimator_update_nb (indoor_mocap)", K["loop_est"], (xe, es, hist, ep, nz), 1)
    attg = AttitudeControlParams().vector()
    piece("rate_control (1 kHz)", K["loop_rate"],
          (np.array([0.01, -0.02, 0.0]), np.zeros(12), attg, np.array([1.24, 1.24, 2.48]),
           np.array([31.0, 31.0, 19.8]), np.array([0.0, 0.05, 0.0]), np.empty(3)), 1)
    q = np.array([0.999, 0.01, -0.02, 0.03])
    q /= np.linalg.norm(q)
    piece("attitude_rate_setpoint (250 Hz)", K["loop_att"],
          (q, np.array([1.0, 0.0, 0.0, 0.0]), attg, np.empty(3)), 0.25)
    posg = PositionControlParams().vector()
    piece("position_control (100 Hz)", K["loop_pos"],
          (np.array([0.01, 0.0, 1.0]), np.array([0.0, 0.1, 0.0]), np.array([0.0, 0.0, 1.0]),
           np.full(3, np.nan), np.array([5.0, 3.0, 1.5]), np.zeros(9), posg, np.empty(4),
           np.empty(3)), 0.1)
    wc = WindParams().vector(1, True)
    wsv = np.zeros(17)
    wsv[0] = wc[0]
    nzw = np.hstack([rng.standard_normal((2048, 6)), rng.random((2048, 3))])
    piece("wind_update_nb (100 Hz, Dryden on)", K["loop_wind"], (wc, wsv, nzw), 0.1)
    piece("drag_force_nb", K["loop_drag"],
          (np.array([0.1, 0.2, 0.0]), np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
           wc, np.empty(3)), 1)
    xp = x.copy()
    piece("ground_contact_nb + land_detector_nb (airborne)", K["loop_ground"],
          (xp, x.copy(), np.array([0.1, 0.0]), np.zeros(6), np.array([0.0, 0.1, 0.0])), 1)
    res = {"load_avg": _load(), "loop_overhead_ns": round(base, 1)}
    listed = 0.0
    for name, (ns, per) in rows.items():
        res[name] = f"{ns:7.1f} ns/call x {per:g} per step = {ns * per:7.1f} ns/step"
        if not name.startswith(("mcg_into", "_gen_force", "_chol", "_rk4", "deriv6", "_deriv")):
            listed += ns * per
    res["sum of the step's pieces (plant step + loops + estimator)"] = f"{listed:.0f} ns"
    res.update(whole_step_figures())
    res["load_avg_end"] = _load()
    return res


def _interleaved(old_tree: str, rounds: int) -> None:
    """Run :func:`whole_step_figures` alternately on ``old_tree`` (PYTHONPATH) and this
    tree, in fresh processes, ``rounds`` times each; print per-figure medians and ratios."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve()
    me = str(here.parents[1])
    code = (f"import sys; sys.path.insert(0, {str(here.parent)!r}); "
            "import json, bench_sim_physics as b; print(json.dumps(b.whole_step_figures(3)))")
    got = {"old": [], "new": []}
    for r in range(rounds):
        for tag, tree in (("old", old_tree), ("new", me)) if r % 2 == 0 else \
                (("new", me), ("old", old_tree)):
            env = dict(os.environ, PYTHONPATH=tree)
            res = subprocess.run([sys.executable, "-c", code], env=env, cwd="/",
                                 capture_output=True, text=True, check=True)
            got[tag].append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(f"round {r + 1}/{rounds} done, load {_load()}", file=sys.stderr)
    print(f"{'figure':<44} {'old':>9} {'new':>9} {'new/old':>8}")
    for key in got["old"][0]:
        o = statistics.median(d[key] for d in got["old"])
        n = statistics.median(d[key] for d in got["new"])
        print(f"{key:<44} {o:9.3f} {n:9.3f} {n / o if o else float('nan'):8.3f}")
    print(f"load average at the end: {_load()}")


BENCHES["physics_pieces"] = bench_physics_pieces


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description="the physics' cost: pieces, or old vs new")
    ap.add_argument("--compare", metavar="OLD_TREE", help="a source tree to compare with "
                    "(interleaved fresh processes, PYTHONPATH=OLD_TREE vs this tree)")
    ap.add_argument("--rounds", type=int, default=6)
    a = ap.parse_args()
    if a.compare:
        _interleaved(a.compare, a.rounds)
    else:
        for k, v in bench_physics_pieces().items():
            print(f"  {k:<58} {v}")
