"""`uam-offboard campaign` end to end: local processes, streamed results, a killed campaign
resumed, an exact re-flight, a run written as a mission for `fly --sim`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from uam_offboard.campaign.adapter import fly_run
from uam_offboard.campaign.execute import RESULTS, read_results, run_campaign
from uam_offboard.campaign.spec import load_spec
from uam_offboard.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "campaigns" / "smoke.yaml"


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "uam_offboard", "campaign", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT, **kw)


def keys(out: Path) -> list[str]:
    return [r["key"] for r in read_results(out / RESULTS)]


def test_campaign_on_two_processes_writes_lines_stats_figures_and_report(tmp_path):
    out = tmp_path / "c"
    r = cli(SMOKE, "--jobs", 2, "--out", out, "--batch-s", 1.0)
    assert r.returncode == 0, r.stderr
    assert "| hover_short | cngftsm | 4 |" in r.stdout
    assert "\x1b[" not in r.stdout             # no progress bar when stdout is not a tty
    recs = read_results(out / RESULTS)
    assert sorted(x["key"] for x in recs) == sorted(x.key for x in load_spec(SMOKE).all_runs())
    assert len({x["pid"] for x in recs}) == 2  # both workers flew
    summary = json.loads((out / "summary.json").read_text())
    g = {x["controller"]: x for x in summary["groups"]}
    for k in ("mean_error_axes_m", "mean_error_m", "max_error_m", "convergence_time_s",
              "failsafes", "divergence_rate", "robustness_error_m", "factors"):
        assert k in g["cngftsm"]
    assert g["cngftsm"]["mean_error_m"]["p95"] <= g["cngftsm"]["mean_error_m"]["max"]
    report = (out / "report.md").read_text()
    assert "Which factors drive the error" in report
    for png in ("error_cdf_hover_short.png", "factors_hover_short.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same out without --resume is refused, and nothing is lost
    n = len(recs)
    r = cli(SMOKE, "--out", out)
    assert r.returncode == 2 and "--resume" in r.stderr
    assert len(read_results(out / RESULTS)) == n
    # a different campaign may not resume into it
    r = cli(SMOKE, "--out", out, "--resume", "--runs", 2, "--jobs", 1)
    assert r.returncode == 0           # same campaign, fewer runs: nothing to fly
    assert len(read_results(out / RESULTS)) == n


def test_killed_campaign_resumes_losing_only_runs_in_flight(tmp_path):
    out = tmp_path / "k"
    n_runs = 12
    proc = subprocess.Popen([sys.executable, "-m", "uam_offboard", "campaign", str(SMOKE),
                             "--runs", str(n_runs), "--jobs", "2", "--batch-s", "0.1",
                             "--out", str(out), "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(keys(out)) < 5:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no results streamed"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)    # the driver and its worker processes
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        proc.stderr.close()
    before = keys(out)
    assert 5 <= len(before) < 2 * n_runs
    # a torn line, as a kill in the middle of a write would leave
    with (out / RESULTS).open("a") as fh:
        fh.write('{"key": "torn')
    r = cli(SMOKE, "--runs", n_runs, "--jobs", 2, "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    after = keys(out)
    assert Counter(after) == Counter({x.key: 1 for x in load_spec(SMOKE).all_runs(n_runs)})
    assert after[:len(before)] == before       # nothing recorded was flown again
    # resumed and first-session records are exact re-flights
    spec = load_spec(SMOKE)
    recorded = {x["key"]: x for x in read_results(out / RESULTS)}
    for run in (spec.runs_for(0)[0], spec.runs_for(n_runs - 1)[1]):
        again = fly_run(run)
        # (a run that ended in a failsafe has no robustness figure: then both lack it)
        for k in ("mean_abs_error_m", "max_abs_error_m", "robustness_error_m", "completed"):
            assert again.get(k) == recorded[run.key].get(k)


def test_run_k_reflies_exactly_and_writes_a_mission_for_fly_sim(tmp_path):
    out = tmp_path / "r"
    spec = load_spec(SMOKE)
    run_campaign(spec, out, n_runs=3, jobs=1, quiet=True)
    r = cli(SMOKE, "--out", out, "--run", 2, "--write-mission", tmp_path / "m")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert [x["same_as_recorded"] for x in lines] == [True, True]
    # tamper with a record: the re-flight must notice
    recs = read_results(out / RESULTS)
    for x in recs:
        if x["key"] == spec.runs_for(1)[0].key:
            x["mean_abs_error_m"][0] += 1e-6
    (out / RESULTS).write_text("".join(json.dumps(x) + "\n" for x in recs))
    r = cli(SMOKE, "--out", out, "--run", 1, "--controller", "cngftsm")
    assert r.returncode == 1
    assert json.loads(r.stdout.splitlines()[0])["same_as_recorded"] is False
    # the written mission carries the run's controller, gains, wind gear and seed
    run = spec.runs_for(2)[1]
    path = tmp_path / "m" / f"hover_short_{run.controller.label}_k2.yaml"
    m = load_mission(path)
    assert m.controller.name == run.controller.name
    assert m.sim.seed == run.sim_seed and m.sim.wind_gear == run.factors["wind_gear"]
    settings = json.loads(path.with_suffix(".settings.json").read_text())
    assert settings["expressed"]["arm_servo_lag_s"] == "sim-config arm_servo.wn_rad_s"
    assert "wind_gear" in settings["expressed"]
    assert settings["fly"].endswith(f"--sim --sim-config {path.with_suffix('.sim.yaml')}")


def test_bad_flags_and_specs_exit_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: 1\nmissions: [nope.yaml]\ncontrollers: [cngftsm]\n")
    for args in ((bad,), (SMOKE, "--runs", 0), (SMOKE, "--write-mission", tmp_path),
                 (SMOKE, "--run", 0, "--controller", "pid", "--out", tmp_path / "x")):
        r = cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("jobs", [2])
def test_a_dead_local_worker_gets_its_runs_flown_again(tmp_path, monkeypatch, jobs):
    marker = tmp_path / "crashed"
    monkeypatch.setenv("UAM_CAMPAIGN_CRASH_ONCE", str(marker))
    spec = load_spec(SMOKE)
    recs = run_campaign(spec, tmp_path / "o", n_runs=3, jobs=jobs, batch_s=0.1, quiet=True)
    assert marker.exists()                       # a worker did die (os._exit)
    assert sorted(r["key"] for r in recs) == sorted(r.key for r in spec.all_runs(3))
    assert len(keys(tmp_path / "o")) == len(recs)


def _children(pid: int) -> list[int]:
    r = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(x) for x in r.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("sig, rc", [(signal.SIGTERM, 128 + signal.SIGTERM),
                                     (signal.SIGKILL, -signal.SIGKILL)])
def test_workers_never_outlive_the_driver(tmp_path, sig, rc):
    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "uam_offboard", "campaign", str(SMOKE),
                             "--runs", "40", "--jobs", "2", "--batch-s", "0.1", "--out",
                             str(out), "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len(keys(out)) < 2:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        workers = _children(proc.pid)
        assert workers
        os.kill(proc.pid, sig)                  # the driver only, not its group
        assert proc.wait(timeout=30) == rc
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [p for p in workers if _alive(p)], "worker processes left running"
        n = len(keys(out))
        assert 2 <= n < 80
    finally:
        for p in [proc.pid, *workers]:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
        proc.wait(timeout=30)


def test_progress_bar_with_eta_and_live_medians_on_a_terminal(tmp_path):
    import pty
    master, slave = pty.openpty()
    env = {**os.environ, "COLUMNS": "200", "TERM": "xterm"}
    proc = subprocess.Popen([sys.executable, "-m", "uam_offboard", "campaign", str(SMOKE),
                             "--runs", "2", "--jobs", "1", "--out", str(tmp_path / "p")],
                            cwd=ROOT, stdout=slave, stderr=subprocess.PIPE, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=120) == 0, proc.stderr.read().decode()
    proc.stderr.close()
    text = b"".join(chunks).decode(errors="replace")
    assert "ETA" in text and "4/4" in text
    assert "median cngftsm" in text and "mm" in text
