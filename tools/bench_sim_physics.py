"""Benchmarks of the simulator's physics (issue #5 targets: real time at 1 kHz physics on
<= 15 % of one core including the MAVLink work, >= 20x real time headless).
Run: python tools/bench.py --only sim_physics

Figures: microseconds per physics step (plant RK4 + PX4-like loops + wind + ground) for a
position hold with the arm swinging in gear-2 wind with Dryden turbulence and the Eq. 39-40
disturbance, the headless real-time factor, and the CPU share of the physics alone when a
real-time server advances it in small chunks (step(1) every 1 ms, step(4) every 4 ms).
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
