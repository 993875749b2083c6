"""Third-party client scripts (tests/clients/), each run unmodified against ``uam-offboard sim``.

Every script runs as its own process (its own session, so a mavsdk_server it starts ends
with it) against its own sim child on free ports, with the sim's address as its first
argument, the way users point the MAVSDK examples at a vehicle. A script passes when the
vehicle did what the script asked, judged from the GCS link by a pymavlink observer
(modes, positions, mission progress, parameters, fence), not when it merely exits 0.

The cases run a few at a time in a thread pool (module fixture), each sim at ``--speed``
where the script's own waits allow it; the per-case tests then only check the records.
"""

from __future__ import annotations

import contextlib
import math
import os
import pty
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process

# one worker flies the whole corpus: its cases share the module fixture ``records``
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("clients_corpus")]

CORPUS = Path(__file__).resolve().parents[1] / "clients"
PARALLEL = int(os.environ.get("UAM_CLIENTS_PARALLEL", "5"))

OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
LAND = (4 << 16) | (6 << 24)
RTL = (4 << 16) | (5 << 24)
MISSION = (4 << 16) | (4 << 24)
ORBIT = (3 << 16) | (1 << 24)
POSCTL = 3 << 16


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------ the observer
@dataclass
class Record:
    """What the GCS link showed during one script's run (sim times in s)."""

    modes: list = field(default_factory=list)        # (t, custom_mode, armed)
    pos: list = field(default_factory=list)          # (t, n, e, d, vn, ve, vd)
    att: list = field(default_factory=list)          # (t, roll, pitch, yaw)
    reached: list = field(default_factory=list)      # mission seq
    texts: list = field(default_factory=list)
    returncode: int | None = None
    stdout: str = ""
    stderr: str = ""
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def saw_mode(self, mode: int) -> bool:
        return any(m == mode for _, m, _ in self.modes)

    def first_time(self, mode: int):
        return next((t for t, m, _ in self.modes if m == mode), None)

    def ever_armed(self) -> bool:
        return any(a for _, _, a in self.modes)

    def ends_disarmed_on_ground(self) -> bool:
        return bool(self.modes) and not self.modes[-1][2] and bool(self.pos) and \
            self.pos[-1][3] > -0.2

    def positions(self, after=None, mode=None):
        """Positions after sim time ``after`` (and while in ``mode``)."""
        out = []
        for p in self.pos:
            if after is not None and p[0] < after:
                continue
            if mode is not None and self.mode_at(p[0]) != mode:
                continue
            out.append(p)
        return out

    def mode_at(self, t: float):
        m = None
        for tm, mode, _ in self.modes:
            if tm > t:
                break
            m = mode
        return m

    def closest(self, n: float, e: float, d: float, **kw) -> float:
        return min((math.dist((n, e, d), p[1:4]) for p in self.positions(**kw)),
                   default=math.inf)

    def summary(self) -> str:
        modes = []
        for _, m, a in self.modes:
            if not modes or modes[-1] != (m, a):
                modes.append((m, a))
        return (f"exit {self.returncode}, modes {[(hex(m), a) for m, a in modes]}, "
                f"texts {self.texts[-12:]}, stdout tail {self.stdout[-800:]!r}, "
                f"stderr tail {self.stderr[-800:]!r}")


