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
