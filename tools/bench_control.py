"""Benchmarks of the control library (issue #3 target: one full CNGFTSM step - position law,
extraction, attitude law, RBF updates, excluding the plant - <= 20 us on one core) and of the
study (issue #4 target: 48 runs of 30 s at 1 kHz <= 30 s wall on 2 cores).
Run: python tools/bench.py --only control --only study"""

from __future__ import annotations

import statistics
import time

import numpy as np


def bench_control_step():
    from uam_offboard.control import Reference, UamController, VehicleState, default_config
    from uam_offboard.control import kernels as K

    out = {}
    for variant in ("full", "underactuated"):
        ctl = UamController(default_config("cngftsm", variant))
        rng = np.random.default_rng(0)
        q = rng.normal(scale=0.1, size=8)
        qd = rng.normal(scale=0.1, size=8)
        ref = np.zeros(K.N_REF)
        ctl.step_raw(0.0, 1e-3, q, qd, ref)
        runs = []
        for _ in range(7):
            n = 20000
            t0 = time.perf_counter()
            for k in range(n):
                ctl.step_raw(k * 1e-3, 1e-3, q, qd, ref)
            runs.append((time.perf_counter() - t0) / n)
        out[f"cngftsm_step_raw_{variant}_us"] = round(statistics.median(runs) * 1e6, 2)
    # the object API the flying app uses (dataclasses in and out)
    ctl = UamController(default_config("cngftsm", "underactuated"), attitude_loop=False)
    st, ref = VehicleState(), Reference()
    ctl.step(0.0, st, ref, 0.01)
    runs = []
    for _ in range(5):
        n = 5000
        t0 = time.perf_counter()
        for k in range(n):
            ctl.step(k * 0.01, st, ref, 0.01)
        runs.append((time.perf_counter() - t0) / n)
    out["cngftsm_step_object_api_us"] = round(statistics.median(runs) * 1e6, 2)
    return out


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its reaped children (the study's
    worker processes are reaped when its pool shuts down)."""
    import resource
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_study_reproduce():
    """The 48 runs of ``uam-offboard reproduce`` (run_study, 2 workers): wall and CPU time.
    On a shared machine the wall time is the CPU time spread over the cores the others leave
    free; the CPU time is the figure that does not depend on them (ideal 2-core wall = CPU / 2)."""
    from uam_offboard.study.study import run_study

    walls, cpus = [], []
    for _ in range(3):
        c0 = _cpu_s()
        _, info = run_study(jobs=2)      # (its own warm-up compiles before its wall clock)
        cpus.append(_cpu_s() - c0)
        walls.append(info["wall_s"])
    return {"study_48_runs_wall_s_median": round(statistics.median(walls), 2),
            "study_48_runs_cpu_s_median": round(statistics.median(cpus), 2),
            "study_48_runs_ideal_2core_wall_s": round(statistics.median(cpus) / 2, 2),
            "study_runs": info["runs"], "study_jobs": info["jobs"],
            "study_sum_of_run_times_s": round(info["cpu_s"], 2)}


def bench_study_step_split():
    """Per 1 kHz step of a study run: the controller (controller_step) and the plant (RK4
    _step, arm swing) separately, each in a compiled loop of 30 000 calls (process CPU time,
    median of 5)."""
    from numba import njit

    from uam_offboard.control import kernels as K
    from uam_offboard.control.config import default_config
    from uam_offboard.control.layout import pack_gains
    from uam_offboard.model.params import UamParams
    from uam_offboard.model.plant import PAPER_SWING, _step

    @njit
    def ctl_loop(n, q, qd, ref, prm, g, centers, Wp, Wa, st, out):
        for k in range(n):
            q[0] = 1e-4 * (k % 7)
            K.controller_step(k * 1e-3, 1e-3, q, qd, ref, prm, g, centers, Wp, Wa, st, True, True, out)

    @njit
    def plant_loop(n, x, u, dist, prm, act, arm_prm, nxt):
        for k in range(n):
            _step(k * 1e-3, x, 1e-3, u, dist, prm, act, 1, arm_prm, arm_prm[0:2], nxt)

    prm = UamParams.paper().as_vector()
    res = {}
    for variant, act in (("full", 1), ("underactuated", 0)):
        cfg = default_config("cngftsm", variant)
        g = pack_gains(cfg)
        centers = np.array([cfg.rbf_position.centers_e, cfg.rbf_position.centers_edot])
        arm_prm = np.concatenate([PAPER_SWING.vector(), [12.0, 1.0]])
        tc, tp = [], []
        for rep in range(6):
            q, qd, ref = np.zeros(8), np.zeros(8), np.zeros(K.N_REF)
            q[6] = 0.3
            Wp, Wa = np.zeros((3, 5)), np.zeros((3, 5))
            st, out = np.zeros(K.N_STATE), np.zeros(K.N_OUT)
            x, u, dist, nxt = np.zeros(16), np.zeros(8), np.zeros(8), np.zeros(16)
            u[0 if act == 0 else 2] = 27.5
            n = 10 if rep == 0 else 30000
            t0 = time.process_time()
            ctl_loop(n, q, qd, ref, prm, g, centers, Wp, Wa, st, out)
            t1 = time.process_time()
            plant_loop(n, x, u, dist, prm, act, arm_prm, nxt)
            t2 = time.process_time()
            if rep:
                tc.append((t1 - t0) / n)
                tp.append((t2 - t1) / n)
        res[f"controller_step_{variant}_us"] = round(statistics.median(tc) * 1e6, 2)
        res[f"plant_step_{variant}_us"] = round(statistics.median(tp) * 1e6, 2)
    return res


BENCHES = {"control_step": bench_control_step, "study_reproduce": bench_study_reproduce,
           "study_step_split": bench_study_step_split}
