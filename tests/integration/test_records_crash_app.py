"""A real crash of the flying app: `uam-offboard fly MISSION --sim` is killed with SIGKILL in
mid-flight (after offboard engaged); its log, never closed, still opens in `report` and
`replay`. The app and its simulator child share a process group of their own (the app
starts the sim with a plain Popen), so the test ends both, whatever happens."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uam_offboard.cli import main
from uam_offboard.records import Flag, Phase
from uam_offboard.records.reader import read_flight_log

REPO = Path(__file__).resolve().parents[2]

MISSION = """\
name: crash_hover
description: "records crash test: hover at 1 m (killed long before the end)"
takeoff:
  altitude_m: 1.0
  settle_s: 1.0
segments:
  - type: hold
    duration_s: 60.0
arm:
  profile: fixed
  angles_rad: [0.0, 0.0]
controller:
  name: cngftsm
  gains: {}
loop_rate_hz: 100
sim:
  wind_gear: 1
  disturbance: none
  seed: 3
"""


def _tails(tmp_path: Path) -> str:
    """The app's stderr and its own log, for a failure message."""
    out = []
    for p in (tmp_path / "app.stderr", tmp_path / "logs" / "uam-offboard.log",
              *sorted((tmp_path / "logs").glob("*.events.csv"))):
        if p.exists():
            lines = p.read_text(errors="replace").splitlines()[-15:]
            out.append(f"--- {p.name}:\n" + "\n".join(lines))
    return "\n".join(out)


def _wait(predicate, timeout_s: float, what: str, proc: subprocess.Popen, tmp_path: Path):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            pytest.fail(f"the app exited ({proc.returncode}) before {what}\n{_tails(tmp_path)}")
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{_tails(tmp_path)}")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


@pytest.mark.integration
def test_kill_9_in_flight_leaves_a_log_report_and_replay_open(tmp_path, capsys):
    mission = tmp_path / "crash_hover.yaml"
    mission.write_text(MISSION)
    logs = tmp_path / "logs"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(tmp_path / "app.stderr", "wb") as err:  # a file: a full pipe would block it
        proc = subprocess.Popen(
            [sys.executable, "-m", "uam_offboard", "fly", str(mission), "--sim", "--quiet",
             "--log-dir", str(logs)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=err, env=env, cwd=tmp_path, start_new_session=True)
    sims: list[int] = []
    try:
        def engaged():
            for p in logs.glob("flight-*.events.csv"):
                if "offboard engaged" in p.read_text(errors="replace"):
                    return p
            return None

        events = _wait(engaged, 90.0, "offboard engagement", proc, tmp_path)
        time.sleep(1.5)  # mid-flight: flying offboard for about a second
        assert proc.poll() is None, f"the app ended by itself\n{_tails(tmp_path)}"
        sims = _children(proc.pid)  # the simulator child, in a session of its own
        assert sims, "the app's simulator child was not found"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10.0)
        assert proc.returncode == -signal.SIGKILL
        # the orphaned simulator notices its launcher is gone and stops by itself
        assert _wait_gone(sims, 10.0) == [], "the simulator outlived the killed app"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        for pid in _wait_gone(sims, 0.0):
            os.kill(pid, signal.SIGKILL)
    stem = events.with_name(events.name[: -len(".events.csv")])

    for path in (f"{stem}.csv", f"{stem}.ulg"):
        data = read_flight_log(path)
        assert not data.complete, path          # never closed
        assert len(data) > 100, path
        off = (data["flags"] & int(Flag.OFFBOARD)) != 0
        assert off.sum() > 20, "the log reaches into the offboard flight"
        assert Phase.TO_START in data["phase"][off]

        out = tmp_path / f"report_{Path(path).suffix[1:]}"
        assert main(["report", path, "--out", str(out)]) == 0
        md = (out / "report.md").read_text()
        assert "**TRUNCATED**" in md and "never closed" in md
        for png in ("position_error", "path_3d", "attitude", "thrust", "loop_timing"):
            assert (out / f"{png}.png").stat().st_size > 10_000, png

        js = tmp_path / f"replay_{Path(path).suffix[1:]}.json"
        assert main(["replay", path, "--controller", "cngftsm", "--json", str(js)]) == 0
        text = capsys.readouterr().out
        assert "TRUNCATED" in text and "compared" in text
        summary = json.loads(js.read_text())
        assert summary["log_complete"] is False
        assert summary["ticks_compared"] >= off.sum() - 5  # every sent command compared
        assert summary["attitude_angle_deg"]["max"] is not None


