"""app/preflight.py: the rules that refuse a flight before anything is commanded.

The rules are a pure function of the parameter values (assess_params) and the vehicle's
state (state_refusal); the log-folder check writes a real probe file. The same rules against
the simulator, with real MAVSDK and pymavlink, are in tests/integration/test_preflight.py.
"""

from __future__ import annotations

import math
import os
import subprocess

import pytest

from uam_offboard.app.preflight import (
    EXIT_REFUSED,
    MAX_OF_LOSS_T_S,
    PreflightPolicy,
    PreflightRefused,
    PreflightReport,
    assess_params,
    check_log_dir,
    state_refusal,
)

PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "NAV_DLL_ACT": 0, "GF_ACTION": 2,
                "MPC_THR_HOVER": 0.5, "THR_MDL_FAC": 0.0}


def vals(**changes):
    return {**PX4_DEFAULTS, **changes}


def test_px4_defaults_fly_and_are_shown():
    a = assess_params(vals())
    assert a.refusals == []
    assert a.hover_thrust_norm == 0.5 and a.hover_source == "MPC_THR_HOVER"
    assert a.shown["COM_OBL_RC_ACT"] == "0 (Position mode)"
    assert a.shown["COM_OF_LOSS_T"] == "1 s"
    assert a.shown["GF_ACTION"] == "2 (Hold mode)"
    # PX4's own default NAV_DLL_ACT 0 is Disabled: said, not refused
    assert any(w.startswith("NAV_DLL_ACT 0 (Disabled)") for w in a.warnings)


@pytest.mark.parametrize("act, why", [(-1, "Disabled in PX4 <= v1.13"),
                                      (9, "not a value PX4 defines"),
                                      (6, "Terminate"), (7, "Disarm")])
def test_offboard_loss_action_disabled_unknown_or_dropping_is_refused(act, why):
    a = assess_params(vals(COM_OBL_RC_ACT=act))
    assert len(a.refusals) == 1
    assert "COM_OBL_RC_ACT" in a.refusals[0] and why in a.refusals[0]
    assert "--allow-unsafe-failsafe" in a.refusals[0]


@pytest.mark.parametrize("act", [0, 1, 2, 3, 4, 5])
def test_offboard_loss_actions_that_keep_the_vehicle_flying_are_accepted(act):
    assert assess_params(vals(COM_OBL_RC_ACT=act)).refusals == []


def test_offboard_loss_timeout_longer_than_the_bound_is_refused():
    assert assess_params(vals(COM_OF_LOSS_T=MAX_OF_LOSS_T_S)).refusals == []
    a = assess_params(vals(COM_OF_LOSS_T=MAX_OF_LOSS_T_S + 0.01))
    assert len(a.refusals) == 1 and "COM_OF_LOSS_T 2.01 s is longer than 2 s" in a.refusals[0]
    assert assess_params(vals(COM_OF_LOSS_T=math.nan)).refusals


def test_the_bound_is_what_the_docs_justify():
    # 0.5 g tan(10 deg) T^2: the drift of an attitude setpoint frozen at 10 deg
    drift = [0.5 * 9.81 * math.tan(math.radians(10.0)) * t * t for t in (1.0, 2.0, 3.0)]
    assert [round(d, 1) for d in drift] == [0.9, 3.5, 7.8]
    assert MAX_OF_LOSS_T_S == 2.0


def test_unreadable_offboard_loss_parameters_are_refused():
    a = assess_params(vals(COM_OBL_RC_ACT=None, COM_OF_LOSS_T=None))
    assert len(a.refusals) == 2
    assert all("could not be read" in r for r in a.refusals)


def test_the_override_flag_waives_only_the_failsafe_refusals_and_says_so():
    pol = PreflightPolicy(allow_unsafe_failsafe=True)
    a = assess_params(vals(COM_OBL_RC_ACT=7, COM_OF_LOSS_T=10.0), pol)
    assert a.refusals == [] and len(a.overridden) == 2
    assert sum("accepted: --allow-unsafe-failsafe" in w for w in a.warnings) == 2
    # ... not the hover thrust
    assert assess_params(vals(MPC_THR_HOVER=None), pol).refusals


def test_unreadable_hover_thrust_refuses_unless_given_explicitly():
    a = assess_params(vals(MPC_THR_HOVER=None))
    assert len(a.refusals) == 1 and "--hover-thrust" in a.refusals[0]
    assert math.isnan(a.hover_thrust_norm)          # no silent default
    b = assess_params(vals(MPC_THR_HOVER=None), PreflightPolicy(hover_thrust_norm=0.42))
    assert b.refusals == [] and b.hover_thrust_norm == 0.42
    assert b.hover_source == "--hover-thrust"


