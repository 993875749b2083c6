"""Offboard setpoint messages, read the way PX4's ``mavlink_receiver.cpp`` reads them.

Each parser turns one MAVLink setpoint message into a :class:`Setpoint` (what the vehicle
is to follow, NED/FRD, SI) or a :class:`Refused` (why PX4 would drop it). Only a
:class:`Setpoint` is a *proof of life* for the offboard rules (PX4 publishes
``offboard_control_mode`` only for those; the commander's entry and loss rules look at its
timestamp, ``offboardCheck.cpp``). Sources, PX4 ``src/modules/mavlink/mavlink_receiver.cpp``:

- ``handle_message_set_attitude_target``: attitude (q, not ignored) wins over body rates;
  body rates need roll *and* pitch rate (yaw rate may be ignored); in attitude mode only the
  yaw rate is used (``yaw_sp_move_rate``). Thrust is ``thrust`` (collective, 0..1) or, with
  ``ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET``, ``thrust_body`` (FRD; up is negative z).
  Since PX4 v1.16.2 (PX4-Autopilot PR #27627, issue #27622) a message that ignores the
  throttle and sets no ``thrust_body`` is *not* an offboard signal and is dropped.
- ``handle_message_set_position_target_local_ned``: frames MAV_FRAME_LOCAL_NED (per-axis
  position, velocity, acceleration; an ignored or NaN axis is "not set") and
  MAV_FRAME_BODY_NED (velocity and acceleration rotated from the body by the attitude,
  each vector all-or-nothing, position not used); every other frame is refused
  ("coordinate frame unsupported"). FORCE_SET with an acceleration is refused ("force not
  supported"); a message that sets none of position, velocity, acceleration is refused
  ("invalid"). Yaw and yaw rate are independent.
- ``handle_message_set_position_target_global_int``: MAV_FRAME_GLOBAL_INT (AMSL),
  GLOBAL_RELATIVE_ALT_INT (above home); position all-or-nothing, projected on the local
  frame about the reference (the sim's Home); TERRAIN_ALT needs terrain data: refused.

Ours (PX4 would pass them through): infinite values refuse the message; a zero or NaN
quaternion or a NaN thrust refuses it too (PX4's controllers would then hold NaN).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.rotations import quat_to_R  # noqa: E402
from uam_offboard.sim.blasnorm import EXACT as _EXACT  # noqa: E402
from uam_offboard.sim.blasnorm import unit_quaternion  # noqa: E402

__all__ = ["Setpoint", "Refused", "parse_attitude_target", "attitude_target",
           "parse_position_target_local",
           "parse_position_target_global", "THRUST_BODY_SET"]

THRUST_BODY_SET = 32            # ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (bit 6)
_ATT_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THR_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ROLL_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
_PITCH_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
_YAW_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
_FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAWRATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


class Setpoint(NamedTuple):
    """One offboard setpoint (NED/FRD, SI). ``kind``: "attitude", "rates" or "trajectory".

    trajectory: ``pos``/``vel``/``acc`` are 3-tuples with NaN for axes not set (or None when
    no axis is set); ``yaw``/``yaw_rate`` None when not set. attitude: ``q`` (NED <- FRD,
    w x y z, unit), ``thrust`` 0..1, ``yaw_rate`` feed-forward or None. rates: ``rates``
    (roll, pitch, yaw; yaw 0 when ignored), ``thrust``.

    An immutable record built for every accepted message (a named tuple: a tenth of a
    frozen dataclass's construction cost, the same fields, equality and hash).
    """

    kind: str
    pos: tuple | None = None
    vel: tuple | None = None
    acc: tuple | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    q: tuple | None = None
    rates: tuple | None = None
    thrust: float | None = None
    key: tuple = ()


@dataclass(frozen=True)
class Refused:
    """A setpoint message PX4 would drop (``why`` is the STATUSTEXT; empty = silently)."""

    why: str


def _finite_or_none(x: float):
    x = float(x)
    return x if math.isfinite(x) else None


def parse_attitude_target(msg) -> Setpoint | Refused:
    return attitude_target(msg.type_mask, msg.q, msg.body_roll_rate, msg.body_pitch_rate,
                           msg.body_yaw_rate, msg.thrust, getattr(msg, "thrust_body", None))


def _attitude_rule(m: int) -> tuple[bool, bool, int, bool]:
    """What a SET_ATTITUDE_TARGET type_mask asks for: (use the attitude, use the roll and
    pitch rates, where the thrust is (_THRUST_FIELD / _THRUST_BODY / _THRUST_NONE), the yaw
    rate ignored)."""
    thr = _THRUST_BODY if m & THRUST_BODY_SET else _THRUST_NONE if m & _THR_IGNORE \
        else _THRUST_FIELD
    return (not m & _ATT_IGNORE, not (m & _ROLL_RATE_IGNORE) and not (m & _PITCH_RATE_IGNORE),
            thr, bool(m & _YAW_RATE_IGNORE))


_THRUST_FIELD, _THRUST_BODY, _THRUST_NONE = 0, 1, 2
#: the rule of each 8-bit type_mask, decoded once (a message's mask is a uint8)
_ATTITUDE_RULES = tuple(_attitude_rule(m) for m in range(256))
_DROPPED = Refused("")
_BAD_THRUST = Refused("SET_ATTITUDE_TARGET: thrust not finite")
_BAD_QUAT = Refused("SET_ATTITUDE_TARGET: invalid quaternion")
_BAD_RATES = Refused("SET_ATTITUDE_TARGET: rates not finite")
_INF = math.inf
_new = tuple.__new__


def _unit_list(q: list):
    """(|q|, q/|q| as four floats) of a list of four numbers by the compiled norm (numpy's
    on this machine: ``blasnorm.EXACT``), or None for anything it cannot take."""
    try:
        return unit_quaternion(q[0], q[1], q[2], q[3])
    except (TypeError, ValueError, OverflowError):
        return None


def attitude_target(type_mask: int, q, body_roll_rate: float, body_pitch_rate: float,
                    body_yaw_rate: float, thrust: float, thrust_body=None) -> Setpoint | Refused:
    """:func:`parse_attitude_target` of a SET_ATTITUDE_TARGET given as its fields (the
    offline loop hands the commander the numbers MAVSDK would put in the message).

    The numbers are PX4's and ours as the module docstring says; the quaternion's norm is
    numpy's (``sqrt(q.dot(q))``, what ``np.linalg.norm`` computes: the BLAS dot of this
    machine) and its four quotients IEEE divisions, the same bits as ``q / n``."""
    m = int(type_mask)
    use_att, use_rates, thr, yaw_ign = (_ATTITUDE_RULES[m] if 0 <= m < 256
                                        else _attitude_rule(m))
    thrust_field = thrust
    if thr == _THRUST_FIELD:
        thrust = float(thrust)
    elif thr == _THRUST_BODY:
        tb = thrust_body or (0.0, 0.0, 0.0)
        thrust = -float(tb[2])          # multicopter: thrust along -z (FRD)
    else:
        return _DROPPED                 # PX4 v1.16.2+: no thrust, no offboard signal
    if not -_INF < thrust < _INF:
        return _BAD_THRUST
    # min(max(thrust, 0.0), 1.0), argument order and signed zeros included
    thrust = 0.0 if 0.0 > thrust else thrust
    thrust = 1.0 if 1.0 < thrust else thrust
    key = ("att", m, tuple(q), body_roll_rate, body_pitch_rate, body_yaw_rate, thrust_field)
    if use_att:
        qn = _unit_list(q) if _EXACT and type(q) is list and len(q) == 4 else None
        if qn is None:
            qa = np.asarray(q, dtype=float)
            qf = qa if qa.ndim == 1 else qa.ravel()
            n = math.sqrt(float(qf.dot(qf)))   # np.linalg.norm(q), without its checks
            if not 0.5 < n < _INF:
                return _BAD_QUAT
            if qa.shape == (4,):
                w, x, y, z = qa.tolist()
                qn = (w / n, x / n, y / n, z / n)
            else:
                qn = tuple(qa / n)
        elif not 0.5 < qn[0] < _INF:
            return _BAD_QUAT
        else:
            qn = qn[1:]
        yaw_rate = None if yaw_ign else _finite_or_none(body_yaw_rate)
        return _new(Setpoint, ("attitude", None, None, None, None, yaw_rate, qn, None, thrust,
                               key))
    if use_rates:
        r = [float(body_roll_rate), float(body_pitch_rate),
             0.0 if yaw_ign else float(body_yaw_rate)]
        if not all(math.isfinite(x) for x in r):
            return _BAD_RATES
        return Setpoint("rates", rates=tuple(r), thrust=thrust, key=key)
    return _DROPPED                     # neither attitude nor roll+pitch rates: dropped


def _axes(values, mask: int, bits: tuple[int, int, int]):
    out = [math.nan if mask & b else float(v) for v, b in zip(values, bits, strict=True)]
    if any(math.isinf(x) for x in out):
        raise ValueError("infinite value")
    return out


def _any(v) -> bool:
    return v is not None and any(math.isfinite(x) for x in v)


def _finish(pos, vel, acc, m: int, msg, what: str, key: tuple) -> Setpoint | Refused:
    has_acc = _any(acc)
    if has_acc and m & _FORCE_SET:
        return Refused(f"{what} force not supported")
    if not (_any(pos) or _any(vel) or has_acc):
        return Refused(f"{what} invalid")
    yaw = None if m & _YAW_IGNORE else _finite_or_none(msg.yaw)
    yaw_rate = None if m & _YAWRATE_IGNORE else _finite_or_none(msg.yaw_rate)
    if yaw is not None and math.isinf(float(msg.yaw)) or (
            yaw_rate is not None and math.isinf(float(msg.yaw_rate))):
        return Refused(f"{what}: yaw not finite")
    return Setpoint("trajectory", pos=tuple(pos) if _any(pos) else None,
                    vel=tuple(vel) if _any(vel) else None,
                    acc=tuple(acc) if has_acc else None, yaw=yaw, yaw_rate=yaw_rate, key=key)


_P_BITS = (1, 2, 4)
_V_BITS = (8, 16, 32)
_A_BITS = (64, 128, 256)


def parse_position_target_local(msg, q_ned_frd) -> Setpoint | Refused:
    """``q_ned_frd``: the vehicle's attitude (BODY_NED rotates by it, as PX4 does)."""
    m = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    what = "SET_POSITION_TARGET_LOCAL_NED"
    key = ("pos", frame, m, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy,
           msg.afz, msg.yaw, msg.yaw_rate)
    try:
        if frame == mavlink.MAV_FRAME_LOCAL_NED:
            pos = _axes((msg.x, msg.y, msg.z), m, _P_BITS)
            vel = _axes((msg.vx, msg.vy, msg.vz), m, _V_BITS)
            acc = _axes((msg.afx, msg.afy, msg.afz), m, _A_BITS)
        elif frame == mavlink.MAV_FRAME_BODY_NED:
            R = quat_to_R(np.asarray(q_ned_frd, dtype=float))
            pos = None
            vel = acc = None
            if not m & (8 | 16 | 32):
                vel = list(R @ np.array(_axes((msg.vx, msg.vy, msg.vz), 0, _V_BITS)))
            if not m & (64 | 128 | 256):
                acc = list(R @ np.array(_axes((msg.afx, msg.afy, msg.afz), 0, _A_BITS)))
        else:
            return Refused(f"{what} frame {frame} unsupported")
    except ValueError:
        return Refused(f"{what}: value not finite")
    return _finish(pos, vel, acc, m, msg, what, key)


def parse_position_target_global(msg, home) -> Setpoint | Refused:
    """``home``: :class:`uam_offboard.sim.endpoint.Home` (the local frame's reference)."""
    m = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    what = "SET_POSITION_TARGET_GLOBAL_INT"
    key = ("glob", frame, m, msg.lat_int, msg.lon_int, msg.alt, msg.vx, msg.vy, msg.vz,
           msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
    pos = None
    try:
        if not m & (1 | 2 | 4):
            if frame in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
                alt_amsl = float(msg.alt)
            elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                alt_amsl = home.alt_m + float(msg.alt)
            else:
                return Refused(f"{what} frame {frame} unsupported")
            if not math.isfinite(alt_amsl):
                return Refused(f"{what}: altitude not finite")
            pos = list(home.to_local(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt_amsl))
        vel = _axes((msg.vx, msg.vy, msg.vz), m, _V_BITS)
        acc = _axes((msg.afx, msg.afy, msg.afz), m, _A_BITS)
    except ValueError:
        return Refused(f"{what}: value not finite")
    return _finish(pos, vel, acc, m, msg, what, key)
