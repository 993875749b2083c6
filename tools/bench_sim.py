"""Benchmarks of the MAVLink simulator (``uam-offboard sim``), run by tools/bench.py.

    python tools/bench.py --only sim_

Targets (issue 5): real time at 1 kHz physics with telemetry at 50-250 Hz <= 15 % of one
core; headless with scripted setpoints and --speed >= 20x real time.

The sim runs as a child process (as users run it); its CPU time is read from
/proc/<pid>/stat (utime + stime) over a measurement window while a pymavlink client flies it
in OFFBOARD (arm, takeoff, position setpoints at 20 Hz) and keeps reading its telemetry.
"""

from __future__ import annotations

import os
import time

from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process
from uam_offboard.sim.server import SimServer, config_from_mapping

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * _TICK_S       # utime + stime


def _fly_offboard(c: ScriptClient, *, sp_hz: float = 20.0) -> None:
    m = c.mavlink
    c.wait_type("HEARTBEAT", 5.0)
    c.set_param("COM_DISARM_PRFLT", 0.0)
    c.arm()
    c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan"))
    c.wait(lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.z < -2.0, 30.0)
    _stream(c, 1.5, sp_hz)
    c.set_mode(6)


def _stream(c: ScriptClient, wall_s: float, sp_hz: float) -> int:
    """Position setpoints at sp_hz (wall) for wall_s, reading telemetry; returns msgs read."""
    start = time.monotonic()
    k = n = 0
    while time.monotonic() - start < wall_s:
        c.position_setpoint((0.0, 0.0, -2.5))
        k += 1
        while time.monotonic() < start + k / sp_hz:
            n += len(c.recv(0.005))
    return n


def _realtime(telemetry_hz: float, window_s: float = 8.0, sensors: str | None = None) -> dict:
    port, gcs_port = free_udp_port(), free_udp_port()
    extra = [] if sensors is None else ["--sensors", sensors]
    with ScriptClient(port) as c, ScriptClient(gcs_port) as g, run_sim_process(
            offboard_port=port, gcs_port=gcs_port,
            args=["--telemetry-hz", str(telemetry_hz), *extra]) as sim:
        g.wait_type("HEARTBEAT", 5.0)
        _fly_offboard(c)
        cpu0, t0 = _cpu_s(sim.pid), time.monotonic()
        n = _stream(c, window_s, 20.0)
        g.recv(0.0)
        cpu1, t1 = _cpu_s(sim.pid), time.monotonic()
    return {"cpu_pct_of_core": round(100.0 * (cpu1 - cpu0) / (t1 - t0), 1),
            "offboard_msgs_per_s": round(n / (t1 - t0)),
            "overruns": sim.stats["overruns"], "window_s": round(t1 - t0, 2)}


def bench_realtime_50hz() -> dict:
    """Real time, 1 kHz physics, 50 Hz fast telemetry, flying OFFBOARD."""
    return _realtime(50.0)


def bench_realtime_50hz_sensors() -> dict:
    """As bench_realtime_50hz (whose sim runs the default indoor_mocap profile), with the
    'ideal' (no estimator) and 'gps_outdoor' profiles: the estimator's share."""
    return {f"cpu_pct_of_core_{p}": _realtime(50.0, sensors=p)["cpu_pct_of_core"]
            for p in ("ideal", "gps_outdoor")}


def bench_realtime_250hz() -> dict:
    """Real time, 1 kHz physics, 250 Hz fast telemetry, flying OFFBOARD."""
    return _realtime(250.0)


