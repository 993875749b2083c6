"""Benchmarks of the model and plant (issue #2 targets on one core: one mcg <= 2 us, a batch
of 1000 states <= 1 ms, a 30 s 1 kHz RK4 run with the paper's arm swing <= 0.3 s).
Run: python tools/bench.py --only model"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _median_time(fn, repeat: int, number: int) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return statistics.median(runs)


def bench_model_mcg():
    from uam_offboard.model import UamModel, UamParams
    from uam_offboard.model.reference import mcg_reference

    model = UamModel(UamParams.paper())
    rng = np.random.default_rng(0)
    q, qd = rng.normal(size=8), rng.normal(size=8)
    model.mcg(q, qd)
    single = _median_time(lambda: model.mcg(q, qd), repeat=7, number=20000)
    Q, QD = rng.normal(size=(1000, 8)), rng.normal(size=(1000, 8))
    model.mcg_batch(Q, QD)
    batch = _median_time(lambda: model.mcg_batch(Q, QD), repeat=7, number=50)
    ref = _median_time(lambda: mcg_reference(model.params, q, qd), repeat=3, number=200)
    return {"mcg_us": round(single * 1e6, 3), "mcg_batch_1000_ms": round(batch * 1e3, 3),
            "reference_numpy_mcg_us": round(ref * 1e6, 1),
            "speedup_vs_reference": round(ref / single, 1)}


def bench_model_plant():
    from uam_offboard.model.plant import Plant

    out = {}
    for act in ("underactuated", "full"):
        plant = Plant(actuation=act, arm="swing")
        x0 = plant.initial_state()
        u = plant.hover_input(x0)
        plant.simulate_constant(x0, u, 0.01)
        t = _median_time(lambda p=plant, x=x0, v=u: p.simulate_constant(x, v, 30.0), repeat=5,
                         number=1)
        out[f"sim_30s_1khz_{act}_s"] = round(t, 4)
        out[f"realtime_factor_{act}"] = round(30.0 / t, 1)
        x = x0.copy()
        out[f"python_step_{act}_us"] = round(
            _median_time(lambda p=plant, s=x, v=u: p.step(0.0, s, v), repeat=5, number=2000)
            * 1e6, 2)
    return out


def bench_model_import():
    import subprocess
    import sys

    cmd = [sys.executable, "-c", "import time; t=time.perf_counter(); "
           "from uam_offboard.model.plant import Plant; import numpy as np; p=Plant(); "
           "x=p.initial_state(); p.step(0.0, x, p.hover_input(x)); "
           "print(time.perf_counter()-t)"]
    runs = [float(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
            for _ in range(3)]
    return {"import_and_first_step_warm_s": round(statistics.median(runs), 3)}


BENCHES = {"model_mcg": bench_model_mcg, "model_plant": bench_model_plant,
           "model_import": bench_model_import}