# ---------------------------------------------------------------------------- log faults (issue 11.6)
def _hover_mission(tmp_path: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_fly_support import write_mission

    return write_mission(
        tmp_path, "hover", name="logfault-hover",    # hover.yaml: no wind schedule to undo
        takeoff={"altitude_m": 1.0, "settle_s": 0.5},
        arm={"profile": "fixed", "angles_rad": [0.0, 0.0]},
        segments=[{"type": "hold", "duration_s": 3.0}],
        sim={"wind_gear": 0, "disturbance": "none", "seed": 3, "turbulence": False},
        safety={"geofence": {"shape": "cylinder", "radius_m": 5.0, "max_altitude_m": 4.0},
                "min_altitude_m": 0.5, "max_speed_m_s": 1.0, "max_tilt_deg": 25.0})


@pytest.mark.integration
def test_an_unwritable_log_folder_is_refused_before_connecting(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "uam_offboard", "fly",
                        str(REPO / "missions" / "hover.yaml"), "--connect",
                        "udpin://127.0.0.1:9", "--quiet", "--log-dir",
                        str(tmp_path / "file" / "logs")],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    took = time.monotonic() - t0
    assert r.returncode == 3, r.stderr
    assert r.stdout == "" and len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("uam-offboard fly: refused: log folder ")
    assert "is not writable" in r.stderr
    assert took < 15.0, "it waited for a vehicle (the connect timeout is 15 s)"


def _mount_tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


@pytest.mark.integration
def test_a_disk_that_fills_mid_flight_is_loud_and_the_flight_ends_normally(tmp_path):
    """A real full filesystem: the log folder is a 640 KiB tmpfs, full a few seconds into
    the flight. The flight still completes and lands, the summary (elsewhere) is written,
    it names the fault, and the exit code is 6."""
    logs = tmp_path / "logs"
    if not _mount_tmpfs(logs, "640k"):
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        summary = tmp_path / "summary.json"
        r = subprocess.run([sys.executable, "-m", "uam_offboard", "fly",
                            str(_hover_mission(tmp_path)), "--sim", "--quiet", "--log-dir",
                            str(logs), "--summary", str(summary)],
                           capture_output=True, text=True, timeout=240, cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
        assert r.returncode == 6, (r.returncode, r.stderr[-3000:])
        doc = json.loads(summary.read_text())
        assert doc["completed"] is True and doc["exit_code"] == 6
        assert "No space left on device" in doc["flight_log_fault"]
        assert doc["flight_log_io"]["lost_chunks"] > 0      # counted, not waited for
        assert "the flight log is incomplete" in doc["end"]
        assert doc["failsafes"] == []
        assert "flight log is incomplete" in r.stderr
        ulg = Path(doc["flight_log"]).with_suffix(".ulg")
        d = read_flight_log(ulg)            # what reached the disk still reads
        assert len(d) > 0
    finally:
        subprocess.run(["umount", str(logs)], check=False)


@pytest.mark.integration
def test_an_injected_write_error_shows_at_once_in_the_dashboard_and_events(tmp_path):
    """The disk thread's writes to the ULog start failing in tracking: within a tick or two
    the dashboard and the events say so; the flight goes on, lands, exit 6."""
    import asyncio

    from uam_offboard.app.dashboard import Dashboard
    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams
    from uam_offboard.sim.launch import free_udp_port, run_sim_process

    state: dict = {}

    def failing_write(fd, view):
        if fd == state.get("fd"):
            state.setdefault("first_error_s", time.monotonic())
            raise OSError(5, "Input/output error")
        return os.write(fd, view)

    def hook(runner: FlightRunner, t_s: float) -> None:
        if "fd" not in state and runner.phase == Phase.TRACKING:
            state["fd"] = next(f.fd for f in runner.flight_log._files if f.path.suffix == ".ulg")
            runner.flight_log._disk._write = failing_write
        if "first_error_s" in state and "noted_s" not in state and any(
                "FLIGHT LOG FAULT" in w for w in runner.dash.view.warnings):
            state["noted_s"] = time.monotonic()

    mission = load_mission(_hover_mission(tmp_path))
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs,
                         args=["--wind", "0", "--disturbance", "none"]):
        opts = FlyOptions(connect=f"udpin://127.0.0.1:{port}", log_dir=str(tmp_path / "logs"),
                          quiet=True, handle_sigint=False)
        runner = FlightRunner(mission, opts, params=UamParams.paper(),
                              dashboard=Dashboard(enabled=False), tick_hook=hook)
        summary = asyncio.run(runner.run())
    assert summary["exit_code"] == 6, summary["end"]
    assert summary["completed"] and runner.flight.machine.landed   # the flight core's
    assert summary["flight_log_fault"].startswith("write error on ")
    assert ".ulg: Input/output error (errno 5)" in summary["flight_log_fault"]
    # the loop polls FlightLog.fault every tick: noted within the disk thread's next hand-off
    # (0.5 s of record time) plus a tick - not at close
    assert state["noted_s"] - state["first_error_s"] < 1.0
    d = read_flight_log(runner.flight_log.paths["csv"])     # the CSV was not hit
    fault_ev = [e for e in d.events if e.text.startswith("flight log fault: write error on")]
    assert len(fault_ev) == 1 and fault_ev[0].level == "error"
    tracking_end = max(e.t_s for e in d.events if e.text.startswith("tracking complete"))
    assert fault_ev[0].t_s < tracking_end      # said during the flight, not after it
    assert d.complete and any(e.text.startswith("landed and disarmed") for e in d.events)
