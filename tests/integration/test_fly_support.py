"""Support for the ``uam-offboard fly`` integration tests (imported by test_fly_*.py):

- :class:`GcsMonitor`: an independent observer on the sim's GCS link (pymavlink, its own
  thread): every HEARTBEAT (armed, PX4 mode) and EXTENDED_SYS_STATE with its receive time;
- :class:`LinkProxy`: a UDP relay between the sim's offboard link and the app, which can drop
  either direction for a while (stale telemetry, lost link) and records what the app sent
  (:meth:`LinkProxy.uplink_messages`) - the app and the sim are unmodified;
- :meth:`GcsMonitor.send_command`: the pilot's COMMAND_LONG from the GCS link (a real
  pymavlink client on the sim's GCS port, as QGroundControl would send it);
- :func:`write_mission`: a shipped mission shortened for a fast test (a tmp YAML file).

The module also holds one sanity test of the proxy itself.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
import time
from pathlib import Path

import pytest
import yaml

from uam_offboard.sim.launch import ScriptClient, free_udp_port

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"

# PX4 custom modes (main << 16 | sub << 24)
MODE_HOLD = (4 << 16) | (3 << 24)
MODE_LAND = (4 << 16) | (6 << 24)
MODE_TAKEOFF = (4 << 16) | (2 << 24)
MODE_OFFBOARD = 6 << 16
MODE_POSCTL = 3 << 16


class GcsMonitor(threading.Thread):
    """Records the sim's HEARTBEATs and landed states seen on the GCS link."""

    def __init__(self, gcs_port: int):
        super().__init__(name="gcs-monitor", daemon=True)
        self.client = ScriptClient(gcs_port)
        self.heartbeats: list[tuple[float, int, bool]] = []   # (t, custom_mode, armed)
        self.landed: list[tuple[float, int]] = []
        self.arm_q: list[tuple[float, float, float]] = []
        self.acks: list[tuple[float, int, int]] = []           # (t, command, result)
        self.texts: list[tuple[float, str]] = []
        self._quit = threading.Event()
        self._q1 = None
        self.sticks: tuple[int, int, int, int] | None = None   # MANUAL_CONTROL x, y, z, r

    def hold_sticks(self, x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> None:
        """Be a pilot with a transmitter: from now on send MANUAL_CONTROL (centred sticks by
        default, throttle mid = hold altitude) about every 50 ms, as PX4 needs before it
        accepts POSCTL/ALTCTL (mode_req_manual_control) and to keep them (COM_RC_LOSS_T)."""
        self.sticks = (int(x), int(y), int(z), int(r))

    def _send_sticks(self) -> None:
        c = self.client
        if self.sticks is None or c.remote is None:
            return
        msg = c.mavlink.MAVLink_manual_control_message(1, *self.sticks, 0)
        c.sock.sendto(msg.pack(c.mav), c.remote)
        c.mav.seq = (c.mav.seq + 1) & 0xFF

    def run(self) -> None:
        while not self._quit.is_set():
            self._send_sticks()
            for m in self.client.recv(0.05):
                t = time.monotonic()
                kind = m.get_type()
                if kind == "HEARTBEAT":
                    self.heartbeats.append((t, int(m.custom_mode), bool(m.base_mode & 128)))
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed.append((t, int(m.landed_state)))
                elif kind == "COMMAND_ACK":
                    self.acks.append((t, int(m.command), int(m.result)))
                elif kind == "STATUSTEXT":
                    txt = m.text.decode() if isinstance(m.text, bytes) else m.text
                    self.texts.append((t, txt.rstrip("\x00")))
                elif kind == "NAMED_VALUE_FLOAT":
                    name = m.name.decode() if isinstance(m.name, bytes) else m.name
                    name = name.rstrip("\x00")
                    if name == "ARM_Q1":
                        self._q1 = m.value
                    elif name == "ARM_Q2" and self._q1 is not None:
                        self.arm_q.append((t, float(self._q1), float(m.value)))

    def stop(self) -> None:
        self._quit.set()
        self.join(2.0)
        self.client.close()

    def send_command(self, command: int, *params: float) -> float:
        """One COMMAND_LONG from this GCS client (its own socket; the ack is recorded by the
        monitor thread in :attr:`acks`). Returns the send time."""
        c = self.client
        self.wait_for(lambda: c.remote is not None, 5.0, "the sim's GCS link")
        p = list(params) + [0.0] * (7 - len(params))
        msg = c.mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
        t = time.monotonic()
        c.sock.sendto(msg.pack(c.mav), c.remote)
        c.mav.seq = (c.mav.seq + 1) & 0xFF
        return t

    def ack_of(self, command: int, after: float, timeout_s: float = 3.0) -> int:
        self.wait_for(lambda: any(t >= after and c == command for t, c, _ in self.acks),
                      timeout_s, f"the COMMAND_ACK of {command}")
        return next(r for t, c, r in self.acks if t >= after and c == command)

    def __enter__(self) -> GcsMonitor:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ queries
    def first_time(self, mode: int, after: float = 0.0) -> float | None:
        for t, m, _ in self.heartbeats:
            if t >= after and m == mode:
                return t
        return None

    def mode_at(self, t: float) -> int | None:
        """The mode of the last heartbeat received at or before ``t``."""
        mode = None
        for tt, m, _ in self.heartbeats:
            if tt > t:
                break
            mode = m
        return mode

    def changes_after(self, t: float) -> list[int]:
        """The modes the vehicle went through after ``t`` (not counting the one at ``t``)."""
        modes = self.modes_after(t)
        while modes and modes[0] == self.mode_at(t):
            modes.pop(0)
        return modes

    def modes_after(self, after: float) -> list[int]:
        out = []
        for t, m, _ in self.heartbeats:
            if t >= after and (not out or out[-1] != m):
                out.append(m)
        return out

    @property
    def armed_now(self) -> bool | None:
        return self.heartbeats[-1][2] if self.heartbeats else None

    @property
    def ever_armed(self) -> bool:
        return any(a for _, _, a in self.heartbeats)

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; "
                                     f"modes seen: {[hex(m) for m in self.modes_after(0)]}")
            time.sleep(0.02)


