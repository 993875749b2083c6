"""The sim's server in process: config errors, the READY line, start/stop from a thread,
and the lockstep rule that inputs act at the released times only."""

from __future__ import annotations

import time

import pytest

from uam_offboard.cli import main
from uam_offboard.errors import ConfigError
from uam_offboard.sim.launch import ScriptClient, free_udp_port, parse_ready_line
from uam_offboard.sim.server import SimServer, config_from_mapping


def cfg(**kw):
    base = dict(offboard_port=free_udp_port(), gcs_port=free_udp_port(), offboard_local_port=0,
                gcs_local_port=0)
    base.update(kw)
    return config_from_mapping(base)


def test_config_errors_name_the_key_and_the_range():
    with pytest.raises(ConfigError, match=r"<command line>: speed: expected a value >= 0.01"):
        cfg(speed=0.0)
    with pytest.raises(ConfigError, match=r"disturbance: expected one of \['none', 'paper'\]"):
        cfg(disturbance="gusty")
    with pytest.raises(ConfigError, match="--speed has no meaning with --lockstep"):
        cfg(lockstep=True, speed=4.0)
    with pytest.raises(ConfigError, match=r"telemetry_hz: expected at most physics_hz"):
        cfg(telemetry_hz=500.0, physics_hz=200.0)


def test_cli_error_is_one_line_and_exit_2(capsys):
    assert main(["sim", "--home", "47,8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["uam-offboard sim: error: <command line>: --home: expected LAT,LON,ALT "
                   "(three numbers), got '47,8'"]


def test_a_taken_port_is_a_config_error_not_a_traceback():
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        taken = s.getsockname()[1]
        server = SimServer(cfg(offboard_local_port=taken))
        with pytest.raises(ConfigError, match="cannot bind the MAVLink ports"):
            server.open()
        server.close()


def test_ready_line_lists_ports_of_every_instance():
    server = SimServer(cfg(instances=3, offboard_port=30000)).open()
    try:
        ready = parse_ready_line(server.ready_line())
        assert ready["offboard"] == [30000, 30001, 30002]
        assert ready["sysid"] == [1, 2, 3]
        assert len(set(ready["gcs_local"])) == 3 and ready["instances"] == [3]
    finally:
        server.close()


def test_in_process_server_answers_and_stops_from_another_thread():
    c = cfg()
    with ScriptClient(c.offboard_port) as client, SimServer(c) as server:
        client.wait_type("HEARTBEAT", 5.0)
        assert client.arm() == 0
        assert server.instances[0].commander.armed
    assert server.stats()["links"][0]["offboard"]["rx_messages"] >= 1


def test_lockstep_inputs_act_at_the_released_time_only():
    c = cfg(lockstep=True, lockstep_quantum_ms=4)
    with ScriptClient(c.offboard_port) as client, SimServer(c) as server:
        inst = server.instances[0]
        client.wait_type("HEARTBEAT", 5.0)
        assert inst.t_s == 0.0                      # frozen until released
        client.release(100)
        client.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms == 100, 5.0)
        # the arm command sent now is applied at t = 100 ms, however long we wait here
        assert client.arm() == 0
        assert inst.t_s == pytest.approx(0.1)
        client.release(102)                         # not a whole quantum further: no step
        client.release(110)                         # 108 ms is the last whole quantum
        # wait (on a loaded machine, as long as it takes) for the step to 108 ms to be done,
        # then check that it stops there: 110 ms is not a whole quantum past 108 ms
        deadline = time.monotonic() + 10.0
        while (inst.releases < 3 or inst.t_s < 0.108 - 1e-9) and time.monotonic() < deadline:
            client.recv(0.01)
        client.recv(0.2)
        assert inst.releases == 3
        assert inst.t_s == pytest.approx(0.108)


def test_docs_list_every_parameter_and_every_flag():
    import argparse
    from pathlib import Path

    from uam_offboard.sim import cli
    from uam_offboard.sim.commander import PARAM_SPECS

    doc = (Path(__file__).resolve().parents[2] / "docs" / "simulator.md").read_text()
    for spec in PARAM_SPECS:
        assert f"| `{spec.name}` |" in doc, spec.name
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    sim = parser._subparsers._group_actions[0].choices["sim"]
    for action in sim._actions:
        for flag in action.option_strings:
            if flag.startswith("--") and flag != "--help":
                assert f"`{flag}" in doc, flag


