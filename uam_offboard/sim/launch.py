"""Start the sim as a child process and wait until it is ready (tests, benchmarks, ``fly --sim``).

    from uam_offboard.sim.launch import free_udp_port, run_sim_process
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs, args=["--speed", "2"]) as sim:
        ...  # MAVSDK: udpin://127.0.0.1:{port}; sim.ready["offboard_local"][0] etc.
    sim.stats  # the child's final STATS (counters), once it has stopped

:class:`ScriptClient` is a small pymavlink client for scripts, tests and benchmarks: it listens
where the sim sends (``udpin``), waits for messages and acks, and drives lockstep
(``release(t_ms)`` sends the SYSTEM_TIME that lets the sim run to ``t_ms``).

The child is ``python -m uam_offboard sim --offboard-port P --gcs-port G
--offboard-local-port 0 --gcs-local-port 0 --quiet ARGS...`` (local ports are left to the OS
unless ``args`` sets them). Leaving the block stops it: SIGINT, then SIGKILL after
``stop_timeout_s``. A child that exits or stays silent before its READY line raises
:class:`~uam_offboard.errors.LinkError` with the tail of its stderr.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path

from uam_offboard.errors import LinkError

__all__ = ["free_udp_port", "run_sim_process", "SimProcess", "parse_ready_line", "ScriptClient",
           "sim_settings_args"]

_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def sim_settings_args(path: str | Path) -> list[str]:
    """``--config FILE`` for the child sim, after reading and checking ``FILE`` here (a
    :class:`~uam_offboard.errors.ConfigError` naming the file, the key and its line), so a
    bad settings file stops ``fly --sim --sim-config`` before any process starts."""
    from uam_offboard.sim.server import load_sim_settings

    load_sim_settings(path)
    return ["--config", str(Path(path).resolve())]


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
                    timeout_s: float = 90.0, stop_timeout_s: float = 5.0,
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
    cmd += ["--exit-with-parent", str(os.getpid())]
    cmd += args
    env = dict(os.environ)
    env["PYTHONPATH"] = _PACKAGE_ROOT + (os.pathsep + env["PYTHONPATH"]
                                         if env.get("PYTHONPATH") else "")
    fd, err_name = tempfile.mkstemp(prefix="uam-sim-", suffix=".stderr")
    err_path = Path(err_name)
    with os.fdopen(fd, "wb") as err:
        # its own session: a terminal's Ctrl-C goes to the app alone, which then lands the
        # vehicle it is flying and only afterwards stops the sim; --exit-with-parent ends
        # the sim if the app dies without stopping it (kill -9)
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=err, text=True, env=env, start_new_session=True)
    handle = SimProcess(proc, err_path)
    try:
        handle.wait_ready(timeout_s)
        yield handle
    finally:
        handle.stop(stop_timeout_s)
        with contextlib.suppress(OSError):
            err_path.unlink()


# --------------------------------------------------------------------------- script client
class ScriptClient:
    """A pymavlink client bound where the sim sends (like ``udpin://host:port``).

    Not thread-safe; one per link. Every received message goes to :attr:`last` (type ->
    last message), to :attr:`recent` (the last 5000, for :meth:`find`) and to the caller of
    :meth:`recv` / :meth:`wait`.
    """

    def __init__(self, port: int, *, host: str = "127.0.0.1", sysid: int = 245,
                 compid: int = 190, target_system: int = 1):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self.mavlink = mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):     # best effort; the kernel caps it at rmem_max
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((host, port))
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._decoder = mavlink.MAVLink(None)
        self.target_system = target_system
        self.remote: tuple[str, int] | None = None
        self.last: dict[str, object] = {}
        self.recent: deque = deque(maxlen=5000)
        self._pending: deque = deque(maxlen=50_000)

    @property
    def port(self) -> int:
        """The port it is bound to (``ScriptClient(0)``: the one the OS picked, held from
        the bind on, so no other process can take it between choosing and binding)."""
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> ScriptClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def recv(self, timeout_s: float = 0.0) -> list:
        """Messages that arrive within ``timeout_s`` (at least one datagram if any)."""
        if self._pending:
            out = list(self._pending)
            self._pending.clear()
            return out
        self.sock.settimeout(timeout_s if timeout_s > 0 else 0.0)
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, TimeoutError):
                return out
            self.remote = addr
            msgs = self._decoder.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                    continue
                if m.get_srcSystem() != self.target_system:
                    continue
                self.last[m.get_type()] = m
                self.recent.append(m)
                out.append(m)
            self.sock.settimeout(0.0)

    def wait(self, predicate, timeout_s: float = 5.0):
        """The first message for which ``predicate(msg)`` holds, or LinkError."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"no matching message within {timeout_s:g} s")
            batch = self.recv(min(left, 0.2))
            for i, m in enumerate(batch):
                if predicate(m):
                    self._pending.extend(batch[i + 1:])   # not lost for the next call
                    return m

    def find(self, predicate):
        """The latest already received message for which ``predicate(msg)`` holds, or None."""
        for m in reversed(self.recent):
            if predicate(m):
                return m
        return None

    def wait_type(self, msg_type: str, timeout_s: float = 5.0):
        return self.wait(lambda m: m.get_type() == msg_type, timeout_s)

    def drain(self) -> None:
        """Read what the socket holds into the pending queue, so that a full receive buffer
        cannot drop the reply to what is sent next (telemetry keeps arriving meanwhile)."""
        pending = list(self._pending)
        self._pending.clear()
        self._pending.extend(pending + self.recv(0.0))

    def send(self, msg) -> None:
        if self.remote is None:
            self.wait_type("HEARTBEAT")
        self.drain()
        self.sock.sendto(msg.pack(self.mav), self.remote)
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def send_bytes(self, data: bytes) -> None:
        if self.remote is None:
            self.wait_type("HEARTBEAT")
        self.sock.sendto(data, self.remote)

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG with up to 7 params; returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mavlink.MAVLink_command_long_message(
            self.target_system, 1, command, 0, *p))
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                        timeout_s)
        return ack.result

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(self.mavlink.MAV_CMD_DO_SET_MODE,
                            self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def arm(self, arm: bool = True) -> int:
        return self.command(self.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def attitude_setpoint(self, q_ned_frd=(1.0, 0.0, 0.0, 0.0), thrust_norm: float = 0.5,
                          t_ms: int = 0) -> None:
        self.send(self.mavlink.MAVLink_set_attitude_target_message(
            int(t_ms), self.target_system, 1, 7, [float(x) for x in q_ned_frd], 0.0, 0.0, 0.0,
            float(thrust_norm)))

    def position_setpoint(self, pos_ned_m, yaw_rad: float = math.nan, t_ms: int = 0) -> None:
        mask = 0xDF8 if math.isnan(yaw_rad) else 0x9F8
        self.send(self.mavlink.MAVLink_set_position_target_local_ned_message(
            int(t_ms), self.target_system, 1, self.mavlink.MAV_FRAME_LOCAL_NED, mask,
            *[float(x) for x in pos_ned_m], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0 if math.isnan(yaw_rad) else float(yaw_rad), 0.0))

    def release(self, t_ms: int) -> None:
        """Lockstep: let the sim run to ``t_ms`` (SYSTEM_TIME.time_boot_ms)."""
        self.send(self.mavlink.MAVLink_system_time_message(0, int(t_ms)))

    def param(self, name: str, timeout_s: float = 3.0) -> float:
        """PARAM_REQUEST_READ -> the value (int params decoded from PX4's byte-wise form)."""
        self.send(self.mavlink.MAVLink_param_request_read_message(
            self.target_system, 1, name.encode(), -1))
        pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                       timeout_s)
        return _decode_param(pv, self.mavlink)

    def set_param(self, name: str, value: float, *, integer: bool = False,
                  timeout_s: float = 3.0) -> float:
        mav = self.mavlink
        if integer:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            typ = mav.MAV_PARAM_TYPE_INT32
        else:
            wire, typ = float(value), mav.MAV_PARAM_TYPE_REAL32
        self.send(mav.MAVLink_param_set_message(self.target_system, 1, name.encode(), wire,
                                                typ))
        pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                       timeout_s)
        return _decode_param(pv, mav)


def _decode_param(pv, mav) -> float:
    if pv.param_type == mav.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", pv.param_value))[0])
    return float(pv.param_value)
