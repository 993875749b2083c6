"""The whole simulation study: 4 controllers x 3 scenarios x 2 disturbance settings x 2
actuation variants, run in parallel, with the paper's Tables 3-5 beside our figures."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import platform
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from uam_offboard import __version__
from uam_offboard.control.config import CONTROLLERS, VARIANTS
from uam_offboard.study.metrics import ngftsm_term_shares, robustness, run_metrics
from uam_offboard.study.runner import (
    DEFAULT_OPTIONS,
    DT_S,
    DURATION_S,
    LOG_EVERY,
    SCENARIOS,
    Run,
    StudyOptions,
    run_one,
    setpoint_changes,
)

__all__ = ["PAPER_TABLES", "Task", "TaskResult", "run_task", "run_study", "results_json"]

# Tables 3-5 of the paper (simulation 1 = hover, 2 = square, 3 = spiral); None = not given
PAPER_TABLES = {
    "convergence_time_s": {
        "hover": {"cngftsm": 0.452, "ngftsm": 0.354, "sm": 0.952, "smpid": 0.911},
        "square": {"cngftsm": 0.455, "ngftsm": 0.365, "sm": 1.031, "smpid": 0.942},
        "spiral": {"cngftsm": 0.461, "ngftsm": 0.363, "sm": 0.763, "smpid": 0.794},
    },
    "steady_state_error_m": {
        "hover": {"cngftsm": 1e-6, "ngftsm": 0.002, "sm": 0.023, "smpid": 0.014},
        "square": {"cngftsm": 1e-6, "ngftsm": 0.002, "sm": 0.024, "smpid": 0.015},
        "spiral": {"cngftsm": 0.001, "ngftsm": 0.0032, "sm": 0.112, "smpid": 0.106},
    },
    "robustness_error_m": {
        "hover": {"cngftsm": None, "ngftsm": None, "sm": None, "smpid": None},
        "square": {"cngftsm": 1e-6, "ngftsm": 0.002, "sm": 0.023, "smpid": 0.014},
        "spiral": {"cngftsm": 1e-6, "ngftsm": 0.002, "sm": 0.023, "smpid": 0.025},
    },
}


@dataclass(frozen=True)
class Task:
    controller: str
    scenario: str
    variant: str
    duration_s: float = DURATION_S
    options: StudyOptions = DEFAULT_OPTIONS


@dataclass
class TaskResult:
    task: Task
    metrics: dict
    diverged: bool
    err: np.ndarray          # disturbed run, (n/10, 6) decimated errors (pos m, att rad)
    err_nodist: np.ndarray   # undisturbed run, (n/10, 3)
    trace: np.ndarray        # disturbed run, decimated full trace
    wall_s: float


def run_task(task: Task) -> TaskResult:
    t0 = time.perf_counter()
    o = task.options
    rd = run_one(Run(task.controller, task.scenario, task.variant, True, task.duration_s, options=o))
    rn = run_one(Run(task.controller, task.scenario, task.variant, False, task.duration_s, options=o))
    segs = setpoint_changes(task.scenario, task.duration_s)
    dt = o.dt_s
    m = run_metrics(rd.err[:, 0:3], dt, segs, o.metric, o.ss_window)
    rob, rob_axes = robustness(rd.err, rn.err)
    m["robustness_error_m"] = rob
    for a, v in rob_axes.items():
        m["per_axis"][a]["robustness_error_m"] = v
    att = np.abs(rd.err[int(1.0 / dt):, 3:6]).mean(axis=0)
    m["attitude_error_rad"] = {"roll": float(att[0]), "pitch": float(att[1]), "yaw": float(att[2])}
    if task.controller in ("ngftsm", "cngftsm"):
        from uam_offboard.control.config import default_config

        cfg = o.config_for(default_config(task.controller, task.variant))
        pg = cfg.position
        sh = ngftsm_term_shares(rd.trace[:, 22:25], rd.trace[:, 25:28], pg.alpha,
                                [1.0 / b for b in pg.beta], pg.lam, pg.mu / pg.nu, pg.k)
        m["fast_terminal_share"] = {"mean": sh["terminal_mean"], "max": sh["terminal_max"],
                                    "global_mean": sh["global_mean"]}
    m["diverged"] = bool(rd.diverged or rn.diverged)
    m["invalid_steps"] = int(rd.invalid_steps + rn.invalid_steps)
    every = max(1, int(round(LOG_EVERY * DT_S / dt)))   # 100 Hz whatever the step
    return TaskResult(task=task, metrics=m, diverged=m["diverged"],
                      err=rd.err[::every].copy(), err_nodist=rn.err[::every, 0:3].copy(),
                      trace=rd.trace, wall_s=time.perf_counter() - t0)


def _warm() -> None:
    run_one(Run("cngftsm", "hover", "full", True, duration_s=0.01))


def run_study(*, scenarios=SCENARIOS, variants=VARIANTS, controllers=CONTROLLERS,
              duration_s: float = DURATION_S, jobs: int | None = None,
              progress: Callable[[TaskResult], None] | None = None,
              options: StudyOptions | list[StudyOptions] = DEFAULT_OPTIONS) -> tuple[list[TaskResult], dict]:
    """Run every task (both disturbance settings each), in ``jobs`` processes; a list of
    ``options`` runs every task once per entry (the ablations)."""
    opts = options if isinstance(options, list) else [options]
    tasks = [Task(c, s, v, duration_s, o) for o in opts for v in variants for s in scenarios
             for c in controllers]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    _warm()  # compile / load the numba cache once; forked workers inherit it
    t0 = time.perf_counter()
    results: list[TaskResult] = []
    if jobs == 1:
        for t in tasks:
            r = run_task(t)
            results.append(r)
            if progress:
                progress(r)
    else:
        ctx = mp.get_context("fork")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as ex:
            futs = [ex.submit(run_task, t) for t in tasks]
            for f in as_completed(futs):
                r = f.result()
                results.append(r)
                if progress:
                    progress(r)
    wall = time.perf_counter() - t0
    order = {t: i for i, t in enumerate(tasks)}
    results.sort(key=lambda r: order[r.task])
    info = {"wall_s": wall, "jobs": jobs, "runs": 2 * len(tasks),
            "cpu_s": float(sum(r.wall_s for r in results))}
    return results, info


def results_json(results: list[TaskResult], info: dict, *, quick: bool,
                 options: StudyOptions | None = None) -> dict:
    variants: dict = {}
    for r in results:
        t = r.task
        variants.setdefault(t.variant, {}).setdefault(t.scenario, {})[t.controller] = r.metrics
    import numba
    import numpy

    return {
        "variants": variants,
        "paper": PAPER_TABLES,
        "settings": {
            "duration_s": results[0].task.duration_s if results else DURATION_S,
            "dt_s": (options or StudyOptions()).dt_s, "integrator": "RK4, fixed step", "quick": quick,
            "disturbance": "Eq. (39)-(40), read per docs/reproduce.md",
            "arm": "phi1 = sin(0.5 t) in +-pi/3, phi2 = cos(0.5 t) in +-pi/6 (prescribed)",
            "square_last_segment": "25 < t <= 30",
            "seed": 0, "deterministic": True,
            "metrics": "uam_offboard/study/metrics.py (docstring)",
            "options": dataclasses.asdict(options or StudyOptions()),
        },
        "timing": info,
        "versions": {"uam_offboard": __version__, "numpy": numpy.__version__,
                     "numba": numba.__version__, "python": platform.python_version()},
    }