# ------------------------------------------------------------------ containment
def test_an_unexpected_handler_exception_is_contained_counted_and_reported(monkeypatch, caplog):
    from uam_offboard.sim.commander import mavlink

    c = cfg()
    server = SimServer(c).open()
    try:
        with ScriptClient(c.offboard_port) as client:
            inst = server.instances[0]

            def broken(msg, t_s):
                raise KeyError("a bug in a handler")
            monkeypatch.setattr(inst.commander, "handle_message", broken)
            arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            with caplog.at_level("WARNING", logger="uam_offboard.sim"):
                inst.dispatch(inst.offboard, arm, 0.0)         # must not raise
                inst.dispatch(inst.offboard, arm, 0.0)
            k = inst.offboard.counters
            assert k.rx_handler_errors == 2 and k.handler_errors == {"KeyError": 2}
            assert k.as_dict()["handler_errors"] == {"KeyError": 2}
            # logged once per (class, message type), with the traceback
            logged = [r for r in caplog.records if "KeyError" in r.getMessage()]
            assert len(logged) <= 1 and all(r.exc_info for r in logged)
            text = client.wait_type("STATUSTEXT", 2.0)
            assert text.text == "Error KeyError in COMMAND_LONG"
            # and the loop goes on: the next message is handled normally
            monkeypatch.undo()
            inst.dispatch(inst.offboard, arm, 0.0)
            assert inst.commander.armed
    finally:
        server.close()


# ------------------------------------------------------------------ lockstep time
def test_lockstep_release_far_in_the_future_or_backwards_neither_jumps_nor_stalls():
    from uam_offboard.sim.server import LOCKSTEP_MAX_RELEASE_S

    c = cfg(lockstep=True, lockstep_quantum_ms=4)
    with ScriptClient(c.offboard_port) as client, SimServer(c) as server:
        inst = server.instances[0]
        client.wait_type("HEARTBEAT", 5.0)
        client.release(100)
        client.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms == 100, 5.0)
        client.release(2**32 - 1)                       # 49.7 days ahead: refused
        text = client.wait(lambda m: m.get_type() == "STATUSTEXT"
                           and m.text.startswith("Lockstep: release"), 5.0)
        assert "refused" in text.text
        assert inst.t_s == pytest.approx(0.1)           # no jump
        assert inst.offboard.counters.rx_lockstep_ignored == 1
        client.release(200)                             # ... and it is not stuck either
        client.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms == 200, 5.0)
        client.release(150)                             # backwards: a no-op, counted
        client.release(int((0.2 + LOCKSTEP_MAX_RELEASE_S) * 1000) + 4)   # just too far
        client.release(220)
        client.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms == 220, 5.0)
        client.recv(0.1)
        assert inst.t_s == pytest.approx(0.220)
        assert inst.offboard.counters.rx_lockstep_ignored == 3


def test_a_long_lockstep_release_advances_in_chunks_the_loop_stays_responsive():
    """A release of several seconds runs in MAX_CHUNK_SIM_S pieces: between them the loop
    reads input, sends its heartbeat and can be stopped (one iteration per chunk)."""
    from uam_offboard.sim.server import MAX_CHUNK_SIM_S

    c = cfg(lockstep=True, lockstep_quantum_ms=4)
    with ScriptClient(c.offboard_port) as client, SimServer(c) as server:
        inst = server.instances[0]
        client.wait_type("HEARTBEAT", 5.0)
        it0 = server.iterations
        client.release(5000)
        client.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= 5000, 20.0)
        assert inst.t_s == pytest.approx(5.0)
        assert server.iterations - it0 >= 5.0 / MAX_CHUNK_SIM_S - 1


def test_timesync_request_is_answered_with_the_request_stamp():
    """Found by tools/fuzz_sim.py: the answer was built with target fields this dialect's
    TIMESYNC lacks, so every request raised (and was only counted as rejected)."""
    c = cfg()
    with ScriptClient(c.offboard_port) as client, SimServer(c) as server:
        client.wait_type("ATTITUDE", 5.0)
        client.send(client.mavlink.MAVLink_timesync_message(0, 123456789))
        ans = client.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789, 2.0)
        assert ans.tc1 > 0
        assert server.instances[0].offboard.counters.rx_rejected == 0


def test_a_telemetry_or_timed_rule_exception_is_contained_and_the_heartbeat_goes_on(
        monkeypatch):
    c = cfg()
    server = SimServer(c).open()
    try:
        with ScriptClient(c.offboard_port) as client:
            inst = server.instances[0]
            real = inst.telemetry.build

            def broken(msg_id, t_s):
                if msg_id == 30:                                  # ATTITUDE
                    raise ValueError("cannot convert float NaN to integer")
                return real(msg_id, t_s)

            def broken_rules(t_s):
                raise RuntimeError("a bug in a timed rule")
            monkeypatch.setattr(inst.telemetry, "build", broken)
            monkeypatch.setattr(inst.commander, "update", broken_rules)
            for k in range(3):
                inst.update_and_emit(k * 0.02, k * 0.02)          # must not raise
            errors = inst.offboard.counters.handler_errors
            assert errors == {"ValueError": 3, "RuntimeError": 3}
            got = client.recv(0.3)
            assert "HEARTBEAT" in client.last and "LOCAL_POSITION_NED" in client.last
            texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
            assert texts.count("Error ValueError in ATTITUDE") == 1      # once, not per tick
            assert "ATTITUDE" not in client.last
    finally:
        server.close()
