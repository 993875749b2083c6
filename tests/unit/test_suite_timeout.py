"""A suite that holds under load (issue 11, item 9): a hung test fails after the per-test
timeout instead of hanging CI, its fixtures still stop what it started, and the CPU hog used
to load the machine is bounded and leaves nothing behind."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) is gone for our purpose
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return True


def test_the_project_sets_a_per_test_timeout(pytestconfig):
    if not pytestconfig.pluginmanager.has_plugin("timeout"):
        pytest.skip("pytest-timeout not installed")
    assert 60 <= float(pytestconfig.getini("timeout")) <= 900
    assert pytestconfig.getini("timeout_method") == "signal"


def test_a_hung_test_fails_and_its_fixtures_clean_up(tmp_path):
    """In a child pytest with the project's method and a 2 s timeout: a test stuck in a
    wait fails with pytest-timeout's message, and the fixture's child process is stopped."""
    pidfile = tmp_path / "child.pid"
    (tmp_path / "pytest.ini").write_text("[pytest]\ntimeout = 2\ntimeout_method = signal\n")
    (tmp_path / "test_hang.py").write_text(textwrap.dedent(f"""
        import subprocess, time
        import pytest

        @pytest.fixture
        def child():
            p = subprocess.Popen(["sleep", "600"])
            open({str(pidfile)!r}, "w").write(str(p.pid))
            yield p
            p.terminate()
            p.wait()

        def test_hangs(child):
            time.sleep(120)
    """))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(tmp_path / "test_hang.py")], cwd=tmp_path, capture_output=True,
                          text=True, timeout=100)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Timeout" in proc.stdout and "1 failed" in proc.stdout
    assert not _alive(int(pidfile.read_text()))


def _hog(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "cpu_hog.py"), *args],
                          capture_output=True, text=True, timeout=timeout)


def _pids(stderr: str) -> list[int]:
    m = re.search(r"pids \[([\d, ]+)\]", stderr)
    assert m, stderr
    return [int(x) for x in m.group(1).split(",")]


def test_cpu_hog_stops_by_itself_and_leaves_nothing():
    proc = _hog("--procs", "2", "--seconds", "0.5")
    assert proc.returncode == 0, proc.stderr
    pids = _pids(proc.stderr)
    assert len(pids) == 2 and not any(_alive(p) for p in pids)


def test_cpu_hog_around_a_command_returns_its_exit_code():
    proc = _hog("--procs", "1", "--", sys.executable, "-c", "import sys; sys.exit(3)")
    assert proc.returncode == 3
    assert not any(_alive(p) for p in _pids(proc.stderr))


def test_cpu_hog_refuses_unbounded_runs():
    assert _hog("--seconds", "0").returncode == 2
    assert _hog("--seconds", "1e9").returncode == 2
    assert _hog("--procs", "0").returncode == 2


def test_machine_lag_sees_a_stalled_thread(machine_lag):
    """The probe measures what the machine delivers: while one long C call holds the GIL
    (a big power, which never releases it) the probe thread cannot wake, and its lateness
    covers most of that call."""
    import time

    time.sleep(0.05)
    assert machine_lag.samples > 0
    t0 = time.monotonic()
    _ = 7 ** 600_000          # ~0.1-0.3 s in C, GIL held
    held_s = time.monotonic() - t0
    time.sleep(0.05)
    assert held_s > 0.02
    assert machine_lag.worst_s >= 0.5 * (held_s - machine_lag.period_s)