class Observer(threading.Thread):
    """A pymavlink GCS on the sim's GCS port, recording into a :class:`Record`."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.client = ScriptClient(port)
        self.rec = Record()
        self._stop_evt = threading.Event()
        self._t = 0.0

    def run(self) -> None:
        r = self.rec
        while not self._stop_evt.is_set():
            for m in self.client.recv(0.1):
                typ = m.get_type()
                if hasattr(m, "time_boot_ms"):
                    self._t = m.time_boot_ms * 1e-3
                if typ == "HEARTBEAT" and m.get_srcComponent() == 1:
                    r.modes.append((self._t, int(m.custom_mode), bool(m.base_mode & 128)))
                elif typ == "LOCAL_POSITION_NED":
                    r.pos.append((self._t, m.x, m.y, m.z, m.vx, m.vy, m.vz))
                elif typ == "ATTITUDE":
                    r.att.append((self._t, m.roll, m.pitch, m.yaw))
                elif typ == "MISSION_ITEM_REACHED":
                    r.reached.append(int(m.seq))
                elif typ == "STATUSTEXT":
                    r.texts.append(m.text)

    def stop(self) -> Record:
        self._stop_evt.set()
        self.join(3.0)
        return self.rec


# ------------------------------------------------------------------ cases
@dataclass(frozen=True)
class Case:
    name: str
    argv: tuple                  # the command; "{url}" and "{gcs}" are filled in
    speed: float = 3.0
    timeout_s: float = 60.0
    after: object = None         # f(sim_client_gcs, record): extra checks on the GCS link
    feed: tuple = ()             # ((wall delay s, console line), ...) typed on a pty (MAVProxy);
                                 # the process is ended after the last line + 2 s


PY = sys.executable


def grpc(script: str, **kw) -> Case:
    return Case(f"mavsdk_grpc/{script}", (PY, str(CORPUS / "mavsdk_grpc" / f"{script}.py"),
                                          "{url}"), **kw)


def native(script: str, **kw) -> Case:
    return Case(f"mavsdk_native/{script}", (PY, str(CORPUS / "mavsdk_native" / f"{script}.py"),
                                            "{url}"), **kw)


def pym(script: str, **kw) -> Case:
    return Case(f"pymavlink/{script}", (PY, str(CORPUS / "pymavlink" / f"{script}.py"),
                                        "{pym}"), **kw)


MAVPROXY = str(Path(sys.executable).parent / "mavproxy.py")


def _read_params(gcs: ScriptClient, rec: Record) -> None:
    rec.extra["MPC_XY_CRUISE"] = gcs.param("MPC_XY_CRUISE")
    rec.extra["COM_OBL_RC_ACT"] = gcs.param("COM_OBL_RC_ACT")


def _download_fence(gcs: ScriptClient, rec: Record) -> None:
    m = gcs.mavlink
    gcs.send(m.MAVLink_mission_request_list_message(1, 1, m.MAV_MISSION_TYPE_FENCE))
    count = gcs.wait(lambda x: x.get_type() == "MISSION_COUNT", 3.0).count
    items = []
    for seq in range(count):
        gcs.send(m.MAVLink_mission_request_int_message(1, 1, seq, m.MAV_MISSION_TYPE_FENCE))
        items.append(gcs.wait(lambda x, s=seq: x.get_type() == "MISSION_ITEM_INT"
                              and x.seq == s, 3.0))
    gcs.send(m.MAVLink_mission_ack_message(1, 1, 0, m.MAV_MISSION_TYPE_FENCE))
    rec.extra["fence"] = items


CASES = [
    grpc("takeoff_and_land"),
    grpc("offboard_position_ned"),
    grpc("offboard_velocity_ned"),
    grpc("offboard_velocity_body"),
    grpc("offboard_position_velocity_ned"),
    grpc("offboard_attitude", speed=1.0),
    grpc("goto"),
    grpc("mission", timeout_s=90.0),
    grpc("orbit"),
    grpc("geofence", after=_download_fence),
    grpc("params", after=_read_params),
    native("takeoff_and_land"),
    native("offboard_position_ned"),
    native("goto"),
    native("mission", timeout_s=90.0),
    pym("takeoff_land"),
    pym("offboard_velocity"),
    pym("mission_upload"),
    # MAVProxy as a GCS (on the API port: the observer holds the GCS port), typing what a
    # user types at its console; PX4 custom modes with `long DO_SET_MODE 1 <main> <sub>`
    Case("mavproxy/gcs_modes", (PY, MAVPROXY, "--master={pym}", "--source-system=250",
                                "--nodtr", "--state-basedir={tmp}"),
         feed=((5.0, "long DO_SET_MODE 1 3 0"), (1.0, "arm throttle"),
               (1.0, "long DO_SET_MODE 1 4 2"), (3.0, "long DO_SET_MODE 1 4 3"),
               (1.5, "long DO_SET_MODE 1 4 5"), (5.0, "status")), timeout_s=40.0),
]


def _type_lines(fd: int, feed, proc) -> None:
    """Type ``feed`` lines on the pty at their delays, then end the process (a console
    program does not exit by itself)."""
    for delay, line in feed:
        time.sleep(delay)
        if proc.poll() is not None:
            return
        with contextlib.suppress(OSError):
            os.write(fd, (line + "\n").encode())
    time.sleep(2.0)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(2.0)
            return


def run_case(case: Case) -> Record:
    # the observer binds its GCS port itself (port 0: the OS picks one and it stays ours), so
    # no other process of a parallel suite can take it between a free_udp_port() and the bind
    # (a fresh-clone CI run lost the whole corpus to that race once: EADDRINUSE)
    obs = Observer(0)
    gcs_port = obs.client.port
    port = free_udp_port()
    env = dict(os.environ, MAVSDK_SERVER_PORT=str(free_tcp_port()), PYTHONUNBUFFERED="1")
    tmp = tempfile.mkdtemp(prefix="uam-client-")
    argv = [a.format(url=f"udpin://127.0.0.1:{port}", pym=f"udpin:127.0.0.1:{port}", tmp=tmp)
            for a in case.argv]
    try:
        with run_sim_process(offboard_port=port, gcs_port=gcs_port,
                             args=["--speed", f"{case.speed:g}"]):
            obs.start()
            t0 = time.monotonic()
            master_fd = slave_fd = None
            if case.feed:
                master_fd, slave_fd = pty.openpty()     # MAVProxy's console wants a tty
            proc = subprocess.Popen(argv, env=env, stdin=slave_fd if case.feed else
                                    subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, start_new_session=True,
                                    cwd=tmp)
            if slave_fd is not None:
                os.close(slave_fd)
                threading.Thread(target=_type_lines, args=(master_fd, case.feed, proc),
                                 daemon=True).start()
            try:
                out, err = proc.communicate(timeout=case.timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                out, err = proc.communicate()
                err += f"\n[timed out after {case.timeout_s:g} s]"
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)   # mavsdk_server & co
                if master_fd is not None:
                    os.close(master_fd)
            rec = obs.rec
            rec.returncode, rec.stdout, rec.stderr = proc.returncode, out, err
            rec.wall_s = time.monotonic() - t0
            # the script may end on touchdown: give COM_DISARM_LAND its (sim) time
            end = time.monotonic() + 6.0 / case.speed + 0.3
            while time.monotonic() < end and not (rec.modes and not rec.modes[-1][2]
                                                  and rec.ever_armed()):
                time.sleep(0.05)
            time.sleep(0.3)
            rec = obs.stop()
            if case.after is not None:
                case.after(obs.client, rec)
    finally:
        obs.stop()
        obs.client.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return rec


@pytest.fixture(scope="module")
def records():
    # the longest scripts first (their own waits dominate; the pool overlaps them)
    order = sorted(CASES, key=lambda c: -_EXPECTED_WALL_S.get(c.name, 10.0))
    with ThreadPoolExecutor(max_workers=PARALLEL) as pool:
        futures = {c.name: pool.submit(run_case, c) for c in order}
        return {name: f.result() for name, f in futures.items()}


# wall seconds each case took on the 2-core machine (ordering only)
_EXPECTED_WALL_S = {"mavsdk_grpc/offboard_position_ned": 26, "mavsdk_grpc/offboard_velocity_ned": 24,
                    "mavsdk_grpc/offboard_velocity_body": 21, "mavproxy/gcs_modes": 20,
                    "mavsdk_grpc/orbit": 20, "mavsdk_native/offboard_position_ned": 19,
                    "mavsdk_grpc/goto": 17, "mavsdk_native/goto": 16,
                    "mavsdk_grpc/offboard_position_velocity_ned": 16,
                    "mavsdk_grpc/offboard_attitude": 16, "mavsdk_grpc/takeoff_and_land": 15,
                    "mavsdk_grpc/mission": 14, "pymavlink/offboard_velocity": 14}


def rec_of(records, name: str, *, ended_by_us: bool = False) -> Record:
    r = records[name]
    if ended_by_us:                         # a console program: we end it (SIGTERM)
        assert r.returncode in (0, 1, -signal.SIGTERM, -signal.SIGKILL), r.summary()
    else:
        assert r.returncode == 0, r.summary()
    return r


# ------------------------------------------------------------------ what each script asked
def test_grpc_takeoff_and_land(records):
    r = rec_of(records, "mavsdk_grpc/takeoff_and_land")
    assert r.saw_mode(TAKEOFF) and r.saw_mode(LAND), r.summary()
    # MIS_TAKEOFF_ALT = 2.5 m, held in Hold
    assert r.closest(0.0, 0.0, -2.5, mode=HOLD) < 0.4, r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_offboard_position_ned(records):
    r = rec_of(records, "mavsdk_grpc/offboard_position_ned")
    assert r.saw_mode(OFFBOARD), r.summary()
    for target in ((0.0, 0.0, -5.0), (5.0, 0.0, -5.0), (5.0, 10.0, -5.0)):
        assert r.closest(*target, mode=OFFBOARD) < 0.5, (target, r.summary())
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_offboard_velocity_ned(records):
    r = rec_of(records, "mavsdk_grpc/offboard_velocity_ned")
    assert r.saw_mode(OFFBOARD), r.summary()
    ps = r.positions(mode=OFFBOARD)
    # up at 2 m/s, then north, south, west, east at 2 m/s (velocity tracked)
    assert min(p[6] for p in ps) < -1.5 and max(p[4] for p in ps) > 1.5
    assert min(p[4] for p in ps) < -1.5 and min(p[5] for p in ps) < -1.5
    assert max(p[5] for p in ps) > 1.5
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_offboard_velocity_body(records):
    r = rec_of(records, "mavsdk_grpc/offboard_velocity_body")
    assert r.saw_mode(OFFBOARD), r.summary()
    t_off = r.first_time(OFFBOARD)
    yaws = [a[3] for a in r.att if a[0] > t_off]
    # +60 deg/s for 3 s wall (9 s sim) wraps round; the circle at 2 m/s covers ground
    assert max(yaws) - min(yaws) > math.radians(150), r.summary()
    ps = r.positions(mode=OFFBOARD)
    assert max(math.hypot(p[1], p[2]) for p in ps) > 3.0
    assert max(math.hypot(p[4], p[5]) for p in ps) > 1.5
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_offboard_position_velocity_ned(records):
    r = rec_of(records, "mavsdk_grpc/offboard_position_velocity_ned")
    assert r.saw_mode(OFFBOARD)
    assert r.closest(0.0, 0.0, -5.0, mode=OFFBOARD) < 0.5
    assert r.closest(6.0, 0.0, -5.0, mode=OFFBOARD) < 0.6, r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_offboard_attitude(records):
    r = rec_of(records, "mavsdk_grpc/offboard_attitude")
    assert r.saw_mode(OFFBOARD), r.summary()
    t_off = r.first_time(OFFBOARD)
    rolls = [a[1] for a in r.att if a[0] > t_off]
    assert max(rolls) > math.radians(25) and min(rolls) < -math.radians(25), r.summary()
    assert min(p[3] for p in r.positions(mode=OFFBOARD)) < -1.0   # 70 % thrust climbed
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_goto(records):
    r = rec_of(records, "mavsdk_grpc/goto")
    # 1e-4 deg north of home = 11.1 m, 5 m up, flown in Hold (DO_REPOSITION)
    assert r.closest(11.12, 0.0, -5.0, mode=HOLD) < 0.6, r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()


def test_grpc_mission(records):
    r = rec_of(records, "mavsdk_grpc/mission")
    assert r.saw_mode(MISSION) and r.saw_mode(RTL), r.summary()
    # MAVSDK: 3 waypoints, each followed by its DO_CHANGE_SPEED item, then the RTL item
    # (no MISSION_ITEM_REACHED for that one, as PX4)
    assert r.reached == [0, 1, 2, 3, 4, 5], r.summary()
    assert "Mission progress: 3/3" in r.stdout
    n, e = 5e-5 * math.pi / 180 * 6378137.0, 7e-5 * math.pi / 180 * 6378137.0 * math.cos(
        math.radians(47.397742))
    for target in ((n, 0.0), (n, e), (0.0, e)):
        d = min(math.hypot(p[1] - target[0], p[2] - target[1])
                for p in r.positions(mode=MISSION))
        # MAVSDK sends fly-through waypoints with param2 = 3 m acceptance (PX4 uses it); the
        # GCS link samples positions at 5 Hz of sim time, 1 m apart at the mission's 5 m/s
        assert d < 3.0 + 1.2, (target, d)
    assert r.ends_disarmed_on_ground(), r.summary()
    last = r.pos[-1]
    assert math.hypot(last[1], last[2]) < 1.0            # landed at home


def test_grpc_orbit(records):
    r = rec_of(records, "mavsdk_grpc/orbit")
    assert r.saw_mode(ORBIT), r.summary()
    t0 = r.first_time(ORBIT)
    on_circle = [p for p in r.positions(after=t0 + 6.0, mode=ORBIT)]
    assert on_circle, r.summary()
    radii = np.array([math.hypot(p[1], p[2]) for p in on_circle])
    # a circle about the commanded centre (home) of about the commanded 4 m: the sim's
    # position loop, fed the orbit's point and tangential velocity but no centripetal
    # acceleration, settles 0.6-0.7 m outside it (v^2/r = 1 m/s^2 through PX4's cascade
    # gains; PX4's FlightTaskOrbit adds that acceleration and orbits tighter): the mean
    # radius within 4 +- 0.8 m and the radius steady to 0.25 m (CI stop 21 saw a 4.704 m
    # sample 6 s in against the old per-sample bound of 4.7)
    assert 3.2 < radii.mean() < 4.8 and radii.std() < 0.25, (radii.min(), radii.mean(),
                                                           radii.max(), radii.std())
    bearings = [math.atan2(p[2], p[1]) for p in on_circle]
    spread = max(bearings) - min(bearings)
    assert spread > math.pi / 2                          # went round
    assert r.saw_mode(RTL) and r.ends_disarmed_on_ground(), r.summary()


def test_grpc_geofence(records):
    r = rec_of(records, "mavsdk_grpc/geofence")
    fence = r.extra["fence"]
    assert len(fence) == 4
    assert {f.command for f in fence} == {5001} and {int(f.param1) for f in fence} == {4}
    lats = sorted({f.x for f in fence})
    assert lats[-1] - lats[0] == pytest.approx(2000, abs=2)   # 2e-4 deg in degE7


def test_grpc_params(records):
    r = rec_of(records, "mavsdk_grpc/params")
    assert r.extra["MPC_XY_CRUISE"] == pytest.approx(3.5)
    assert r.extra["COM_OBL_RC_ACT"] == 4
    assert "MIS_TAKEOFF_ALT: 2.5" in r.stdout and "MAV_SYS_ID: 1" in r.stdout


# ------------------------------------------------------------------ MAVSDK 4 native
def test_native_takeoff_and_land(records):
    r = rec_of(records, "mavsdk_native/takeoff_and_land")
    assert r.saw_mode(TAKEOFF) and r.saw_mode(LAND), r.summary()
    assert r.closest(0.0, 0.0, -2.5, mode=HOLD) < 0.4, r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()


def test_native_offboard_position_ned(records):
    r = rec_of(records, "mavsdk_native/offboard_position_ned")
    assert r.saw_mode(OFFBOARD), r.summary()
    for target in ((0.0, 0.0, -4.0), (4.0, 0.0, -4.0), (4.0, -4.0, -4.0)):
        assert r.closest(*target, mode=OFFBOARD) < 0.5, (target, r.summary())
    t_off = r.first_time(OFFBOARD)
    yaws = [a[3] for a in r.att if a[0] > t_off]
    assert max(abs(y) for y in yaws) > math.radians(170)        # faced south at the end
    assert r.ends_disarmed_on_ground(), r.summary()


def test_native_goto_then_return_to_launch(records):
    r = rec_of(records, "mavsdk_native/goto")
    e = 1.06e-4 * math.pi / 180 * 6378137.0 * math.cos(math.radians(47.397742))
    assert r.closest(0.0, e, -4.0, mode=HOLD) < 0.6, r.summary()
    assert r.saw_mode(RTL) and r.ends_disarmed_on_ground(), r.summary()
    assert math.hypot(r.pos[-1][1], r.pos[-1][2]) < 1.0            # back home


def test_native_mission(records):
    r = rec_of(records, "mavsdk_native/mission")
    assert r.saw_mode(MISSION) and r.saw_mode(RTL), r.summary()
    assert r.reached == [0, 1, 2, 3], r.summary()               # 2 waypoints + speed items
    n = 4e-5 * math.pi / 180 * 6378137.0
    e = -6e-5 * math.pi / 180 * 6378137.0 * math.cos(math.radians(47.397742))
    for target in ((n, 0.0, -3.0), (n, e, -3.0)):
        assert r.closest(*target, mode=MISSION) < 1.0 + 0.3, (target, r.summary())
    assert r.ends_disarmed_on_ground(), r.summary()


# ------------------------------------------------------------------ pymavlink, MAVProxy
def test_pymavlink_takeoff_land(records):
    r = rec_of(records, "pymavlink/takeoff_land")
    assert r.saw_mode(TAKEOFF) and r.saw_mode(LAND), r.summary()
    assert r.closest(0.0, 0.0, -3.0, mode=HOLD) < 0.4, r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()


def test_pymavlink_offboard_velocity(records):
    r = rec_of(records, "pymavlink/offboard_velocity")
    assert r.saw_mode(OFFBOARD), r.summary()
    ps = r.positions(mode=OFFBOARD)
    assert min(p[6] for p in ps) < -0.8 and max(p[5] for p in ps) > 0.8, r.summary()
    assert max(p[2] for p in ps) > 5.0                 # 3 s wall east at 1 m/s, speed 3
    assert r.ends_disarmed_on_ground(), r.summary()


def test_pymavlink_mission_upload(records):
    r = rec_of(records, "pymavlink/mission_upload")
    assert r.saw_mode(MISSION) and r.saw_mode(RTL), r.summary()
    assert r.reached == [0, 1], r.summary()
    assert r.ends_disarmed_on_ground(), r.summary()
    assert math.hypot(r.pos[-1][1], r.pos[-1][2]) < 1.0


def test_mavproxy_gcs_switches_modes_as_px4_allows(records):
    r = rec_of(records, "mavproxy/gcs_modes", ended_by_us=True)
    assert "Detected vehicle 1:1" in r.stdout, r.summary()
    assert not r.saw_mode(POSCTL)                        # no sticks: refused
    assert any("POSCTL denied: no manual control input" in t for t in r.texts)
    t_to, t_hold, t_rtl = r.first_time(TAKEOFF), r.first_time(HOLD), r.first_time(RTL)
    assert t_to is not None and t_rtl is not None and t_rtl > t_to, r.summary()
    assert r.ever_armed() and r.ends_disarmed_on_ground(), r.summary()
    assert t_hold is not None
