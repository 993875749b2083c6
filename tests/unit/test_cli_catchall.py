"""The command line's last line of defence (issue 11): an exception no layer expected becomes
ONE line on stderr naming the log file, exit 70, and the full traceback in that file - which
is the flight's own text log for ``fly``, the XDG state log otherwise, a temp file when
neither can be written. Tested by injecting failing subcommands."""

from __future__ import annotations

import sys
import tempfile
import types
from pathlib import Path

import pytest

from uam_offboard import cli

ROOT = Path(__file__).resolve().parents[2]


class Boom(RuntimeError):
    pass


@pytest.fixture
def boom_command(monkeypatch):
    """A subcommand ``boom`` whose body raises (like a bug deep in any command would)."""
    mod = types.ModuleType("uam_test_boom")

    def run(args):
        raise Boom("deep inside\nline two of the message")

    def register(sub):
        p = sub.add_parser("boom")
        p.set_defaults(func=run)

    mod.register = register
    monkeypatch.setitem(sys.modules, "uam_test_boom", mod)
    monkeypatch.setattr(cli, "_COMMAND_MODULES", (*cli._COMMAND_MODULES, "uam_test_boom"))
    return mod


def _one_line_naming_a_log(err: str, command: str) -> Path:
    assert err.count("\n") == 1, err
    head = f"uam-offboard {command}: internal error (Boom: deep inside\\nline two of the " \
           "message); the traceback is in "
    assert err.startswith(head), err
    return Path(err[len(head):].strip())


def test_unexpected_exception_exits_70_with_the_traceback_in_the_state_log(
        boom_command, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    assert cli.main(["boom"]) == cli.EXIT_INTERNAL_ERROR == 70
    out, err = capsys.readouterr()
    assert out == ""
    log = _one_line_naming_a_log(err, "boom")
    assert log == tmp_path / "state" / "uam-offboard" / "uam-offboard-error.log"
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "Boom: deep inside" in text
    assert "command line: " in text and " boom" in text and "uam-offboard 0." in text
    # a second error is appended, the first kept
    assert cli.main(["boom"]) == 70
    assert log.read_text().count("Traceback") == 2


def test_unwritable_log_place_falls_back_to_a_temp_file(boom_command, tmp_path, monkeypatch,
                                                        capsys):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the state folder should be")
    monkeypatch.setenv("XDG_STATE_HOME", str(blocker))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    assert cli.main(["boom"]) == 70
    log = _one_line_naming_a_log(capsys.readouterr().err, "boom")
    assert log.parent == tmp_path / "tmp" and log.name.startswith("uam-offboard-error-")
    assert "Boom: deep inside" in log.read_text()


def test_nowhere_to_write_still_reports_on_stderr(boom_command, tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    monkeypatch.setenv("XDG_STATE_HOME", str(blocker))
    monkeypatch.setattr(tempfile, "tempdir", str(blocker / "tmp"))   # cannot exist either
    assert cli.main(["boom"]) == 70
    err = capsys.readouterr().err
    assert err.startswith("uam-offboard boom: internal error (Boom: deep inside")
    assert "no log file could be written" in err and "Traceback" in err


def test_fly_puts_the_traceback_in_its_own_text_log(tmp_path, monkeypatch, capsys):
    """An unexpected exception in the flight goes to LOG_DIR/uam-offboard.log (beside the
    flight's records), not to the terminal."""
    import uam_offboard.app.cli as fly_cli

    def broken_fly(*args, **kwargs):
        raise Boom("deep inside\nline two of the message")

    monkeypatch.setattr(fly_cli, "_fly", broken_fly)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    logs = tmp_path / "logs"
    code = cli.main(["fly", str(ROOT / "missions" / "hover.yaml"), "--connect",
                     "udpin://127.0.0.1:9", "--log-dir", str(logs), "--quiet"])
    assert code == 70
    log = _one_line_naming_a_log(capsys.readouterr().err, "fly")
    assert log == logs / "uam-offboard.log"
    assert "Boom: deep inside" in log.read_text()
    assert not (tmp_path / "state").exists()


def test_known_errors_keep_their_exit_codes(boom_command, tmp_path, monkeypatch, capsys):
    """ConfigError stays 2 and UamError 1 (the catch-all is only for the unexpected)."""
    from uam_offboard.errors import ConfigError, LinkError

    for exc, code in ((ConfigError("f.yaml", "k", "expected x", 3), 2),
                      (LinkError("no vehicle"), 1), (KeyboardInterrupt(), 130)):
        def run(args, _exc=exc):
            raise _exc

        def register(sub, _run=run):
            sub.add_parser("boom").set_defaults(func=_run)

        boom_command.register = register
        assert cli.main(["boom"]) == code
    assert "Traceback" not in capsys.readouterr().err


def test_a_broken_subcommand_module_is_an_internal_error_too(monkeypatch, tmp_path, capsys):
    mod = types.ModuleType("uam_test_broken")

    def register(sub):
        raise Boom("deep inside\nline two of the message")

    mod.register = register
    monkeypatch.setitem(sys.modules, "uam_test_broken", mod)
    monkeypatch.setattr(cli, "_COMMAND_MODULES", (*cli._COMMAND_MODULES, "uam_test_broken"))
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert cli.main(["check", "x.yaml"]) == 70
    _one_line_naming_a_log(capsys.readouterr().err, "?")


def test_the_installed_command_exits_70_in_a_fresh_process(tmp_path):
    """Through ``python -m uam_offboard`` (the same main as the console script)."""
    import subprocess

    code = ("import sys, types\n"
            "from uam_offboard import cli\n"
            "m = types.ModuleType('boom_mod')\n"
            "def run(a): raise ZeroDivisionError('injected')\n"
            "m.register = lambda sub: sub.add_parser('boom').set_defaults(func=run)\n"
            "sys.modules['boom_mod'] = m\n"
            "cli._COMMAND_MODULES += ('boom_mod',)\n"
            "sys.exit(cli.main(['boom']))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={"XDG_STATE_HOME": str(tmp_path), "PATH": "/usr/bin:/bin",
                                            "HOME": str(tmp_path)})
    assert proc.returncode == 70
    assert proc.stderr.count("\n") == 1 and "ZeroDivisionError: injected" in proc.stderr
    assert "Traceback" not in proc.stderr
    log = tmp_path / "uam-offboard" / "uam-offboard-error.log"
    assert "ZeroDivisionError: injected" in log.read_text()