def bench_speed_scripted(speed: float = 100.0, window_s: float = 5.0) -> dict:
    """--speed 100 (as fast as it can up to 100x) with a scripted client answering every
    ATTITUDE (50 Hz sim) with an attitude setpoint at hover thrust: achieved speed factor."""
    port, gcs_port = free_udp_port(), free_udp_port()
    with ScriptClient(port) as c, run_sim_process(
            offboard_port=port, gcs_port=gcs_port,
            args=["--speed", str(speed), "--quiet"]) as sim:
        c.wait_type("HEARTBEAT", 5.0)
        c.set_param("COM_DISARM_PRFLT", 0.0)
        # at 50x one sim second is 20 ms of wall time: a Python client's scheduling jitter
        # would trip the 1 s loss failsafe, so give it slack (it is a throughput figure)
        c.set_param("COM_OF_LOSS_T", 30.0)
        c.arm()
        t_first = None
        cpu0 = _cpu_s(sim.pid)
        start = time.monotonic()
        answered = 0
        entered = False
        while time.monotonic() - start < window_s:
            for m in c.recv(0.01):
                if m.get_type() == "ATTITUDE":
                    t_first = m.time_boot_ms if t_first is None else t_first
                    t_last = m.time_boot_ms
                    c.attitude_setpoint(thrust_norm=0.5, t_ms=m.time_boot_ms)
                    answered += 1
            if answered >= 60 and not entered:
                entered = c.set_mode(6) == 0      # offboard once the stream is > 1 s old
        wall = time.monotonic() - start
        cpu = _cpu_s(sim.pid) - cpu0
        mode = c.last["HEARTBEAT"].custom_mode
    return {"speed_requested": speed, "speed_achieved": round((t_last - t_first) / 1e3 / wall, 1),
            "sim_cpu_pct_of_core": round(100.0 * cpu / wall, 1),
            "setpoints_sent": answered, "overruns": sim.stats["overruns"],
            "offboard_held": mode == 6 << 16}


def bench_lockstep(steps: int = 1000) -> dict:
    """Lockstep with a closed-loop pymavlink client: per 20 ms quantum one setpoint, one
    release, wait for the LOCAL_POSITION_NED of that time. Sim seconds per wall second."""
    port, gcs_port = free_udp_port(), free_udp_port()
    with ScriptClient(port) as c, run_sim_process(
            offboard_port=port, gcs_port=gcs_port, args=["--lockstep", "--quiet"]):
        c.wait_type("HEARTBEAT", 5.0)
        c.arm()
        t_ms = 0
        start = time.monotonic()
        for i in range(steps):
            if i == 60:
                c.set_mode(6)
            c.attitude_setpoint(thrust_norm=0.55 if i > 60 else 0.5, t_ms=t_ms)
            t_ms += 20
            c.release(t_ms)
            c.wait(lambda x, t=t_ms: x.get_type() == "LOCAL_POSITION_NED"
                   and x.time_boot_ms >= t, 5.0)
        wall = time.monotonic() - start
    return {"sim_s_per_wall_s": round(t_ms / 1e3 / wall, 1), "steps": steps,
            "round_trip_ms": round(wall / steps * 1e3, 3)}


def bench_inprocess_headless(sim_s: float = 30.0) -> dict:
    """In process, no client, no pacing limit (speed 1000): physics + commander + telemetry
    encoding and sending of one vehicle, as fast as it goes."""
    port, gcs_port = free_udp_port(), free_udp_port()
    cfg = config_from_mapping(dict(offboard_port=port, gcs_port=gcs_port, offboard_local_port=0,
                                   gcs_local_port=0, speed=1000.0, duration_s=sim_s))
    server = SimServer(cfg)
    try:
        server.open()
        t0 = time.perf_counter()
        stats = server.run()
        wall = time.perf_counter() - t0
    finally:
        server.close()
    return {"speed_achieved": round(sim_s / wall, 1),
            "tx_msgs_per_sim_s": round(sum(lk["tx_messages"] for lk in stats["links"][0].values())
                                       / sim_s)}


BENCHES = {
    "sim_realtime_50hz": bench_realtime_50hz,
    "sim_realtime_50hz_sensors": bench_realtime_50hz_sensors,
    "sim_realtime_250hz": bench_realtime_250hz,
    "sim_speed_scripted": bench_speed_scripted,
    "sim_lockstep": bench_lockstep,
    "sim_inprocess_headless": bench_inprocess_headless,
}
