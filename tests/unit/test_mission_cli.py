"""`uam-offboard check MISSION`: exit 0 with the plan, exit 2 with one clear line; and the
docs describe every key of the format."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from uam_offboard.cli import main
from uam_offboard.mission import schema

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"


@pytest.mark.parametrize("name", ("hover", "square", "spiral", "polygon_1m8"))
def test_check_shipped_mission_exits_0_with_the_plan(capsys, name):
    assert main(["check", str(MISSIONS / f"{name}.yaml")]) == 0
    out, err = capsys.readouterr()
    for word in ("duration", "path length", "peak speed", "peak acceleration",
                 "peak tilt needed", "segments", "controller", "loop rate", "safety", "ok"):
        assert word in out
    assert err == ""


def test_check_json_is_the_plan(capsys):
    assert main(["check", str(MISSIONS / "square.yaml"), "--json"]) == 0
    out, _ = capsys.readouterr()
    plan = json.loads(out)
    assert plan["duration_s"] == pytest.approx(30.0)
    assert plan["path_length_m"] == pytest.approx(25.0)
    assert plan["segments"][0]["type"] == "steps"
    assert plan["controller"] == "cngftsm" and plan["loop_rate_hz"] == 100
    assert {"peak_speed_m_s", "peak_acc_m_s2", "peak_tilt_deg", "safety", "sim"} <= set(plan)


def test_check_set_overrides(capsys):
    assert main(["check", str(MISSIONS / "polygon_1m8.yaml"), "--json",
                 "--set", "sim.wind_gear=1", "--set", "loop_rate_hz=250"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["sim"]["wind_gear"] == 1 and plan["loop_rate_hz"] == 250


@pytest.mark.parametrize("text,needle", [
    ("segments:\n  - type: hold\n    duration_s: 5: 3\n",
     "bad.yaml:3: invalid YAML (mapping values are not allowed here)"),
    ("segments:\n  - type: hold\n    duration_s: .nan\n",
     "bad.yaml:3: segments[0].duration_s: expected a finite number [s], got nan"),
    ("segments:\n  - type: hold\n    duration_s: 5\n    speed_m_s: 3\n",
     "bad.yaml:4: segments[0].speed_m_s: unknown key"),
    ("segments:\n  - type: hold\n    duration_s: 5\nloop_rate_hz: 1000\n",
     "bad.yaml:4: loop_rate_hz: expected a value <= 250.0 [Hz], got 1000"),
])
def test_check_bad_file_exits_2_with_one_line_and_no_traceback(tmp_path, capsys, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert "Traceback" not in err
    assert err.startswith("uam-offboard check: error: ") and needle in err
    assert err.count("\n") == 1


def test_check_missing_file_and_bad_override_exit_2(tmp_path, capsys):
    assert main(["check", str(tmp_path / "absent.yaml")]) == 2
    assert "absent.yaml: file not found" in capsys.readouterr().err
    assert main(["check", str(MISSIONS / "hover.yaml"), "--set", "sim.wind_gear"]) == 2
    assert "--set: expected KEY=VALUE" in capsys.readouterr().err
    assert main(["check", str(MISSIONS / "hover.yaml"), "--set", "sim.wind_gear=9"]) == 2
    err = capsys.readouterr().err
    assert "(overrides: sim.wind_gear): sim.wind_gear: expected one of [0, 1, 2], got 9" in err


def test_docs_describe_every_key_of_the_format():
    docs = (ROOT / "docs" / "missions.md").read_text(encoding="utf-8")
    classes = [schema.MissionFile, schema.Geofence, schema.SafetySpec, schema.TakeoffSpec,
               schema.SimSpec, schema.ArmSpec, schema.ControllerSpec, *schema.SEGMENT_TYPES.values()]
    missing = [f"{cls.__name__}.{f.name}" for cls in classes for f in dataclasses.fields(cls)
               if f"`{f.name}`" not in docs]
    assert missing == []
    for kind in schema.SEGMENT_TYPES:
        assert f"`{kind}`" in docs


def test_the_mission_core_does_not_import_rich():
    """Rendering is the command line's job (issue 14: mission/plan.py imported rich)."""
    import ast

    pkg = ROOT / "uam_offboard" / "mission"
    for path in sorted(pkg.glob("*.py")):
        if path.name == "cli.py":
            continue
        tree = ast.parse(path.read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                 for a in n.names}
        names |= {n.module.split(".")[0] for n in ast.walk(tree)
                  if isinstance(n, ast.ImportFrom) and n.module}
        assert "rich" not in names, path.name


def test_format_plan_is_the_table_check_prints(capsys):
    from uam_offboard.mission import load_mission
    from uam_offboard.mission.cli import format_plan

    text = format_plan(load_mission(MISSIONS / "hover.yaml").plan())
    assert main(["check", str(MISSIONS / "hover.yaml")]) == 0
    out = capsys.readouterr().out
    for line in ("duration            30.00 s", "peak tilt needed", "segments (peaks per segment)"):
        assert line in text and line in out
