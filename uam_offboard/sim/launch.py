"""Start the sim as a child process and wait until it is ready (tests, benchmarks, ``fly --sim``).

    from uam_offboard.sim.launch import free_udp_port, run_sim_process
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs, args=["--speed", "2"]) as sim:
        ...  # MAVSDK: udpin://127.0.0.1:{port}; sim.ready["offboard_local"][0] etc.
    sim.stats  # the child's final STATS (counters), once it has stopped

The child is ``python -m uam_offboard sim --offboard-port P --gcs-port G
--offboard-local-port 0 --gcs-local-port 0 --quiet ARGS...`` (local ports are left to the OS
unless ``args`` sets them). Leaving the block stops it: SIGINT, then SIGKILL after
``stop_timeout_s``. A child that exits or stays silent before its READY line raises
:class:`~uam_offboard.errors.LinkError` with the tail of its stderr.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from uam_offboard.errors import LinkError

__all__ = ["free_udp_port", "run_sim_process", "SimProcess", "parse_ready_line"]

_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def parse_ready_line(line: str) -> dict[str, list[int] | str]:
    """``READY offboard=1,2 gcs=3 ... mode=speed1`` -> {"offboard": [1, 2], ..., "mode": ...}."""
    out: dict[str, list[int] | str] = {}
    for tok in line.split()[1:]:
        key, _, val = tok.partition("=")
        if key == "mode":
            out[key] = val
        else:
            out[key] = [int(x) for x in val.split(",")] if key != "instances" else [int(val)]
    return out


class SimProcess:
    """Handle on a running sim child (see the module docstring)."""

    def __init__(self, proc: subprocess.Popen, stderr_path: Path):
        self.proc = proc
        self.stderr_path = stderr_path
        self.ready: dict = {}
        self.stats: dict | None = None
        self.lines: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name="sim-stdout", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def offboard_port(self) -> int:
        return self.ready["offboard"][0]

    @property
    def gcs_port(self) -> int:
        return self.ready["gcs"][0]

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith("STATS "):
                self.stats = json.loads(line[6:])
            self._lines.put(line)
        self._lines.put(None)

    def wait_ready(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"sim did not print READY within {timeout_s:g} s"
                                f"{self.stderr_tail()}")
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                self.proc.wait()
                raise LinkError(f"sim exited with code {self.proc.returncode} before READY"
                                f"{self.stderr_tail()}")
            if line.startswith("READY "):
                self.ready = parse_ready_line(line)
                return self.ready

    def stderr_tail(self, n: int = 15) -> str:
        try:
            text = self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""
        tail = "\n".join(text.splitlines()[-n:])
        return f"; its stderr ends with:\n{tail}" if tail else ""

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGINT, then SIGKILL after ``timeout_s``; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode


@contextlib.contextmanager
def run_sim_process(*, offboard_port: int, gcs_port: int, args: Sequence[str] = (),
                    timeout_s: float = 10.0, stop_timeout_s: float = 5.0,
                    python: str = sys.executable, quiet: bool = True) -> Iterator[SimProcess]:
    """Run ``uam-offboard sim`` as a child until the block ends (see the module docstring)."""
    args = [str(a) for a in args]
    cmd = [python, "-m", "uam_offboard", "sim", "--offboard-port", str(offboard_port),
           "--gcs-port", str(gcs_port)]
    if "--offboard-local-port" not in args:
        cmd += ["--offboard-local-port", "0"]
    if "--gcs-local-port" not in args:
        cmd += ["--gcs-local-port", "0"]
    if quiet and "--quiet" not in args:
        cmd.append("--quiet")
    cmd += args
    env = dict(os.environ)
    env["PYTHONPATH"] = _PACKAGE_ROOT + (os.pathsep + env["PYTHONPATH"]
                                         if env.get("PYTHONPATH") else "")
    fd, err_name = tempfile.mkstemp(prefix="uam-sim-", suffix=".stderr")
    err_path = Path(err_name)
    with os.fdopen(fd, "wb") as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=err, text=True, env=env)
    handle = SimProcess(proc, err_path)
    try:
        handle.wait_ready(timeout_s)
        yield handle
    finally:
        handle.stop(stop_timeout_s)
        with contextlib.suppress(OSError):
            err_path.unlink()
