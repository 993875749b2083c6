"""The sim's commander: PX4 modes, arming, offboard rules, failsafes and parameters.

The vehicle here is a recorder of ``command_*`` calls whose read-outs the test sets (the
commander's contract with SimVehicle); the messages are real pymavlink objects.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from uam_offboard.sim.commander import (
    ARM_JOINT_RAD_PER_UNIT,
    FORCE_DISARM_MAGIC,
    Commander,
    ParamStore,
    mavlink,
    px4_custom_mode,
)

ACC, DEN, UNS = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


class RecordedVehicle:
    def __init__(self):
        self.t_s = 0.0
        self.pos_ned_m = np.zeros(3)
        self.vel_ned_m_s = np.zeros(3)
        self.euler_ned_rad = np.zeros(3)
        self.landed = True
        self.last = None
        self.arm = None

    def command_idle(self):
        self.last = ("idle",)

    def command_attitude(self, q, thrust, rates=None):
        self.last = ("attitude", tuple(q), thrust, None if rates is None else tuple(rates))

    def command_rates(self, rates, thrust):
        self.last = ("rates", tuple(rates), thrust)

    def command_position(self, pos, vel=None, yaw=None, max_speed=None):
        self.last = ("position", tuple(pos), None if vel is None else tuple(vel), yaw)

    def command_velocity(self, vel, yaw=None):
        self.last = ("velocity", tuple(vel), yaw)

    def command_arm(self, joints):
        self.arm = tuple(joints)


def acks(outs):
    return [o.msg.result for o in outs if isinstance(o.msg, mavlink.MAVLink_command_ack_message)]


def texts(outs):
    out = []
    for o in outs:
        if isinstance(o.msg, mavlink.MAVLink_statustext_message):
            t = o.msg.text
            out.append(t.decode() if isinstance(t, bytes) else t)
    return out


def att_sp(thrust=0.5, q=(1.0, 0.0, 0.0, 0.0), t_ms=0, mask=7):
    return mavlink.MAVLink_set_attitude_target_message(t_ms, 1, 1, mask, list(q), 0.1, 0.2, 0.3,
                                                       thrust)


@pytest.fixture
def veh():
    return RecordedVehicle()


@pytest.fixture
def cmd(veh):
    return Commander(veh, sysid=1, hover_thrust_norm=0.42, thr_mdl_fac=0.3,
                     home_alt_amsl_m=488.0)


def stream(cmd, t0, t1, rate_hz=20.0, thrust=0.5, changing=False):
    """Setpoints from t0 to t1 (inclusive) at rate_hz; returns the last time."""
    n = int(round((t1 - t0) * rate_hz))
    for i in range(n + 1):
        t = t0 + i / rate_hz
        cmd.handle_message(att_sp(thrust + (1e-3 * i if changing else 0.0)), t)
        cmd.update(t)
    return t0 + n / rate_hz


def offboard(cmd, t):
    return acks(cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (CUSTOM, 6, 0, 0, 0, 0, 0), t))


# ------------------------------------------------------------------ modes and heartbeat
def test_custom_mode_encoding_matches_px4():
    # Given PX4's layout main << 16 | sub << 24 (MAVLINK_NOTES: offboard = 393216)
    assert px4_custom_mode(6) == 393216
    assert px4_custom_mode(4, 3) == (4 << 16) | (3 << 24)


def test_boots_disarmed_in_hold_and_heartbeat_says_so(cmd, veh):
    hb = cmd.heartbeat()
    assert hb.custom_mode == px4_custom_mode(4, 3)
    # PX4 get_mavlink_mode_and_state: custom + auto/guided/stabilize flags for AUTO modes
    f = mavlink
    assert hb.base_mode == (f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | f.MAV_MODE_FLAG_AUTO_ENABLED
                            | f.MAV_MODE_FLAG_GUIDED_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert veh.last == ("idle",)


def test_arm_sets_armed_bit_active_status_and_requests_a_heartbeat(cmd):
    cmd.heartbeat_due = False
    outs = cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.0)
    assert acks(outs) == [ACC]
    assert cmd.heartbeat_due
    hb = cmd.heartbeat()
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_unknown_command_is_acked_unsupported(cmd):
    assert acks(cmd.handle_command(31337, (0,) * 7, 0.0)) == [UNS]


def test_modes_that_need_rc_are_denied(cmd):
    for main in (1, 2, 5, 7):   # MANUAL, ALTCTL, ACRO, STABILIZED
        assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE,
                                       (CUSTOM, main, 0, 0, 0, 0, 0), 0.0)) == [DEN]


def test_set_mode_without_custom_flag_is_unsupported(cmd):
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (0, 6, 0, 0, 0, 0, 0), 0)) == [UNS]


# ------------------------------------------------------------------ offboard entry
def test_offboard_denied_without_any_setpoint(cmd):
    assert offboard(cmd, 5.0) == [DEN]
    assert cmd.mode.name == "HOLD"


def test_offboard_accepted_right_after_the_first_setpoint_like_px4(cmd):
    # PX4 offboardCheck.cpp: the signal is there as soon as one setpoint is younger than
    # COM_OF_LOSS_T (MAVSDK's examples call offboard.start() right after the first set_*())
    cmd.handle_message(att_sp(), 1.0)
    assert offboard(cmd, 1.0) == [ACC]
    assert cmd.heartbeat().custom_mode == 393216


def test_offboard_denied_once_the_last_setpoint_is_older_than_com_of_loss_t(cmd):
    cmd.handle_message(att_sp(), 1.0)
    assert offboard(cmd, 1.0 + 1.01) == [DEN]
    cmd.params.set("COM_OF_LOSS_T", 2.0)
    assert offboard(cmd, 1.0 + 1.9) == [ACC]


def test_opt_in_entry_rule_wants_one_second_of_stream(cmd):
    cmd.params.set("UAM_OF_ENTRY_T", 1.0)
    # Given setpoints at 20 Hz from t = 0
    stream(cmd, 0.0, 0.9)
    # Then 0.9 s of stream is not enough (PX4 v1.16: more than a second) ...
    assert offboard(cmd, 0.9) == [DEN]
    stream(cmd, 0.95, 1.05)
    # ... and 1.05 s is
    assert offboard(cmd, 1.05) == [ACC]
    assert cmd.heartbeat().custom_mode == 393216


def test_opt_in_entry_rule_denies_a_stream_slower_than_2hz(cmd):
    cmd.params.set("UAM_OF_ENTRY_T", 1.0)
    stream(cmd, 0.0, 3.0, rate_hz=1.5)
    assert offboard(cmd, 3.0) == [DEN]


def test_opt_in_entry_rule_denies_a_stream_with_a_gap(cmd):
    cmd.params.set("UAM_OF_ENTRY_T", 1.0)
    stream(cmd, 0.0, 2.0)
    assert offboard(cmd, 2.6) == [DEN]       # last setpoint 0.6 s ago: a gap > 0.5 s


def test_entry_time_zero_accepts_a_single_recent_setpoint(cmd):
    cmd.params.set("UAM_OF_ENTRY_T", 0.0)
    cmd.handle_message(att_sp(), 1.0)
    assert offboard(cmd, 1.1) == [ACC]


def test_armed_offboard_applies_each_setpoint_to_the_vehicle(cmd, veh):
    stream(cmd, 0.0, 1.2)
    assert offboard(cmd, 1.2) == [ACC]
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1.2)
    cmd.handle_message(att_sp(0.7, q=(0.0, 0.0, 0.0, 2.0), mask=1 | 2), 1.25)
    # quaternion normalised; yaw-rate feed-forward kept, roll/pitch rates ignored (mask 3)
    assert veh.last == ("attitude", (0.0, 0.0, 0.0, 1.0), pytest.approx(0.7),
                        (0.0, 0.0, pytest.approx(0.3)))


def test_body_rate_setpoint_when_attitude_is_ignored(cmd, veh):
    stream(cmd, 0.0, 1.2)
    offboard(cmd, 1.2)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1.2)
    cmd.handle_message(att_sp(0.55, mask=mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE), 1.3)
    assert veh.last[0] == "rates"
    assert veh.last[1] == pytest.approx((0.1, 0.2, 0.3), rel=1e-6)


def test_invalid_setpoints_are_not_proof_of_life(cmd):
    for i in range(30):
        cmd.handle_message(att_sp(math.nan), i * 0.05)
        cmd.handle_message(att_sp(0.5, q=(0.0, 0.0, 0.0, 0.0)), i * 0.05)
    assert offboard(cmd, 1.5) == [DEN]


def test_position_setpoint_with_mavsdk_type_mask_commands_position_and_yaw(cmd, veh):
    # MAVSDK set_position_ned: frame LOCAL_NED, type_mask 0x9F8 (position + yaw)
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0)
    for i in range(25):
        cmd.handle_message(msg, i * 0.05)
    assert offboard(cmd, 1.2) == [ACC]
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1.2)
    assert veh.last == ("position", (1.0, 2.0, -3.0), None, 0.5)


def test_velocity_setpoint_in_body_frame_is_rotated_by_yaw(cmd, veh):
    veh.euler_ned_rad = np.array([0.0, 0.0, math.pi / 2])
    # velocity only (positions and accelerations ignored), yaw and yaw rate ignored
    mask = 0x7 | 0x1C0 | 0x400 | 0x800
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_BODY_NED, mask, 0, 0, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0)
    for i in range(25):
        cmd.handle_message(msg, i * 0.05)
    offboard(cmd, 1.2)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1.2)
    kind, vel, yaw = veh.last
    assert kind == "velocity" and yaw is None
    assert vel == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)   # forward at yaw 90 deg = east


# ------------------------------------------------------------------ loss failsafes
def _fly_offboard(cmd, veh, t_end=1.2):
    stream(cmd, 0.0, t_end, changing=True)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), t_end)
    assert offboard(cmd, t_end) == [ACC]
    veh.landed = False
    veh.pos_ned_m = np.array([1.0, 2.0, -3.0])
    cmd.update(t_end)
    return t_end


@pytest.mark.parametrize("action, mode, armed", [
    (0, "HOLD", True), (1, "HOLD", True), (2, "HOLD", True), (3, "RTL", True), (4, "LAND", True), (5, "HOLD", True),
    (6, "HOLD", False), (7, "HOLD", False)])
def test_loss_failsafe_runs_com_obl_rc_act_after_com_of_loss_t(cmd, veh, action, mode, armed):
    cmd.params.set("COM_OBL_RC_ACT", action)
    cmd.params.set("COM_OF_LOSS_T", 0.7)
    t = _fly_offboard(cmd, veh)
    # Given no setpoint after t: still offboard 0.65 s later ...
    cmd.update(t + 0.65)
    assert cmd.mode.name == "OFFBOARD"
    # ... and the action 0.75 s later, with a STATUSTEXT naming it
    outs = cmd.update(t + 0.75)
    assert cmd.mode.name == mode and cmd.armed is armed
    assert any("Failsafe: offboard setpoints lost" in x for x in texts(outs))


def test_hold_failsafe_holds_where_the_vehicle_was(cmd, veh):
    cmd.params.set("COM_OBL_RC_ACT", 5)
    t = _fly_offboard(cmd, veh)
    cmd.update(t + 1.1)
    assert veh.last[0] == "position" and veh.last[1] == (1.0, 2.0, -3.0)


def test_land_failsafe_descends_at_mpc_land_speed(cmd, veh):
    cmd.params.set("COM_OBL_RC_ACT", 4)
    cmd.params.set("MPC_LAND_SPEED", 0.9)
    t = _fly_offboard(cmd, veh)
    cmd.update(t + 1.1)
    # PX4 land: horizontal position held where the failsafe began, down at MPC_LAND_SPEED
    kind, pos, vel, _ = veh.last
    assert kind == "position" and pos[:2] == (1.0, 2.0) and math.isnan(pos[2])
    assert math.isnan(vel[0]) and math.isnan(vel[1]) and vel[2] == 0.9


def test_staleness_rule_off_by_default_unchanged_stream_keeps_offboard(cmd, veh):
    t = _fly_offboard(cmd, veh)
    t = stream(cmd, t, t + 5.0)                # MAVSDK-style re-sent identical setpoints
    assert cmd.mode.name == "OFFBOARD"


def test_staleness_rule_catches_resent_unchanged_setpoints(cmd, veh):
    cmd.params.set("UAM_OF_STALE_T", 0.5)
    cmd.params.set("COM_OBL_RC_ACT", 5)
    t = _fly_offboard(cmd, veh)
    # a changing stream is fine ...
    t = stream(cmd, t, t + 1.0, changing=True)
    assert cmd.mode.name == "OFFBOARD"
    # ... the same setpoint re-sent at 20 Hz for more than 0.5 s is not
    outs = []
    for i in range(1, 10):
        cmd.handle_message(att_sp(0.5), t + 0.05 * i)
        outs += cmd.update(t + 0.05 * i)
    assert cmd.mode.name == "OFFBOARD"          # unchanged for 0.4 s
    for i in range(10, 14):
        cmd.handle_message(att_sp(0.5), t + 0.05 * i)
        outs += cmd.update(t + 0.05 * i)
    assert cmd.mode.name == "HOLD"
    assert any("stale" in x for x in texts(outs))


def test_stale_stream_does_not_allow_offboard_entry(cmd):
    cmd.params.set("UAM_OF_STALE_T", 0.5)
    stream(cmd, 0.0, 1.5)                      # 1.5 s of one unchanged setpoint
    assert offboard(cmd, 1.5) == [DEN]


# ------------------------------------------------------------------ arming rules
def test_preflight_disarm_after_com_disarm_prflt_when_not_taken_off(cmd):
    cmd.params.set("COM_DISARM_PRFLT", 3.0)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 10.0)
    cmd.update(12.9)
    assert cmd.armed
    outs = cmd.update(13.0)
    assert not cmd.armed and any("no takeoff" in x for x in texts(outs))


def test_preflight_disarm_off_when_zero(cmd):
    cmd.params.set("COM_DISARM_PRFLT", 0.0)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.0)
    cmd.update(100.0)
    assert cmd.armed


def test_landing_ends_disarmed_after_com_disarm_land(cmd, veh):
    t = _fly_offboard(cmd, veh)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_NAV_LAND, (0,) * 7, t)) == [ACC]
    assert veh.last[0] == "position" and veh.last[2][2] == 0.7
    assert cmd.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    veh.landed = True
    cmd.update(t + 1.0)
    cmd.update(t + 2.9)
    assert cmd.armed
    cmd.update(t + 3.0)
    assert not cmd.armed and cmd.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert veh.last == ("idle",)


def test_land_mode_prevents_arming(cmd):
    cmd.handle_command(mavlink.MAV_CMD_NAV_LAND, (0,) * 7, 0.0)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6, 0.1)) \
        == [DEN]
    assert not cmd.prearm_ok


def test_disarm_in_air_needs_the_force_code(cmd, veh):
    _fly_offboard(cmd, veh)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0,) * 7, 2.0)) == [DEN]
    assert cmd.armed
    outs = cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                              (0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0), 2.1)
    assert acks(outs) == [ACC] and not cmd.armed


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds(cmd, veh):
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6, 0.0)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (math.nan,), 0.1)) \
        == [ACC]
    assert cmd.mode.name == "TAKEOFF"
    assert veh.last[0] == "position" and veh.last[1] == (0.0, 0.0, -2.5)
    veh.landed = False
    veh.pos_ned_m = np.array([0.0, 0.0, -2.45])
    cmd.update(3.0)
    assert cmd.mode.name == "HOLD" and veh.last[1] == (0.0, 0.0, -2.5)


def test_takeoff_altitude_param7_is_amsl(cmd, veh):
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6, 0.0)
    cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (488.0 + 4.0,), 0.1)
    assert veh.last[1] == pytest.approx((0.0, 0.0, -4.0))


def test_takeoff_denied_when_disarmed(cmd):
    assert acks(cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (math.nan,), 0)) == [DEN]


# ------------------------------------------------------------------ duplicates
def test_resent_takeoff_is_acked_again_without_moving_the_target(cmd, veh):
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6, 0.0)
    p = (0,) * 6 + (math.nan,)
    cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, p, 0.1, 245, 190)
    target = veh.last
    veh.pos_ned_m = np.array([0.0, 0.0, -1.0])    # climbing when the resend arrives
    veh.landed = False
    outs = cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, p, 0.6, 245, 190)
    assert acks(outs) == [ACC] and veh.last == target


def test_arm_again_after_an_auto_disarm_really_arms(cmd):
    cmd.params.set("COM_DISARM_PRFLT", 1.0)
    arm = (1,) + (0,) * 6
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, arm, 0.0, 245, 190)
    cmd.update(1.0)
    assert not cmd.armed
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, arm, 1.5, 245, 190)) \
        == [ACC]
    assert cmd.armed


def test_denied_command_is_evaluated_again(cmd):
    assert offboard(cmd, 0.0) == [DEN]
    stream(cmd, 0.0, 1.2)
    assert offboard(cmd, 1.2) == [ACC]


# ------------------------------------------------------------------ arm joints
def test_set_actuator_maps_minus_one_one_to_joint_angles(cmd, veh):
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_SET_ACTUATOR,
                              (0.5, -1.0, math.nan, math.nan, math.nan, math.nan, 0.0), 0)
    assert acks(outs) == [ACC]
    assert veh.arm == pytest.approx((0.5 * ARM_JOINT_RAD_PER_UNIT, -math.pi / 2))
    # NaN leaves a joint where it was
    cmd.handle_command(mavlink.MAV_CMD_DO_SET_ACTUATOR,
                       (math.nan, 0.25, math.nan, math.nan, math.nan, math.nan, 0.0), 1)
    assert veh.arm == pytest.approx((math.pi / 4, math.pi / 8))


def test_set_actuator_out_of_range_is_denied_and_changes_nothing(cmd, veh):
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_SET_ACTUATOR,
                              (1.5, 0.0, math.nan, math.nan, math.nan, math.nan, 0.0), 0)
    assert acks(outs) == [DEN] and veh.arm is None
    assert "outside -1..1" in texts(outs)[0]


# ------------------------------------------------------------------ parameters
def test_params_initialised_from_the_vehicle_propulsion(cmd):
    assert cmd.params["MPC_THR_HOVER"] == pytest.approx(0.42)
    assert cmd.params["THR_MDL_FAC"] == pytest.approx(0.3)


def test_int_param_uses_px4_bytewise_encoding(cmd):
    cmd.params.set("COM_OBL_RC_ACT", 4)
    pv = cmd.params.param_value("COM_OBL_RC_ACT")
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
    # the int32 bits travel in the float field (4 as a float would be 4.0)
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
    assert pv.param_value != 4.0


def test_param_set_int_decodes_bytewise_and_echoes_param_value(cmd):
    wire = struct.unpack("<f", struct.pack("<i", 7))[0]
    msg = mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire,
                                            mavlink.MAV_PARAM_TYPE_INT32)
    outs = cmd.handle_message(msg, 0.0)
    assert cmd.params["COM_OBL_RC_ACT"] == 7
    assert outs[0].to == "all" and outs[0].msg.param_id == "COM_OBL_RC_ACT"


def test_param_set_out_of_range_keeps_the_value_and_says_why(cmd):
    msg = mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", -2.0,
                                            mavlink.MAV_PARAM_TYPE_REAL32)
    outs = cmd.handle_message(msg, 0.0)
    assert cmd.params["COM_OF_LOSS_T"] == 1.0
    assert outs[0].msg.param_value == pytest.approx(1.0)
    assert texts(outs) == ["COM_OF_LOSS_T: expected 0..60 [s], got -2"]


def test_param_list_has_index_and_count(cmd):
    outs = cmd.handle_message(mavlink.MAVLink_param_request_list_message(1, 1), 0.0)
    names = [o.msg.param_id for o in outs]
    for required in ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_PRFLT",
                     "THR_MDL_FAC", "UAM_OF_STALE_T"):
        assert required in names
    assert [o.msg.param_index for o in outs] == list(range(len(outs)))
    assert {o.msg.param_count for o in outs} == {len(outs)}


def test_param_read_by_index_and_unknown_name(cmd):
    out = cmd.handle_message(mavlink.MAVLink_param_request_read_message(1, 1, b"", 0), 0.0)
    assert out[0].msg.param_index == 0
    assert cmd.handle_message(mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE", -1), 0) \
        == []


def test_read_only_param_cannot_be_set():
    store = ParamStore(MAV_SYS_ID=3)
    assert store.set("MAV_SYS_ID", 5) == "MAV_SYS_ID is read-only"
    assert store["MAV_SYS_ID"] == 3


def test_absurd_takeoff_altitude_is_denied(cmd):
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,) + (0,) * 6, 0.0)
    for alt_amsl in (1e30, 488.0 - 5.0):
        outs = cmd.handle_command(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (alt_amsl,), 0.1)
        assert acks(outs) == [DEN] and cmd.mode.name == "HOLD"
        assert texts(outs)[0].startswith("Takeoff denied: altitude")


def test_random_well_formed_messages_never_raise_nor_command_non_finite_values(veh):
    # Given 5000 CRC-valid messages of the handled types with hostile field values
    rng = np.random.default_rng(5)
    cmd = Commander(veh)
    specials = [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, 1.0, -1.0, 21196.0, 6.0, 4.0]
    commanded = []

    def val():
        return float(rng.choice(specials)) if rng.random() < 0.5 else float(rng.normal(0, 5))

    cmds = [400, 22, 21, 20, 176, 187, 31337, 192, 34, 178, 185, 224]
    for i in range(8000):
        t = i * 0.01
        kind = i % 8
        if kind == 0:
            msg = mavlink.MAVLink_command_long_message(1, 1, int(rng.choice(cmds)), 0,
                                                       *[val() for _ in range(7)])
        elif kind == 1:
            msg = mavlink.MAVLink_set_attitude_target_message(
                0, 1, 1, int(rng.integers(0, 256)), [val() for _ in range(4)], val(), val(),
                val(), val())
        elif kind == 2:
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, int(rng.integers(0, 22)), int(rng.integers(0, 4096)),
                *[val() for _ in range(11)])
        elif kind == 3:
            name = rng.choice([b"COM_OBL_RC_ACT", b"COM_OF_LOSS_T", b"MAV_SYS_ID", b"\xff\xfe"])
            msg = mavlink.MAVLink_param_set_message(1, 1, bytes(name), val(),
                                                    int(rng.integers(0, 11)))
        elif kind == 4:
            msg = mavlink.MAVLink_command_int_message(
                1, 1, int(rng.integers(0, 12)), int(rng.choice(cmds)), 0, 0,
                *[val() for _ in range(4)], int(rng.integers(-2**31, 2**31)),
                int(rng.integers(-2**31, 2**31)), val())
        elif kind == 5:
            msg = mavlink.MAVLink_manual_control_message(
                int(rng.choice([0, 1, 7])), *[int(rng.integers(-32768, 32768)) for _ in range(4)],
                0)
        elif kind == 6:
            msg = mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, int(rng.integers(0, 12)), int(rng.integers(0, 4096)),
                int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
                *[val() for _ in range(9)])
        else:
            pick = int(rng.integers(0, 5))
            mt = int(rng.integers(0, 3))
            if pick == 0:
                msg = mavlink.MAVLink_mission_count_message(1, 1, int(rng.integers(0, 700)), mt)
            elif pick == 1:
                msg = mavlink.MAVLink_mission_item_int_message(
                    1, 1, int(rng.integers(0, 5)), int(rng.integers(0, 12)),
                    int(rng.choice([16, 20, 21, 22, 19, 17, 178, 5001, 5003, 9999])), 0, 1,
                    *[val() for _ in range(4)], int(rng.integers(-2**31, 2**31)),
                    int(rng.integers(-2**31, 2**31)), val(), mt)
            elif pick == 2:
                msg = mavlink.MAVLink_mission_request_int_message(1, 1, int(rng.integers(0, 9)),
                                                                  mt)
            elif pick == 3:
                msg = mavlink.MAVLink_mission_set_current_message(1, 1, int(rng.integers(0, 9)))
            else:
                msg = mavlink.MAVLink_set_mode_message(1, int(rng.integers(0, 256)),
                                                       int(rng.integers(0, 2**32)))
        veh.landed = bool(rng.random() < 0.5)
        cmd.handle_message(msg, t)
        cmd.update(t)
        commanded.append(veh.last)
    # Then no command the vehicle got had an infinite value, and all but position and
    # velocity setpoints (where NaN is PX4's "axis not set") were finite
    for c in commanded:
        for k, part in enumerate(c[1:]):
            if part is None:
                continue
            a = np.asarray(part, dtype=float)
            assert not np.any(np.isinf(a)), c
            if not (c[0] in ("position", "velocity") and k in (0, 1)):
                assert np.all(np.isfinite(a)), c
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT"):
        spec = cmd.params.spec(name)
        assert spec.lo <= cmd.params[name] <= spec.hi
    assert cmd.params["MAV_SYS_ID"] == 1


# ------------------------------------------------------------------ PX4 setpoint rules
def _armed_offboard(cmd, t=1.0):
    cmd.handle_message(att_sp(), t)
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), t)
    assert offboard(cmd, t) == [ACC]
    return t


def pos_sp(mask, frame=mavlink.MAV_FRAME_LOCAL_NED, p=(1.0, 2.0, -3.0), v=(0.5, 0.0, 0.0),
           a=(0.0, 0.0, 0.0), yaw=0.25, yaw_rate=0.0):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *p, *v, *a, yaw, yaw_rate)


def test_attitude_setpoint_ignoring_thrust_is_no_proof_of_life(cmd, veh):
    # PX4 v1.16.2 (PR #27627): THROTTLE_IGNORE without thrust_body refreshes nothing
    for i in range(30):
        cmd.handle_message(att_sp(0.5, mask=7 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE),
                           i * 0.05)
    assert offboard(cmd, 1.5) == [DEN]
    # and in OFFBOARD such a message is dropped: the last good setpoint stays applied
    t = _armed_offboard(cmd, 2.0)
    before = veh.last
    cmd.handle_message(att_sp(0.9, q=(0.0, 1.0, 0.0, 0.0),
                              mask=7 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE), t + 0.1)
    assert veh.last == before
    cmd.update(t + 1.05)                       # only the ignored messages since t: lost
    assert cmd.mode.name == "HOLD" and cmd.failsafe_reason.startswith("offboard setpoints lost")


def test_thrust_body_set_uses_minus_thrust_body_z(cmd, veh):
    _armed_offboard(cmd)
    msg = mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 7 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE | 32, [1.0, 0, 0, 0],
        0, 0, 0, 0.0)
    msg.thrust_body = [0.0, 0.0, -0.61]    # the MAVLink 2 extension (pymavlink 2.4 lacks it)
    cmd.handle_message(msg, 1.1)
    assert veh.last[0] == "attitude" and veh.last[2] == pytest.approx(0.61)


def test_attitude_mode_feeds_forward_only_the_yaw_rate(cmd, veh):
    _armed_offboard(cmd)
    cmd.handle_message(att_sp(0.6, mask=0), 1.1)            # q and all three rates given
    assert veh.last[3] == (0.0, 0.0, pytest.approx(0.3))    # PX4 yaw_sp_move_rate only


def test_body_rates_need_roll_and_pitch_rate(cmd, veh):
    att_ign = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    for i in range(25):                     # only the yaw rate: neither attitude nor rates
        cmd.handle_message(att_sp(0.5, mask=att_ign | 1 | 2), i * 0.05)
    assert offboard(cmd, 1.2) == [DEN]
    cmd.handle_message(att_sp(0.5, mask=att_ign | 4), 1.25)   # roll + pitch, yaw ignored
    assert offboard(cmd, 1.25) == [ACC]
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1.25)
    assert veh.last[0] == "rates" and veh.last[1] == pytest.approx((0.1, 0.2, 0.0), rel=1e-6)


@pytest.mark.parametrize("frame", [mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                                   mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_GLOBAL])
def test_position_target_in_an_unsupported_frame_is_refused_with_a_text(cmd, frame):
    outs = []
    for i in range(25):
        outs += cmd.handle_message(pos_sp(0x9F8, frame=frame), i * 0.05)
    assert offboard(cmd, 1.2) == [DEN]
    said = texts(outs)
    assert said == [f"SET_POSITION_TARGET_LOCAL_NED frame {frame} unsupported"]


def test_position_target_with_nothing_set_or_with_force_is_refused(cmd):
    outs = cmd.handle_message(pos_sp(0xFFF & ~0xC00 | 0x1FF), 0.0)      # all ignored
    assert texts(outs) == ["SET_POSITION_TARGET_LOCAL_NED invalid"]
    outs = cmd.handle_message(pos_sp(0x3F | mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET), 0.1)
    assert texts(outs) == ["SET_POSITION_TARGET_LOCAL_NED force not supported"]
    assert offboard(cmd, 0.2) == [DEN]


def test_position_target_axes_ignored_or_nan_are_not_set(cmd, veh):
    _armed_offboard(cmd)
    # x, y position; z velocity (MAVSDK-style mixes are per axis in PX4)
    cmd.handle_message(pos_sp(4 | 8 | 16 | 0x1C0 | 0x800, p=(1.0, math.nan, 9.0),
                              v=(0, 0, -0.5)), 1.1)
    kind, pos, vel, yaw = veh.last
    assert kind == "position" and yaw == 0.25
    assert pos[0] == 1.0 and math.isnan(pos[1]) and math.isnan(pos[2])
    assert math.isnan(vel[0]) and math.isnan(vel[1]) and vel[2] == -0.5


def test_body_ned_velocity_is_rotated_by_the_full_attitude(cmd, veh):
    veh.euler_ned_rad = np.array([0.0, math.radians(30.0), math.pi / 2])   # pitched, east
    _armed_offboard(cmd)
    cmd.handle_message(pos_sp(0x7 | 0x1C0 | 0x400 | 0x800, frame=mavlink.MAV_FRAME_BODY_NED,
                              v=(1.0, 0.0, 0.0)), 1.1)
    kind, vel, _ = veh.last
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    assert kind == "velocity" and vel == pytest.approx((0.0, c, -s), abs=1e-9)


def test_acceleration_only_setpoint_tilts_the_thrust_and_scales_by_hover(cmd, veh):
    _armed_offboard(cmd)
    # MAVSDK set_acceleration_ned: a_north = 1 m/s^2, hover 0.42 (fixture)
    cmd.handle_message(pos_sp(0x3F | 0x400 | 0x800, a=(1.0, 0.0, 0.0)), 1.1)
    kind, q, thrust, _ = veh.last
    from uam_offboard.rotations import quat_to_euler_zyx
    roll, pitch, yaw = quat_to_euler_zyx(np.array(q))
    assert kind == "attitude" and roll == pytest.approx(0.0, abs=1e-9)
    assert pitch == pytest.approx(-math.atan2(1.0, 9.80665), rel=1e-6)   # nose down
    assert thrust == pytest.approx(0.42 * math.hypot(1.0, 9.80665) / 9.80665, rel=1e-6)


def test_yaw_rate_setpoint_turns_the_yaw_between_messages(cmd, veh):
    _armed_offboard(cmd)
    cmd.handle_message(pos_sp(0x7 | 0x1C0 | 0x400, v=(0.0, 0.0, 0.0), yaw_rate=0.5), 1.1)
    cmd.update(1.15)
    cmd.update(1.2)
    assert veh.last[0] == "velocity" and veh.last[2] == pytest.approx(0.5 * 0.1, abs=1e-9)


def test_global_position_target_goes_through_home(cmd, veh):
    _armed_offboard(cmd)
    lat, lon, _ = cmd.home.to_global((10.0, -5.0, 0.0))
    msg = mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8, lat, lon, 4.0, 0, 0, 0,
        0, 0, 0, 0.0, 0)
    cmd.handle_message(msg, 1.1)
    kind, pos, _, _ = veh.last
    assert kind == "position" and pos == pytest.approx((10.0, -5.0, -4.0), abs=0.02)
    msg.coordinate_frame = mavlink.MAV_FRAME_GLOBAL_INT
    msg.alt = 488.0 + 6.0                                   # AMSL
    cmd.handle_message(msg, 1.2)
    assert veh.last[1][2] == pytest.approx(-6.0, abs=1e-6)


def test_offboard_loss_disarmed_changes_nothing(cmd):
    cmd.handle_message(att_sp(), 0.0)
    assert offboard(cmd, 0.0) == [ACC]
    cmd.update(5.0)
    assert cmd.mode.name == "OFFBOARD" and not cmd.armed       # PX4: no failsafe disarmed


# ------------------------------------------------------------------ a pilot
def sticks(x=0, y=0, z=500, r=0, target=1):
    return mavlink.MAVLink_manual_control_message(target, x, y, z, r, 0)


def set_mode(cmd, main, sub=0, t=0.0):
    return acks(cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (CUSTOM, main, sub, 0, 0, 0, 0),
                                   t))


def pilot_stream(cmd, t0, t1, rate_hz=20.0, **kw):
    n = int(round((t1 - t0) * rate_hz))
    for i in range(n + 1):
        t = t0 + i / rate_hz
        cmd.handle_message(sticks(**kw), t)
        cmd.update(t)
    return t0 + n / rate_hz


def airborne_in(cmd, veh, main, t=0.0):
    cmd.handle_message(sticks(), t)
    assert set_mode(cmd, main, 0, t) == [ACC]
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0),
                                   t)) == [ACC]
    veh.landed = False
    veh.pos_ned_m = np.array([1.0, 2.0, -3.0])
    cmd.update(t)
    return t


@pytest.mark.parametrize("main, name", [(1, "MANUAL"), (2, "ALTCTL"), (3, "POSCTL"),
                                        (5, "ACRO"), (7, "STABILIZED")])
def test_manual_modes_need_sticks_like_px4(cmd, main, name):
    # PX4 mode_requirements.cpp: mode_req_manual_control
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (CUSTOM, main, 0, 0, 0, 0, 0), 0.0)
    assert acks(outs) == [DEN] and texts(outs) == [f"{name} denied: no manual control input"]
    cmd.handle_message(sticks(), 0.1)
    cmd.heartbeat_due = False
    assert set_mode(cmd, main, 0, 0.2) == [ACC]
    assert cmd.mode.name == name and cmd.heartbeat_due
    hb = cmd.heartbeat()
    assert hb.custom_mode == px4_custom_mode(main)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    # sticks gone for COM_RC_LOSS_T: no longer selectable
    cmd.handle_command(mavlink.MAV_CMD_DO_SET_MODE, (CUSTOM, 4, 3, 0, 0, 0, 0), 0.3)
    assert set_mode(cmd, main, 0, 0.1 + 0.51) == [DEN]


def test_legacy_set_mode_message_is_acked_like_px4(cmd):
    msg = mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                           px4_custom_mode(4, 6))
    outs = cmd.handle_message(msg, 0.0)
    assert acks(outs) == [ACC] and cmd.mode.name == "LAND"
    assert outs[0].msg.command == mavlink.MAV_CMD_DO_SET_MODE


def test_base_mode_without_custom_flag_maps_like_px4(cmd):
    cmd.handle_message(sticks(), 0.0)
    f = mavlink
    bm = float(f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | f.MAV_MODE_FLAG_GUIDED_ENABLED)
    assert acks(cmd.handle_command(f.MAV_CMD_DO_SET_MODE, (bm, 0, 0, 0, 0, 0, 0), 0.1)) == [ACC]
    assert cmd.mode.name == "POSCTL"
    bm = float(f.MAV_MODE_FLAG_AUTO_ENABLED)
    assert acks(cmd.handle_command(f.MAV_CMD_DO_SET_MODE, (bm, 0, 0, 0, 0, 0, 0), 0.1)) == [DEN]


def test_posctl_centre_sticks_hold_where_the_vehicle_is(cmd, veh):
    t = airborne_in(cmd, veh, 3)
    t = pilot_stream(cmd, t, t + 0.2)
    kind, pos, vel, yaw = veh.last
    assert kind == "position" and pos == (1.0, 2.0, -3.0) and all(math.isnan(x) for x in vel)
    assert yaw == 0.0


def test_posctl_stick_is_velocity_in_the_heading_frame_throttle_is_climb_rate(cmd, veh):
    veh.euler_ned_rad = np.array([0.0, 0.0, math.pi / 2])      # facing east
    t = airborne_in(cmd, veh, 3)
    # full forward, full throttle: 10 m/s east (MPC_VEL_MANUAL), 3 m/s up (MPC_Z_VEL_MAX_UP)
    pilot_stream(cmd, t, t + 0.2, x=1000, z=1000)
    kind, pos, vel, _ = veh.last
    assert kind == "position" and all(math.isnan(x) for x in pos)
    assert vel == pytest.approx((0.0, 10.0, -3.0), abs=1e-9)
    # half right, zero throttle: 5 m/s * (0.5-0.1)/0.9 south (right of east), 1.5 m/s down
    cmd.params.set("MPC_VEL_MANUAL", 5.0)
    pilot_stream(cmd, t + 0.25, t + 0.4, y=500, z=0)
    vel = veh.last[2]
    assert vel[0] == pytest.approx(-5.0 * 0.4 / 0.9) and vel[1] == pytest.approx(0.0, abs=1e-9)
    assert vel[2] == pytest.approx(1.5)
    # back to centre: holds where it is then
    veh.pos_ned_m = np.array([-4.0, 2.0, -2.0])
    pilot_stream(cmd, t + 0.45, t + 0.6)
    assert veh.last[1] == (-4.0, 2.0, -2.0)


def test_posctl_yaw_stick_turns_at_mpc_man_y_max(cmd, veh):
    t = airborne_in(cmd, veh, 3)
    pilot_stream(cmd, t, t + 1.0, r=1000)
    assert veh.last[3] == pytest.approx(math.radians(150.0) * 1.0, rel=0.03)


def test_stabilized_stick_is_tilt_and_throttle_is_thrust(cmd, veh):
    t = airborne_in(cmd, veh, 7)
    pilot_stream(cmd, t, t + 0.1, y=1000, z=500)
    kind, q, thrust, _ = veh.last
    from uam_offboard.rotations import quat_to_euler_zyx
    roll, pitch, _ = quat_to_euler_zyx(np.array(q))
    assert kind == "attitude" and roll == pytest.approx(math.radians(35.0))
    assert thrust == pytest.approx(0.42)                       # centre throttle = hover
    pilot_stream(cmd, t + 0.15, t + 0.2, x=1000, z=0)
    roll, pitch, _ = quat_to_euler_zyx(np.array(veh.last[1]))
    assert pitch == pytest.approx(-math.radians(35.0)) and veh.last[2] == pytest.approx(0.08)


def test_altctl_centre_throttle_holds_altitude(cmd, veh):
    t = airborne_in(cmd, veh, 2)
    veh.vel_ned_m_s = np.array([0.0, 0.0, 0.0])
    pilot_stream(cmd, t, t + 0.2)
    thrust_hold = veh.last[2]
    veh.pos_ned_m = np.array([1.0, 2.0, -2.5])                 # sank 0.5 m: push up
    pilot_stream(cmd, t + 0.25, t + 0.3)
    assert veh.last[0] == "attitude" and veh.last[2] > thrust_hold


def test_manual_mode_on_the_ground_idles_until_throttle_above_centre(cmd, veh):
    cmd.handle_message(sticks(z=0), 0.0)
    assert set_mode(cmd, 3, 0, 0.0) == [ACC]
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.0)
    pilot_stream(cmd, 0.0, 0.2, z=0)
    assert veh.last == ("idle",)
    pilot_stream(cmd, 0.25, 0.4, z=900)
    assert veh.last[0] == "position" and veh.last[2][2] < 0.0   # climbing


@pytest.mark.parametrize("rcl, mode", [(2, "RTL"), (3, "LAND"), (1, "HOLD")])
def test_stick_loss_in_posctl_runs_nav_rcl_act(cmd, veh, rcl, mode):
    cmd.params.set("NAV_RCL_ACT", rcl)
    t = airborne_in(cmd, veh, 3)
    t = pilot_stream(cmd, t, t + 1.0)
    cmd.update(t + 0.45)
    assert cmd.mode.name == "POSCTL"
    outs = cmd.update(t + 0.55)                                 # COM_RC_LOSS_T = 0.5 s
    assert cmd.mode.name == mode
    assert any("Failsafe: manual control lost > 0.5s" in x for x in texts(outs))


def test_stick_loss_also_acts_in_offboard_unless_excepted(cmd, veh):
    t = _fly_offboard(cmd, veh)
    pilot_stream(cmd, t, t + 0.5)                # a pilot appears while armed
    cmd.handle_message(att_sp(0.5), t + 0.6)
    cmd.update(t + 0.6)
    assert cmd.mode.name == "OFFBOARD"           # (override bit 1 off: sticks don't take over)
    cmd.handle_message(att_sp(0.51), t + 1.05)
    cmd.update(t + 1.05)
    assert cmd.mode.name == "RTL"                # NAV_RCL_ACT 2, COM_RCL_EXCEPT 0


def test_stick_loss_excepted_in_offboard_by_com_rcl_except_bit_2(cmd, veh):
    cmd.params.set("COM_RCL_EXCEPT", 4)
    t = _fly_offboard(cmd, veh)
    pilot_stream(cmd, t, t + 0.5)
    for i in range(10):
        cmd.handle_message(att_sp(0.5 + 0.01 * i), t + 0.6 + 0.1 * i)
        cmd.update(t + 0.6 + 0.1 * i)
    assert cmd.mode.name == "OFFBOARD"


def test_no_sticks_ever_means_no_stick_loss(cmd, veh):
    t = _fly_offboard(cmd, veh)
    stream(cmd, t, t + 3.0, changing=True)
    assert cmd.mode.name == "OFFBOARD"


def test_offboard_loss_with_a_pilot_falls_back_to_position(cmd, veh):
    t = _fly_offboard(cmd, veh)
    outs = []
    for i in range(30):                          # sticks keep coming, setpoints stop
        outs += cmd.handle_message(sticks(), t + 0.05 * i)
        outs += cmd.update(t + 0.05 * i)
    assert cmd.mode.name == "POSCTL"
    assert any("Failsafe: offboard setpoints lost > 1s, Position" in x for x in texts(outs))


def test_moving_the_sticks_in_hold_takes_over_in_posctl(cmd, veh):
    t = _fly_offboard(cmd, veh)
    set_mode(cmd, 4, 3, t)
    pilot_stream(cmd, t, t + 0.2)
    assert cmd.mode.name == "HOLD"
    outs = cmd.handle_message(sticks(x=400), t + 0.25)
    assert cmd.mode.name == "POSCTL" and "Pilot took over using sticks" in texts(outs)


def test_kill_in_the_air_cuts_the_motors(cmd, veh):
    t = _fly_offboard(cmd, veh)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0),
                                   t)) == [DEN]
    outs = cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                              (0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0), t)
    assert acks(outs) == [ACC] and not cmd.armed and veh.last == ("idle",)
    assert "Disarmed (kill)" in texts(outs)


def test_flight_termination_cuts_the_motors_and_blocks_arming(cmd, veh):
    t = _fly_offboard(cmd, veh)
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, (1, 0, 0, 0, 0, 0, 0), t)
    assert acks(outs) == [ACC] and not cmd.armed and veh.last == ("idle",)
    assert cmd.heartbeat().system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
    veh.landed = True
    assert acks(cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0),
                                   t + 5)) == [DEN]


# ------------------------------------------------------------------ navigation commands
def test_reposition_as_mavsdk_goto_location_sends_it_flies_there_in_hold(cmd, veh):
    t = _fly_offboard(cmd, veh)
    lat, lon, _ = cmd.home.to_global((20.0, -10.0, 0.0))
    # MAVSDK goto_location: COMMAND_INT, frame GLOBAL_INT, param2 = CHANGE_MODE, yaw [rad]
    msg = mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_INT,
                                              mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0,
                                              0.5, lat, lon, 488.0 + 6.0)
    outs = cmd.handle_message(msg, t + 0.1)
    assert acks(outs) == [ACC] and cmd.mode.name == "HOLD"
    kind, pos, vel, yaw = veh.last
    assert kind == "position" and pos == pytest.approx((20.0, -10.0, -6.0), abs=0.02)
    assert yaw == pytest.approx(0.5)


def test_reposition_relative_altitude_speed_and_nan_keeps_the_horizontal(cmd, veh):
    t = _fly_offboard(cmd, veh)
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_REPOSITION,
                              (2.0, 1, 0, math.nan, math.nan, math.nan, 4.0), t,
                              frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert acks(outs) == [ACC]
    assert cmd._hold_target[0] == pytest.approx((1.0, 2.0, -4.0))   # here, 4 m above home
    assert cmd._hold_speed == 2.0


def test_reposition_refused_when_disarmed_or_below_home(cmd, veh):
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_REPOSITION,
                                   (-1, 1, 0, math.nan, 47.4, 8.5, 490.0), 0.0)) == [DEN]
    t = _fly_offboard(cmd, veh)
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_REPOSITION,
                                   (-1, 1, 0, math.nan, math.nan, math.nan, 480.0), t)) == [DEN]


def test_change_speed_caps_the_hold_target_speed(cmd, veh):
    t = _fly_offboard(cmd, veh)
    cmd.handle_command(mavlink.MAV_CMD_DO_REPOSITION,
                       (-1, 1, 0, math.nan, math.nan, math.nan, 495.0), t)
    assert cmd._hold_speed == 5.0                                    # MPC_XY_CRUISE
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_CHANGE_SPEED, (1, 1.5, -1, 0, 0, 0, 0),
                                   t + 0.1)) == [ACC]
    assert cmd._hold_speed == 1.5
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_CHANGE_SPEED, (2, 1.5, -1, 0, 0, 0, 0),
                                   t + 0.2)) == [UNS]


def test_orbit_circles_the_centre_clockwise_facing_it(cmd, veh):
    t = _fly_offboard(cmd, veh)
    lat, lon, _ = cmd.home.to_global((1.0, 2.0, 0.0))
    outs = cmd.handle_command(mavlink.MAV_CMD_DO_ORBIT, (3.0, 1.5, 0, 0, lat * 1e-7,
                                                         lon * 1e-7, 488.0 + 3.0), t)
    assert acks(outs) == [ACC] and cmd.mode.name == "ORBIT"
    assert cmd.heartbeat().custom_mode == px4_custom_mode(3, 1)
    pts = []
    for i in range(1, 41):
        cmd.update(t + 0.05 * i)
        kind, pos, vel, yaw = veh.last
        pts.append(pos)
        assert kind == "position"
        assert math.hypot(pos[0] - 1.0, pos[1] - 2.0) == pytest.approx(3.0, abs=0.02)
        assert math.hypot(vel[0], vel[1]) == pytest.approx(1.5)
        # facing the centre
        assert yaw == pytest.approx(math.atan2(2.0 - pos[1], 1.0 - pos[0]), abs=5e-3)
    # 2 s at 1.5 m/s on r = 3: 1 rad clockwise (bearing grows: north -> east)
    th0 = math.atan2(pts[0][1] - 2.0, pts[0][0] - 1.0)
    th1 = math.atan2(pts[-1][1] - 2.0, pts[-1][0] - 1.0)
    assert math.remainder(th1 - th0, 2 * math.pi) == pytest.approx(1.5 / 3.0 * 1.95, rel=0.05)


def test_orbit_refused_on_the_ground(cmd):
    assert acks(cmd.handle_command(mavlink.MAV_CMD_DO_ORBIT, (3.0,) + (math.nan,) * 6, 0.0)) \
        == [DEN]


def test_rtl_climbs_to_the_cone_altitude_returns_and_lands_at_home(cmd, veh):
    t = _fly_offboard(cmd, veh)                   # at (1, 2, -3), 2.24 m from home
    veh.pos_ned_m = np.array([6.0, 8.0, -2.0])    # 10 m from home, 2 m up
    assert acks(cmd.handle_command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0,) * 7, t)) == [ACC]
    # PX4 cone: d = RTL_MIN_DIST = 10 m, 45 deg -> 10 m above home (< RTL_RETURN_ALT 60)
    kind, pos, _, _ = veh.last
    assert kind == "position" and pos == pytest.approx((6.0, 8.0, -10.0))
    veh.pos_ned_m = np.array([6.0, 8.0, -9.8])
    cmd.update(t + 1)
    assert veh.last[1] == pytest.approx((0.0, 0.0, -10.0))      # return at that altitude
    veh.pos_ned_m = np.array([0.5, 0.5, -10.0])
    outs = cmd.update(t + 2)                                   # within NAV_ACC_RAD: land
    assert "RTL: landing at home" in texts(outs)
    kind, pos, vel, _ = veh.last
    assert pos[:2] == (0.0, 0.0) and vel[2] == 0.7
    assert cmd.landed_state == mavlink.MAV_LANDED_STATE_LANDING


def test_rtl_near_home_returns_low(cmd, veh):
    t = _fly_offboard(cmd, veh)
    veh.pos_ned_m = np.array([1.0, 0.0, -0.5])    # within NAV_ACC_RAD (2 m)
    cmd.handle_command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0,) * 7, t)
    assert veh.last[1] == pytest.approx((1.0, 0.0, -2.0))      # 2 d = 2 m above home


# ------------------------------------------------------------------ missions and geofence
def _upload(cmd, items, t=0.0, mission_type=0):
    """The GCS side of the upload; returns every message the vehicle sent."""
    sent = []
    outs = cmd.handle_message(mavlink.MAVLink_mission_count_message(1, 1, len(items),
                                                                    mission_type), t)
    sent += [o.msg for o in outs]
    while True:
        reqs = [m for m in sent if m.get_type() == "MISSION_REQUEST_INT"]
        acks_ = [m for m in sent if m.get_type() == "MISSION_ACK"]
        if acks_:
            return sent
        seq = reqs[-1].seq
        sent = sent + [o.msg for o in cmd.handle_message(items[seq], t)]


def wp(seq, n_e_alt, cmd_id=mavlink.MAV_CMD_NAV_WAYPOINT, home=None, p1=0.0, p2=0.0,
       mission_type=0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat, lon, _ = home.to_global((n_e_alt[0], n_e_alt[1], 0.0))
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd_id, 0, 1, p1, p2, 0,
                                                    math.nan, lat, lon, n_e_alt[2],
                                                    mission_type)


def test_mission_upload_download_clear_like_px4(cmd):
    items = [wp(i, (i * 5.0, 0.0, 3.0), home=cmd.home) for i in range(3)]
    sent = _upload(cmd, items)
    assert [m.seq for m in sent if m.get_type() == "MISSION_REQUEST_INT"] == [0, 1, 2]
    ack = [m for m in sent if m.get_type() == "MISSION_ACK"]
    assert len(ack) == 1 and ack[0].type == 0
    outs = cmd.handle_message(mavlink.MAVLink_mission_request_list_message(1, 1, 0), 1.0)
    assert outs[0].msg.get_type() == "MISSION_COUNT" and outs[0].msg.count == 3
    got = cmd.handle_message(mavlink.MAVLink_mission_request_int_message(1, 1, 1, 0), 1.0)
    assert got[0].msg.x == items[1].x and got[0].msg.z == 3.0
    assert cmd.mission_current_message().total == 3
    outs = cmd.handle_message(mavlink.MAVLink_mission_clear_all_message(1, 1, 0), 2.0)
    assert outs[0].msg.get_type() == "MISSION_ACK" and outs[0].msg.type == 0
    assert not cmd.mission_available()


def test_mission_upload_rerequests_a_missing_item_then_gives_up(cmd):
    items = [wp(i, (i * 5.0, 0.0, 3.0), home=cmd.home) for i in range(2)]
    cmd.handle_message(mavlink.MAVLink_mission_count_message(1, 1, 2, 0), 0.0)
    cmd.handle_message(items[0], 0.1)
    outs = cmd.update(0.7)                                  # item 1 did not come
    assert [o.msg.seq for o in outs if o.msg.get_type() == "MISSION_REQUEST_INT"] == [1]
    for k in range(1, 8):
        outs = cmd.update(0.7 + 0.6 * k)
    assert not cmd.mission_available()                      # the old (empty) list stays


def test_mission_item_in_a_local_frame_is_refused(cmd):
    items = [wp(0, (1.0, 0.0, 3.0), home=cmd.home, frame=mavlink.MAV_FRAME_LOCAL_NED)]
    sent = _upload(cmd, items)
    assert sent[-2].type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME or \
        any(m.get_type() == "MISSION_ACK" and m.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
            for m in sent)


def test_mission_flies_waypoints_in_order_with_reached_and_rtl_after(cmd, veh):
    items = [wp(0, (10.0, 0.0, 3.0), home=cmd.home), wp(1, (10.0, 10.0, 3.0), home=cmd.home),
             mavlink.MAVLink_mission_item_int_message(1, 1, 2, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0,
                                                      0, 0)]
    _upload(cmd, items)
    assert set_mode(cmd, 4, 4, 0.0) == [ACC]
    cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.0)
    cmd.update(0.05)
    # on the ground: a vertical takeoff first, to the item's 3 m
    assert veh.last[1] == pytest.approx((0.0, 0.0, -3.0), abs=1e-6)
    veh.landed = False
    veh.pos_ned_m = np.array([0.0, 0.0, -3.0])
    cmd.update(0.1)
    assert veh.last[1] == pytest.approx((10.0, 0.0, -3.0), abs=0.02)
    reached = []
    veh.pos_ned_m = np.array([8.5, 0.0, -3.0])                    # within NAV_ACC_RAD
    reached += [o.msg.seq for o in cmd.update(1.0)
                if o.msg.get_type() == "MISSION_ITEM_REACHED"]
    assert veh.last[1] == pytest.approx((10.0, 10.0, -3.0), abs=0.02)
    assert cmd.mission_current_message().seq == 1
    veh.pos_ned_m = np.array([10.0, 9.0, -3.2])
    reached += [o.msg.seq for o in cmd.update(2.0)
                if o.msg.get_type() == "MISSION_ITEM_REACHED"]
    # the RTL item switches to RTL without a MISSION_ITEM_REACHED (as PX4; MAVSDK relies on it)
    assert reached == [0, 1] and cmd.mode.name == "RTL"


def test_mission_mode_denied_without_a_mission(cmd):
    assert set_mode(cmd, 4, 4, 0.0) == [DEN]


def test_geofence_polygon_upload_and_breach_runs_gf_action(cmd, veh):
    corners = [(-5.0, -5.0), (-5.0, 5.0), (5.0, 5.0), (5.0, -5.0)]
    items = [wp(i, (n, e, 0.0), cmd_id=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                home=cmd.home, p1=4, mission_type=1, frame=mavlink.MAV_FRAME_GLOBAL_INT)
             for i, (n, e) in enumerate(corners)]
    sent = _upload(cmd, items, mission_type=1)
    assert [m.type for m in sent if m.get_type() == "MISSION_ACK"] == [0]
    assert not cmd.fence.empty
    t = _fly_offboard(cmd, veh)                    # at (1, 2): inside
    stream(cmd, t, t + 0.2, changing=True)
    assert cmd.mode.name == "OFFBOARD"
    veh.pos_ned_m = np.array([6.0, 2.0, -3.0])     # out through the north side
    outs = cmd.update(t + 0.3)
    assert cmd.mode.name == "HOLD"                 # GF_ACTION 2 (PX4 default): Hold
    assert any("Failsafe: geofence violated, Hold" in x for x in texts(outs))


def test_geofence_circle_return_and_arming_outside_refused(cmd, veh):
    cmd.params.set("GF_ACTION", 3)
    items = [wp(0, (20.0, 0.0, 0.0), cmd_id=mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                home=cmd.home, p1=5.0, mission_type=1, frame=mavlink.MAV_FRAME_GLOBAL_INT)]
    _upload(cmd, items, mission_type=1)
    outs = cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.0)
    assert acks(outs) == [DEN] and "Arming denied: vehicle outside geofence" in texts(outs)


def test_broken_fence_polygon_is_refused(cmd):
    items = [wp(i, (i, 0.0, 0.0), cmd_id=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                home=cmd.home, p1=2, mission_type=1) for i in range(2)]
    sent = _upload(cmd, items, mission_type=1)
    assert any(m.get_type() == "MISSION_ACK" and m.type == mavlink.MAV_MISSION_INVALID
               for m in sent) and cmd.fence.empty


# ------------------------------------------------------------------ battery
def _set(cmd, name, value, integer=False):
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if integer else float(value)
    typ = mavlink.MAV_PARAM_TYPE_INT32 if integer else mavlink.MAV_PARAM_TYPE_REAL32
    return cmd.handle_message(mavlink.MAVLink_param_set_message(1, 1, name.encode(), wire, typ),
                              0.0)


def test_battery_drains_with_thrust_only_while_armed(cmd, veh):
    veh.thrust_norm = 0.42                                  # hover (fixture)
    cmd.update(0.0)
    cmd.update(100.0)
    assert cmd.battery.remaining == 1.0                     # disarmed: no drain
    t = _fly_offboard(cmd, veh, t_end=100.0)
    for k in range(1, 121):
        cmd.handle_message(att_sp(0.5 + 1e-4 * k), t + k)
        cmd.update(t + k)
    # 120 s at hover of UAM_BAT_FLIGHT_S = 1200 s: 10 % used
    assert cmd.battery.remaining == pytest.approx(0.9, abs=0.002)
    msg = cmd.battery.status_message(cmd.params)
    assert msg.battery_remaining == 90 and msg.current_consumed == pytest.approx(500, abs=5)
    v = msg.voltages[0] / 1000.0
    assert 4 * 3.6 < v < 4 * 4.05


@pytest.mark.parametrize("act, first, second", [(0, "OFFBOARD", "OFFBOARD"),
                                                (3, "RTL", "LAND"), (2, "LAND", "LAND")])
def test_low_battery_failsafe_follows_com_low_bat_act(cmd, veh, act, first, second):
    cmd.params.set("COM_LOW_BAT_ACT", act)
    veh.thrust_norm = 0.42
    t = _fly_offboard(cmd, veh)
    _set(cmd, "UAM_BAT_START", 0.10)
    outs = cmd.update(t + 0.01)
    assert any("Battery low: 10% remaining" in x for x in texts(outs))
    assert cmd.mode.name == "OFFBOARD"
    _set(cmd, "UAM_BAT_START", 0.065)
    cmd.battery.warning = 1
    cmd.handle_message(att_sp(0.51), t + 0.02)
    outs = cmd.update(t + 0.02)
    assert cmd.mode.name == first
    assert any("Battery critical" in x for x in texts(outs))
    cmd.battery.remaining = 0.04
    cmd.handle_message(att_sp(0.52), t + 0.03)
    cmd.update(t + 0.03)
    assert cmd.mode.name == second


def test_arming_refused_with_a_critical_battery(cmd):
    _set(cmd, "UAM_BAT_START", 0.05)
    cmd.update(0.0)
    outs = cmd.handle_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 0.1)
    assert acks(outs) == [DEN] and "Arming denied: battery level too low" in texts(outs)
