"""One seeded campaign run flown both ways (issue 13, item 2): ``campaign --run K`` in
process, and the mission + simulator settings it writes (``--write-mission``) flown by
``uam-offboard fly --sim --sim-config --speed 2`` over MAVLink (MAVSDK <-> the simulator
process, both at twice wall time). The per-axis mean errors must be the same size.

The draw moves the factors the written files now carry besides the mission's own (model
error, hover-thrust belief, motor lag, servo lag, PX4's attitude gain, wind direction,
initial offset), so the comparison also checks the writer end to end.

The tolerance is argued from what differs between the two flights, and measured in process
in this test, not fitted to the MAVLink result:

1. *The realisation.* Both fly the same seed, but the sim process consumes its random
   streams (sensor noise, gusts) on its own schedule and starts the Eq. (39)-(40) clock at
   the take-off it sees, so the MAVLink flight is another realisation of the same draw.
   The in-process error's spread over realisations is measured by flying the draw with
   ``N_SEEDS`` other sim seeds: std ``s`` per axis. Two independent realisations differ
   by a N(0, 2 sigma^2) amount; the bound allows 4 sqrt(2) s (four standard deviations of
   the difference).
2. *The transport.* In process a fresh sample is 2 ms old at every tick and a setpoint acts
   10 ms later; over MAVLink at speed 2 every wall millisecond of loopback and MAVSDK
   latency is 2 ms of sim time (p99 round trip 2.3 ms wall, MAVLINK_NOTES.md: <= 5 ms sim
   each way) and the telemetry comes at the sim's 50 Hz streams (aged forward by the app).
   The shift this causes is bounded by flying the same seeds in process with a transport at
   least that slow (setpoint 20 ms, telemetry 8 ms: the most the in-process loop can model
   below one 10 ms control period): the mean shift ``d`` per axis.

So ``|mavlink - in_process| <= d + 4 sqrt(2) s`` per axis. Figures (loaded host) in
docs/campaigns.md, "One seeded run both ways"; the PRINTed line shows them."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_fly_support import fly_env

from uam_offboard.mission import load_mission

# the flight at --speed 2 loads the machine like two real-time flights (the sim and the loop
# both run twice as often): tests/suite_schedule.py RT_WEIGHT gives it two workers' places
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("both_ways")]

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "campaigns" / "missions" / "hover_short.yaml"
SPEED = 2.0          # app.clock.SANE_SPEED: the polygon flies as in real time up to here
N_SEEDS = 8          # in-process realisations for the spread
FACTORS = {"disturbance": "paper", "estimator_profile": "indoor_mocap",
           "wind_schedule": "0:0,4:1", "body_mass_scale": 1.04,
           "hover_thrust_error_frac": 0.04, "motor_time_constant_s": 0.04,
           "arm_servo_lag_s": 0.25, "att_p_scale": 0.9, "wind_direction_deg": 30.0,
           "initial_offset_m": 0.2, "initial_offset_direction_deg": 120.0}


def _in_process_bound(run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, d, errors) per axis: the realisations' std and the slow transport's mean shift."""
    from uam_offboard.campaign.adapter import _fly, _gains_json
    gj = _gains_json(run.mission, run.controller)
    nominal, slow = [], []
    for i in range(N_SEEDS):
        seed = run.sim_seed + 1 + i
        f = dict(run.factors)
        nominal.append(_fly(run.mission, run.controller.name, gj, f, seed, False)
                       ["mean_abs_error_m"])
        f.update(setpoint_delay_s=0.02, telemetry_delay_s=0.008)
        slow.append(_fly(run.mission, run.controller.name, gj, f, seed, False)
                    ["mean_abs_error_m"])
    nominal, slow = np.array(nominal), np.array(slow)
    return nominal.std(axis=0, ddof=1), np.abs((slow - nominal).mean(axis=0)), nominal


def test_one_seeded_run_in_process_and_over_mavlink_at_speed(tmp_path):
    spec = tmp_path / "both.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "both_ways", "seed": 11, "runs": 1, "robustness": False,
        "missions": [str(HOVER)], "controllers": ["cngftsm"], "factors": FACTORS}))
    r = subprocess.run([sys.executable, "-m", "uam_offboard", "campaign", str(spec),
                        "--out", str(tmp_path / "out"), "--run", "0",
                        "--write-mission", str(tmp_path / "m")],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=fly_env())
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout.splitlines()[0])
    assert rec["error"] is None and not rec["diverged"]
    path = tmp_path / "m" / "hover_short_cngftsm_k0.yaml"
    sim_cfg = path.with_suffix(".sim.yaml")
    settings = json.loads(path.with_suffix(".settings.json").read_text())
    assert settings["not_expressed"] == {}          # the files carry the whole draw
    m = load_mission(path)
    assert m.sim.disturbance == "paper" and m.sim.wind_schedule_text() == "0:0,4:1"
    assert m.sim.seed == settings["sim_seed"]
    assert math.hypot(*m.start_pos_m[:2]) == pytest.approx(0.2)
    assert yaml.safe_load(sim_cfg.read_text().split("\n", 3)[-1])["mpc_thr_hover"] == \
        pytest.approx(0.52)
    # this test is about the errors, not the 0.3 s staleness rule (it has its own tests):
    # beside a CPU hog the real-time flight tripped it at 0.41 s once
    raw = yaml.safe_load(path.read_text())
    raw.setdefault("safety", {})["stale_telemetry_s"] = 1.0
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    out = tmp_path / "summary.json"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "uam_offboard", "fly", str(path), "--sim", "--quiet",
         "--sim-config", str(sim_cfg), "--speed", f"{SPEED:g}",
         "--summary", str(out), "--log-dir", str(tmp_path / "logs")],
        env=fly_env(), capture_output=True, text=True, timeout=180)
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    online = json.loads(out.read_text())
    assert online["clock"]["speed"] == SPEED
    # the settings file reached the sim: the app read the draw's hover-thrust belief there
    assert online["preflight"]["hover_thrust_norm"] == pytest.approx(0.52, abs=1e-6)
    # the same flight in sim time: the sequencer's phase lengths, the loop's rate and the
    # sim's own time all on the flight clock, while the wall took about 1 / SPEED of it
    ph = online["phases"]
    steps = [p["step"] for p in ph]
    for step, want in (("settle", 1.0), ("tracking", 6.0)):
        i = steps.index(step)
        assert ph[i + 1]["t_s"] - ph[i]["t_s"] == pytest.approx(want, abs=0.05), step
    assert online["loop"]["rate_hz"] == pytest.approx(m.loop_rate_hz, rel=0.05)
    assert abs(online["clock"]["sim_lag_s"]) < 0.1
    e_on, e_off = np.array(online["mean_abs_error_m"]), np.array(rec["mean_abs_error_m"])
    s, d, spread = _in_process_bound(load_run(spec))
    tol = d + 4.0 * math.sqrt(2.0) * s
    print(f"\nBOTH-WAYS speed {SPEED:g} (fly {wall:.1f} s wall, sim lag "
          f"{online['clock']['sim_lag_s']} s) mean_abs_error_m mavlink={e_on.tolist()} "
          f"in_process={e_off.tolist()} realisations {spread.min(0).tolist()}.."
          f"{spread.max(0).tolist()} s={s.tolist()} d={d.tolist()} tol={tol.tolist()}")
    assert np.all(np.abs(e_on - e_off) <= tol), (e_on, e_off, tol)


def load_run(spec: Path):
    from uam_offboard.campaign.spec import load_spec
    return load_spec(spec).runs_for(0)[0]
