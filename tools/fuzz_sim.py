"""Fuzz every MAVLink port of ``uam-offboard sim`` with hostile datagrams, then fly it.

    python tools/fuzz_sim.py                      # 100,000 datagrams, seed 1, JSON on stdout
    python tools/fuzz_sim.py --count 20000 --seed 3 --json fuzz.json --speed 2

What it does (docs/simulator.md, "Hostile packets"):

1. starts the sim as a child process (``run_sim_process``, free ports) and listens on both of
   its client ports (offboard and GCS, like MAVSDK and QGC: ``udpin``);
2. sends ``--count`` datagrams, spread over every port of the sim, from a pool of sockets with
   random source ports (and from the client ports themselves): random bytes, truncated
   frames, bad CRCs, unknown message ids, garbage around frames, signed frames, and valid-CRC
   MAVLink 1 and 2 frames of every message id of the dialect with random payloads (NaN, inf,
   +-0, huge, denormal and ordinary values; real command ids, parameter names and enum values
   half of the time), from random system/component ids, addressed to the vehicle (its sysid
   or broadcast) half of the time so that they reach the handlers. Flow control: after every
   batch a PING on each port, answered only once the sim has read the batch (no kernel drops
   go uncounted);
3. watches, from the client ports, that the sim keeps sending HEARTBEATs (the largest gap is
   reported) and that every position/attitude it reports stays finite;
4. afterwards: restores what valid commands may legitimately have changed (stream intervals,
   parameters; lands and waits for disarm if the fuzz armed it — all reported), then a fresh
   MAVSDK client (native ``mavsdk`` 4.x) connects, arms, flies offboard to 1.5 m and lands;
5. stops the sim (SIGINT) and reports its counters (STATS): what was dropped, by kind.

The result is one JSON object (``--json PATH`` or stdout); the exit code is 0 when the sim
stayed up, kept its heartbeat, stayed finite, had no contained handler exception and the
flight worked, else 1. ``tests/integration/test_sim_fuzz.py`` runs a smaller count in CI.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.sim.commander import PARAM_SPECS  # noqa: E402
from uam_offboard.sim.endpoint import STREAMABLE  # noqa: E402
from uam_offboard.sim.launch import free_udp_port, run_sim_process  # noqa: E402

KINDS = ("random_bytes", "truncated", "bad_crc", "unknown_id", "garbage_around", "signed",
         "v1_valid", "v2_valid", "v2_multi")
# the share of each kind (valid frames dominate: they are what reaches the handlers)
KIND_WEIGHTS = np.array([1, 1, 1, 0.5, 0.5, 0.5, 2, 4, 1], dtype=float)
PING_SEQ_BASE = 0xF000_0000            # our flow-control PINGs (fuzz PINGs use others)
FLOAT32_MAX = 3.4028234e38


# --------------------------------------------------------------------------- generator
class FrameFuzzer:
    """Seeded generator of hostile datagrams for a vehicle with system id ``sysid``."""

    def __init__(self, seed: int, sysid: int = 1):
        self.rng = np.random.default_rng(seed)
        self.sysid = sysid
        self.classes = [mavlink.mavlink_map[k] for k in sorted(mavlink.mavlink_map)]
        self.v1_classes = [c for c in self.classes if c.id < 256]
        self.param_names = [s.name.encode() for s in PARAM_SPECS]
        self.enum_values = {name: [int(v) for v in vals if v < 2**32]
                            for name, vals in mavlink.enums.items()}
        self.mavs = [mavlink.MAVLink(None, srcSystem=1, srcComponent=1) for _ in range(4)]
        self.signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.signer.signing.secret_key = self.rng.bytes(32)     # a key the sim never knows
        self.signer.signing.link_id = 1
        self.signer.signing.timestamp = 1
        self.signer.signing.sign_outgoing = True
        self.generated = dict.fromkeys(KINDS, 0)
        self.per_msg_id: dict[int, int] = {}
        self.pack_failures = 0

    # ---------------------------------------------------------------- values
    def _float(self, double: bool = False) -> float:
        r = self.rng
        k = r.integers(0, 10)
        if k == 0:
            return math.nan
        if k == 1:
            return math.inf if r.random() < 0.5 else -math.inf
        if k == 2:
            return 0.0 if r.random() < 0.5 else -0.0
        if k == 3:
            big = 1e300 if double else FLOAT32_MAX
            return float(r.choice([big, -big, 1e30, -1e30, 1e10]))
        if k == 4:
            return float(r.choice([1e-45, -1e-45, 1e-39, 5e-324 if double else 1e-45]))
        if k == 5:
            return float(r.integers(-3, 4))
        return float(r.uniform(-20.0, 20.0))

    def _int(self, typ: str, field_name: str, enum: str | None) -> int:
        r = self.rng
        bits = int("".join(ch for ch in typ if ch.isdigit()) or 8)
        signed = not typ.startswith("u") and typ != "char"
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        if field_name == "target_system":
            k = r.random()
            return self.sysid if k < 0.5 else (0 if k < 0.75 else int(r.integers(0, 256)))
        if field_name == "target_component":
            k = r.random()
            return 1 if k < 0.5 else (0 if k < 0.75 else int(r.integers(0, 256)))
        if enum and self.enum_values.get(enum) and r.random() < 0.5:
            v = int(r.choice(self.enum_values[enum]))
            if lo <= v <= hi:
                return v
        k = r.integers(0, 4)
        if k == 0:
            return int([lo, hi, 0, 1, lo + 1, hi - 1][int(r.integers(0, 6))])
        if k == 1:
            return int(r.integers(0, min(hi, 16) + 1))
        return lo + int.from_bytes(r.bytes(bits // 8), "little") % (hi - lo + 1)

    def _field(self, cls, name: str, typ: str, length: int):
        r = self.rng
        enum = getattr(cls, "fieldenums_by_name", {}).get(name)
        if typ == "char":
            if name == "param_id" and r.random() < 0.5:
                return bytes(r.choice(self.param_names))
            n = int(r.integers(0, length + 1))
            return bytes(r.integers(0, 256, n, dtype=np.uint8))
        if typ in ("float", "double"):
            if length:
                return [self._float(typ == "double") for _ in range(length)]
            return self._float(typ == "double")
        if length:
            return [self._int(typ, name, enum) for _ in range(length)]
        return self._int(typ, name, enum)

    def message(self, cls):
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        args = [self._field(cls, n, t, lengths[n])
                for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
        return cls(*args)

    def frame(self, *, v1: bool = False, signed: bool = False) -> bytes | None:
        """One valid-CRC frame of a random message id with a random payload (or None);
        ``signed``: MAVLink 2 with a signature (of a key the sim does not have)."""
        r = self.rng
        pool = self.v1_classes if v1 else self.classes
        cls = pool[int(r.integers(0, len(pool)))]
        mav = self.signer if signed else self.mavs[int(r.integers(0, len(self.mavs)))]
        mav.srcSystem = int(r.integers(0, 256))
        mav.srcComponent = int(r.integers(0, 256))
        try:
            buf = self.message(cls).pack(mav, force_mavlink1=v1)
        except (struct.error, OverflowError, ValueError, TypeError):
            self.pack_failures += 1
            return None
        mav.seq = (mav.seq + 1) & 0xFF
        self.per_msg_id[cls.id] = self.per_msg_id.get(cls.id, 0) + 1
        return buf

    def _valid(self, v1: bool = False, signed: bool = False) -> bytes:
        while True:
            f = self.frame(v1=v1, signed=signed)
            if f is not None:
                return f

    # ---------------------------------------------------------------- datagrams
    def datagram(self) -> bytes:
        r = self.rng
        kind = KINDS[int(r.choice(len(KINDS), p=KIND_WEIGHTS / KIND_WEIGHTS.sum()))]
        self.generated[kind] += 1
        if kind == "random_bytes":
            return r.bytes(int(r.integers(1, 300)))
        if kind == "truncated":
            f = self._valid(v1=r.random() < 0.3)
            return f[:int(r.integers(1, len(f)))]
        if kind == "bad_crc":
            b = bytearray(self._valid(v1=r.random() < 0.3))
            j = int(r.integers(1, len(b)))
            b[j] ^= 1 << int(r.integers(0, 8))
            return bytes(b)
        if kind == "unknown_id":
            b = bytearray(self._valid())
            while True:
                mid = int(r.integers(0, 2**24))
                if mid not in mavlink.mavlink_map:
                    break
            b[7:10] = mid.to_bytes(3, "little")
            return bytes(b)
        if kind == "garbage_around":
            return r.bytes(int(r.integers(0, 20))) + self._valid() + r.bytes(
                int(r.integers(0, 20)))
        if kind == "signed":
            if r.random() < 0.5:
                return self._valid(signed=True)  # signed by pymavlink: CRC good
            b = bytearray(self._valid())
            b[2] |= 0x01                     # the flag set afterwards: CRC bad, 13 bytes follow
            return bytes(b) + r.bytes(13)
        if kind == "v1_valid":
            return self._valid(v1=True)
        if kind == "v2_valid":
            return self._valid()
        return b"".join(self._valid(v1=r.random() < 0.2) for _ in range(int(r.integers(2, 6))))


# --------------------------------------------------------------------------- listener
class Listener:
    """A client port (``udpin``): records the sim's HEARTBEATs, PING answers and whether
    every position and attitude it reports is finite."""

    def __init__(self, port: int, sysid: int = 1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.port = port
        self.sysid = sysid
        self.parser = mavlink.MAVLink(None)
        self.heartbeats: list[float] = []
        self.pings: set[int] = set()
        self.nonfinite = 0
        self.state_msgs = 0
        self.last: dict[str, object] = {}
        self.remote: tuple[str, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            now = time.monotonic()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - the sim's own output should parse; count it
                self.nonfinite += 1
                continue
            for m in msgs:
                if m.get_srcSystem() != self.sysid:
                    continue
                typ = m.get_type()
                with self._lock:
                    self.last[typ] = m
                    if typ == "HEARTBEAT":
                        self.heartbeats.append(now)
                        self.remote = addr
                    elif typ == "PING" and m.seq >= PING_SEQ_BASE:
                        self.pings.add(m.seq)
                    elif typ in ("LOCAL_POSITION_NED", "ATTITUDE"):
                        self.state_msgs += 1
                        vals = ((m.x, m.y, m.z, m.vx, m.vy, m.vz) if typ == "LOCAL_POSITION_NED"
                                else (m.roll, m.pitch, m.yaw))
                        if not all(math.isfinite(v) for v in vals):
                            self.nonfinite += 1

    def max_heartbeat_gap_s(self, t0: float, t1: float) -> float:
        with self._lock:
            hb = [t for t in self.heartbeats if t0 <= t <= t1]
        stamps = [t0, *hb, t1]
        return max(b - a for a, b in zip(stamps, stamps[1:], strict=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


# --------------------------------------------------------------------------- phases
def fuzz_ports(fuzzer: FrameFuzzer, targets: list[tuple[int, Listener]], count: int, *,
               batch: int = 64, n_sockets: int = 16, flow_timeout_s: float = 5.0,
               release_ms: int = 0) -> dict:
    """Send ``count`` datagrams over ``targets`` (sim port, its client listener), in batches
    each closed by a PING per port that the sim must answer before the next batch. With
    ``release_ms`` > 0 (lockstep), the offboard client also releases that much sim time
    before each PING, as a lockstep client would, so the vehicle advances under the fuzz."""
    rng = fuzzer.rng
    pool = []
    for _ in range(n_sockets):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        pool.append(s)
    senders = pool + [lis.sock for _, lis in targets]     # the client ports fuzz too
    ping_mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    sent = flow_timeouts = released_ms = 0
    seq = PING_SEQ_BASE
    t0 = time.monotonic()
    try:
        while sent < count:
            n = min(batch, count - sent)
            for _ in range(n):
                port = targets[int(rng.integers(0, len(targets)))][0]
                s = senders[int(rng.integers(0, len(senders)))]
                s.sendto(fuzzer.datagram(), ("127.0.0.1", port))
            sent += n
            seq += 1
            if release_ms:
                released_ms += release_ms
                rel = mavlink.MAVLink_system_time_message(0, released_ms).pack(ping_mav)
                targets[0][1].sock.sendto(rel, ("127.0.0.1", targets[0][0]))
            ping = mavlink.MAVLink_ping_message(int(time.time() * 1e6), seq, 0, 0).pack(ping_mav)
            for port, lis in targets:
                lis.sock.sendto(ping, ("127.0.0.1", port))
            deadline = time.monotonic() + flow_timeout_s
            while any(seq not in lis.pings for _, lis in targets):
                if time.monotonic() > deadline:
                    flow_timeouts += 1
                    break
                time.sleep(0.0005)
    finally:
        for s in pool:
            s.close()
    wall = time.monotonic() - t0
    return {"datagrams": sent, "wall_s": round(wall, 3),
            "datagrams_per_s": round(sent / wall, 1) if wall > 0 else None,
            "flow_timeouts": flow_timeouts, "t0": t0, "t1": t0 + wall}


def restore(port: int, sysid: int = 1) -> dict:
    """Undo what valid fuzz commands may have changed, as an operator would: stream intervals
    back to the defaults, parameters back to their defaults, and a vehicle the fuzz armed
    landed and disarmed. Returns what it found. Uses the offboard client port."""
    from uam_offboard.sim.launch import ScriptClient

    found: dict = {"params_changed": {}, "was_armed": False, "mode": None}
    with ScriptClient(port, target_system=sysid) as c:
        hb = c.wait_type("HEARTBEAT", 5.0)
        found["mode"] = hb.custom_mode
        for msg_id in STREAMABLE:
            if msg_id != mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)
        for spec in PARAM_SPECS:
            if spec.readonly:
                continue
            integer = spec.kind == "i"
            value = c.param(spec.name)
            if not math.isclose(value, spec.default, rel_tol=1e-6, abs_tol=1e-9):  # float32
                found["params_changed"][spec.name] = value
                c.set_param(spec.name, spec.default, integer=integer)
        if hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            found["was_armed"] = True
            if c.arm(False) != mavlink.MAV_RESULT_ACCEPTED:           # in the air: land
                c.command(mavlink.MAV_CMD_NAV_LAND)
            c.wait(lambda m: m.get_type() == "HEARTBEAT"
                   and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 60.0)
        if c.set_mode(4, 3) != mavlink.MAV_RESULT_ACCEPTED:            # Hold, as at boot
            found["hold_refused"] = True
    return found


async def mavsdk_flight(port: int, alt_m: float = 1.5, timeout_s: float = 60.0) -> dict:
    """A fresh MAVSDK client: connect, arm, offboard to ``alt_m`` on position setpoints,
    Hold, land, disarmed. Returns the timings (wall s) or raises AssertionError."""
    import mavsdk
    from mavsdk import ComponentType, Configuration
    from mavsdk.asyncio import Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk.log_subscribe(lambda level, message, file, line: True)
    out: dict = {}
    t0 = time.monotonic()
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await md.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await md.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot after the fuzz"
        out["connect_s"] = round(time.monotonic() - t0, 3)
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def until(pred, what: str, limit_s: float):
            end = time.monotonic() + limit_s
            while not await pred():
                assert time.monotonic() < end, f"timed out waiting for {what}"
                await asyncio.sleep(0.05)

        await until(tel.health_all_ok, "health_all_ok", 15.0)
        await act.arm()
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, -alt_m, 0.0))
        await asyncio.sleep(1.2)                      # UAM_OF_ENTRY_T = 1 s of stream
        await off.start()
        out["armed_offboard_s"] = round(time.monotonic() - t0, 3)

        async def at_altitude():
            p = (await tel.position_velocity_ned()).position
            return abs(p.down_m + alt_m) < 0.3 and abs(p.north_m) < 0.3
        await until(at_altitude, f"offboard climb to {alt_m} m", 20.0)
        out["at_altitude_s"] = round(time.monotonic() - t0, 3)
        await off.stop()
        await act.land()

        async def disarmed():
            return not await tel.armed()
        await until(disarmed, "land and disarm", timeout_s)
        p = (await tel.position_velocity_ned()).position
        assert abs(p.down_m) < 0.15, f"disarmed at {p.down_m:.2f} m down, not on the ground"
        out["landed_disarmed_s"] = round(time.monotonic() - t0, 3)
    finally:
        md.destroy()
    return out


# --------------------------------------------------------------------------- run
def run(count: int = 100_000, seed: int = 1, *, speed: float = 1.0, batch: int = 64,
        fly: bool = True, sim_args: tuple[str, ...] = ()) -> dict:
    """The whole campaign (module docstring); returns the result dict."""
    off_port, gcs_port = free_udp_port(), free_udp_port()
    result: dict = {"count": count, "seed": seed, "speed": speed, "batch": batch,
                    "sim_args": list(sim_args)}
    fuzzer = FrameFuzzer(seed)
    off_lis, gcs_lis = Listener(off_port), Listener(gcs_port)
    listeners_open = True
    try:
        with run_sim_process(offboard_port=off_port, gcs_port=gcs_port,
                             args=["--speed", f"{speed:g}", *sim_args]) as sim:
            ready = sim.ready
            deadline = time.monotonic() + 10.0
            while not (off_lis.heartbeats and gcs_lis.heartbeats):
                assert time.monotonic() < deadline, "no heartbeat from the sim"
                time.sleep(0.02)
            targets = [(ready["offboard_local"][0], off_lis), (ready["gcs_local"][0], gcs_lis)]
            fz = fuzz_ports(fuzzer, targets, count, batch=batch,
                            release_ms=20 if "--lockstep" in sim_args else 0)
            t0, t1 = fz.pop("t0"), fz.pop("t1")
            result["fuzz"] = fz
            result["generated"] = dict(fuzzer.generated)
            result["message_ids_sent"] = len(fuzzer.per_msg_id)
            result["message_ids_in_dialect"] = len(mavlink.mavlink_map)
            result["pack_failures"] = fuzzer.pack_failures
            result["heartbeat_max_gap_s"] = {
                "offboard": round(off_lis.max_heartbeat_gap_s(t0, t1), 3),
                "gcs": round(gcs_lis.max_heartbeat_gap_s(t0, t1), 3)}
            result["alive_after_fuzz"] = sim.alive
            result["nonfinite_state_msgs"] = off_lis.nonfinite + gcs_lis.nonfinite
            result["state_msgs_checked"] = off_lis.state_msgs + gcs_lis.state_msgs
            off_lis.close()
            gcs_lis.close()
            listeners_open = False
            if fly and sim.alive:
                result["restored"] = restore(off_port)
                try:
                    result["flight"] = asyncio.run(mavsdk_flight(off_port))
                    result["flight_ok"] = True
                except AssertionError as exc:
                    result["flight"] = {"error": str(exc)}
                    result["flight_ok"] = False
            result["alive_at_end"] = sim.alive
            code = sim.stop()
        result["exit_code"] = code
        result["sim_time_s"] = (sim.stats or {}).get("sim_time_s", [None])[0]
        result["overruns"] = (sim.stats or {}).get("overruns")
        links = (sim.stats or {}).get("links", [{}])[0]
        result["links"] = links
        keys = ("rx_datagrams", "rx_messages", "rx_garbage_bytes", "rx_truncated", "rx_bad_crc",
                "rx_bad_frame", "rx_unknown", "rx_foreign", "rx_unhandled", "rx_rejected",
                "rx_handler_errors", "rx_other_peer", "rx_lockstep_ignored", "peer_adoptions")
        result["totals"] = {k: sum(lk.get(k, 0) for lk in links.values()) for k in keys}
        for what in ("handler_errors", "rejected"):
            merged: dict = {}
            for lk in links.values():
                for name, n in lk.get(what, {}).items():
                    merged[name] = merged.get(name, 0) + n
            result[what] = merged
    finally:
        if listeners_open:
            off_lis.close()
            gcs_lis.close()
    gaps = result.get("heartbeat_max_gap_s", {})
    result["ok"] = bool(
        result.get("alive_after_fuzz") and result.get("exit_code") == 0
        and gaps and max(gaps.values()) < 3.0 and result.get("nonfinite_state_msgs") == 0
        and not result.get("handler_errors") and (result.get("flight_ok") or not fly))
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=100_000, help="datagrams to send (100000)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the generator (1)")
    ap.add_argument("--speed", type=float, default=1.0, help="the sim's --speed (1)")
    ap.add_argument("--batch", type=int, default=64,
                    help="datagrams between flow-control PINGs (64)")
    ap.add_argument("--no-flight", action="store_true", help="skip the MAVSDK flight")
    ap.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                    help="extra sim flag, repeatable (e.g. --sim-arg=--lockstep, with "
                         "--no-flight: MAVSDK cannot release lockstep time)")
    ap.add_argument("--json", metavar="PATH", help="write the result here (default stdout)")
    a = ap.parse_args(argv)
    if "--lockstep" in a.sim_arg and not a.no_flight:
        ap.error("--sim-arg=--lockstep needs --no-flight (MAVSDK sends no releases)")
    res = run(a.count, a.seed, speed=a.speed, batch=a.batch, fly=not a.no_flight,
              sim_args=tuple(a.sim_arg))
    text = json.dumps(res, indent=2, sort_keys=True)
    if a.json:
        Path(a.json).write_text(text + "\n")
        print(f"fuzz: {'OK' if res['ok'] else 'FAILED'} -> {a.json}")
    else:
        print(text)
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
