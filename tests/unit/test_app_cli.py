"""``uam-offboard fly`` refuses bad input with exit 2 and one line, before any connection."""

from __future__ import annotations

from pathlib import Path

import pytest

from uam_offboard.cli import main

MISSION = str(Path(__file__).resolve().parents[2] / "missions" / "hover.yaml")
# nothing listens there: a connection attempt would show up as a timeout, not exit 2
NOWHERE = "udpin://127.0.0.1:9"


@pytest.mark.parametrize("argv, words", [
    (["--rate", "500"], ["loop_rate_hz", "250"]),
    (["--wind", "7"], ["sim.wind_gear"]),
    (["--controller", "pid"], ["controller.name", "cngftsm"]),
    (["--set", "takeoff.altitude_m=-1"], ["takeoff.altitude_m"]),
    (["--sim"], ["--connect", "--sim"]),
])
def test_bad_flags_exit_2_with_one_line(argv, words, capsys, tmp_path):
    rc = main(["fly", MISSION, "--connect", NOWHERE, "--log-dir", str(tmp_path), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("uam-offboard fly: error:") and "\n" not in err
    for w in words:
        assert w in err


def test_summary_directory_must_exist(capsys, tmp_path):
    rc = main(["fly", MISSION, "--connect", NOWHERE, "--summary",
               str(tmp_path / "no" / "s.json"), "--log-dir", str(tmp_path)])
    assert rc == 2 and "--summary" in capsys.readouterr().err


def test_fly_is_registered_with_its_options(capsys):
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    out = capsys.readouterr().out
    for opt in ("--connect", "--sim", "--summary", "--log-dir", "--quiet", "--wind",
                "--controller", "--rate"):
        assert opt in out


def test_fly_odometry_picks_the_links_path(capsys, tmp_path):
    """``fly --odometry PATH`` reaches the link (VehicleLink(odometry=...)); its choices are
    the link's paths; a wrong one exits 2 before any connection."""
    from uam_offboard.app.cli import ODOMETRY_CHOICES
    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.link.vehicle import ODOMETRY_PATHS
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams

    assert ODOMETRY_CHOICES == ODOMETRY_PATHS
    runner = FlightRunner(load_mission(MISSION), FlyOptions(connect=NOWHERE, odometry="struct"),
                          params=UamParams.paper())
    assert runner.link.odometry_via == "struct"
    assert FlightRunner(load_mission(MISSION), FlyOptions(connect=NOWHERE),
                        params=UamParams.paper()).link.odometry_via == "poll"
    with pytest.raises(SystemExit) as exc:                    # argparse's refusal
        main(["fly", MISSION, "--connect", NOWHERE, "--log-dir", str(tmp_path),
              "--odometry", "carrier-pigeon"])
    assert exc.value.code == 2 and "--odometry" in capsys.readouterr().err