class LinkProxy(threading.Thread):
    """UDP relay: sim (sends to ``sim_side_port``) <-> app (listens on ``app_port``).

    ``drop(down_s=..., up_s=...)`` drops vehicle->app (downlink) and/or app->vehicle
    (uplink) datagrams for that long from now."""

    def __init__(self, app_port: int):
        super().__init__(name="link-proxy", daemon=True)
        self.app_port = app_port
        self.sim_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_side.bind(("127.0.0.1", 0))
        self.sim_side_port = self.sim_side.getsockname()[1]
        self.app_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.app_side.bind(("127.0.0.1", 0))
        self.sim_addr = None
        self._down_until = 0.0
        self._up_until = 0.0
        self._quit = threading.Event()
        self.dropped_down = 0
        self.dropped_up = 0
        self.uplink: list[tuple[float, bytes]] = []     # (receive time, datagram) app -> sim

    def drop(self, *, down_s: float = 0.0, up_s: float = 0.0) -> float:
        now = time.monotonic()
        self._down_until = now + down_s
        self._up_until = now + up_s
        return now

    def run(self) -> None:
        socks = [self.sim_side, self.app_side]
        while not self._quit.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            now = time.monotonic()
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.sim_side:
                    self.sim_addr = addr
                    if now < self._down_until:
                        self.dropped_down += 1
                        continue
                    with contextlib.suppress(OSError):
                        self.app_side.sendto(data, ("127.0.0.1", self.app_port))
                else:
                    self.uplink.append((now, data))
                    if now < self._up_until or self.sim_addr is None:
                        self.dropped_up += 1
                        continue
                    with contextlib.suppress(OSError):
                        self.sim_side.sendto(data, self.sim_addr)

    def uplink_messages(self) -> list[tuple[float, object]]:
        """Every MAVLink message the app sent, with the time the proxy got it."""
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        dec = mavlink.MAVLink(None)
        dec.robust_parsing = True
        out = []
        for t, data in list(self.uplink):
            for m in dec.parse_buffer(data) or []:
                if m.get_type() not in ("BAD_DATA", "UNKNOWN"):
                    out.append((t, m))
        return out

    def stop(self) -> None:
        self._quit.set()
        self.join(2.0)
        self.sim_side.close()
        self.app_side.close()

    def __enter__(self) -> LinkProxy:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def write_mission(tmp_path: Path, base: str, name: str | None = None, **changes) -> Path:
    """``missions/<base>.yaml`` with top-level keys replaced (nested dicts merged)."""
    data = yaml.safe_load((MISSIONS / f"{base}.yaml").read_text())
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    data["name"] = name or f"{base}-test"
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def fly_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


@pytest.mark.integration
def test_proxy_relays_both_ways_and_drops_on_request():
    app = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    app_port = free_udp_port()
    app.bind(("127.0.0.1", app_port))
    app.settimeout(1.0)
    sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim.bind(("127.0.0.1", 0))
    sim.settimeout(1.0)
    with LinkProxy(app_port) as proxy:
        sim.sendto(b"down", ("127.0.0.1", proxy.sim_side_port))
        data, from_proxy = app.recvfrom(100)
        assert data == b"down"
        app.sendto(b"up", from_proxy)
        assert sim.recvfrom(100)[0] == b"up"
        proxy.drop(down_s=0.3)
        sim.sendto(b"lost", ("127.0.0.1", proxy.sim_side_port))
        with pytest.raises(TimeoutError):
            app.settimeout(0.2)
            app.recvfrom(100)
        assert proxy.dropped_down == 1
    app.close()
    sim.close()