def test_hover_thrust_outside_px4_range_is_refused_and_a_flag_that_differs_warns():
    assert assess_params(vals(MPC_THR_HOVER=0.97)).refusals
    assert assess_params(vals(MPC_THR_HOVER=0.05)).refusals
    a = assess_params(vals(MPC_THR_HOVER=0.3), PreflightPolicy(hover_thrust_norm=0.5))
    assert a.hover_thrust_norm == 0.5
    assert any("differs from the vehicle's MPC_THR_HOVER 0.300" in w for w in a.warnings)
    with pytest.raises(ValueError, match="--hover-thrust"):
        PreflightPolicy(hover_thrust_norm=0.95)


def test_unread_thrust_curve_is_linear_and_said():
    a = assess_params(vals(THR_MDL_FAC=None))
    assert a.refusals == [] and a.thr_mdl_fac == 0.0
    assert any(w.startswith("THR_MDL_FAC unread") for w in a.warnings)


def test_absent_link_loss_and_geofence_parameters_are_shown_as_absent():
    a = assess_params(vals(NAV_DLL_ACT=None, GF_ACTION=None))
    assert a.refusals == []
    assert a.shown["NAV_DLL_ACT"] == "absent" and a.shown["GF_ACTION"] == "absent"
    b = assess_params(vals(GF_ACTION=4, NAV_DLL_ACT=6))
    assert any(w.startswith("GF_ACTION 4 (Terminate)") for w in b.warnings)
    assert any(w.startswith("NAV_DLL_ACT 6 (Disarm)") for w in b.warnings)


def test_report_start_line_and_record():
    rep = PreflightReport(vals(GF_ACTION=None), {"GF_ACTION": "absent"}, assess_params(
        vals(GF_ACTION=None)), PreflightPolicy(), {"MAV_SYS_ID": 1, "COM_OBL_RC_ACT": 0})
    line = rep.start_line()
    assert "\n" not in line
    assert line.startswith("vehicle: offboard loss COM_OBL_RC_ACT 0 (Position mode) after "
                           "COM_OF_LOSS_T 1 s; NAV_DLL_ACT 0 (Disabled); GF_ACTION absent; "
                           "hover 0.500 (MPC_THR_HOVER)")
    p = rep.log_params()
    assert p["MAV_SYS_ID"] == 1 and p["MPC_THR_HOVER"] == 0.5
    assert isinstance(p["COM_OBL_RC_ACT"], int) and "GF_ACTION" not in p
    r = rep.record()
    assert r["unread"] == {"GF_ACTION": "absent"} and r["hover_thrust_source"] == "MPC_THR_HOVER"


@pytest.mark.parametrize("armed, in_air, landed, kind", [
    (True, False, "ON_GROUND", "armed"), (True, True, "IN_AIR", "in_air"),
    (False, False, "IN_AIR", "in_air"), (True, False, "TAKING_OFF", "in_air"),
    (True, False, "LANDING", "in_air")])
def test_a_vehicle_not_disarmed_on_the_ground_is_refused(armed, in_air, landed, kind):
    r = state_refusal(armed=armed, in_air=in_air, landed_state=landed, flight_mode="HOLD")
    assert isinstance(r, PreflightRefused) and r.kind == kind
    assert r.exit_code == EXIT_REFUSED == 3
    assert "nothing was sent to it" in str(r) and "\n" not in str(r)


def test_a_disarmed_vehicle_on_the_ground_is_not_refused():
    assert state_refusal(armed=False, in_air=False, landed_state="ON_GROUND",
                         flight_mode="HOLD") is None


def test_log_dir_is_created_and_probed_without_leaving_files(tmp_path):
    d = check_log_dir(tmp_path / "a" / "b")
    assert d.is_dir() and list(d.iterdir()) == []


def test_log_dir_under_a_file_is_refused_in_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(PreflightRefused) as ei:
        check_log_dir(tmp_path / "file" / "logs")
    assert ei.value.kind == "log_dir" and "is not writable" in str(ei.value)
    assert "\n" not in str(ei.value)


def _mount_tmpfs(path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


def test_a_full_filesystem_is_refused(tmp_path):
    mnt = tmp_path / "full"
    if not _mount_tmpfs(mnt, "64k"):
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
        with pytest.raises(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
        os.close(fd)
        with pytest.raises(PreflightRefused, match="No space left on device"):
            check_log_dir(mnt)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
