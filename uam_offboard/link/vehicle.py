"""One vehicle over MAVSDK 4 (the native binding): connect, health, parameters, telemetry
cache, commands, offboard attitude setpoints and arm-joint actuator commands.

Why the synchronous plugin objects rather than ``mavsdk.asyncio``: the asyncio wrappers run
every call, ``set_attitude`` included, through ``run_in_executor`` (a thread hop per
setpoint) and deliver telemetry through ``call_soon_threadsafe`` (a loop wake-up per
message). Here

- telemetry subscriptions write straight into :class:`~uam_offboard.link.telemetry.TelemetryCache`
  from MAVSDK's threads (no loop wake-up);
- the setpoint send is one direct, non-blocking call on the event loop (it only queues a
  datagram: a few microseconds);
- calls that wait for an acknowledgement (arm, takeoff, mode changes, parameters) run on a
  small pool of this link's own threads and are awaited with a timeout, so the event loop
  never blocks on them;
- the watchdog thread can command the vehicle through :meth:`VehicleLink.stop_offboard_blocking`
  without the event loop (MAVSDK's synchronous API, the *same* Offboard plugin object: a
  second one would stream a second setpoint).

MAVSDK failures become :class:`~uam_offboard.errors.LinkError` with a message that says what
was attempted, what MAVSDK answered and what to check.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from uam_offboard.errors import LinkError
from uam_offboard.link.log import route_mavsdk_log
from uam_offboard.link.odometry import (
    PROBE_SAMPLES,
    PROBE_TIMEOUT_S,
    OdometryPoller,
    OdometryVerdict,
    odometry_verdict,
    subscribe_odometry_struct,
)
from uam_offboard.link.streams import TWO_MESSAGES, odometry_request, stream_requests
from uam_offboard.link.telemetry import TelemetryCache

__all__ = ["VehicleLink", "DEFAULT_URL", "ARM_RAD_PER_UNIT", "arm_rad_to_actuator"]

log = logging.getLogger(__name__)

DEFAULT_URL = "udpin://0.0.0.0:14540"
#: how the ODOMETRY samples reach the cache once the app flies on them (docs/flying.md
#: "Round 4: ODOMETRY", "Round 5"): "poll" MAVSDK's latest sample read at each snapshot,
#: no subscription (the default: no per-message hop onto MAVSDK's callback thread), "struct"
#: MAVSDK's C struct read in a ctypes callback, "telemetry" MAVSDK-Python's
#: ``subscribe_odometry`` objects, "direct" ``mavlink_direct``'s JSON, "off" never (fly on
#: LOCAL_POSITION_NED + ATTITUDE_QUATERNION)
ODOMETRY_PATHS = ("poll", "struct", "telemetry", "direct", "off")
# MAV_CMD_DO_SET_ACTUATOR value 1.0 <-> +90 deg at the joint [rad]: the built-in sim's servo
# mapping (sim/commander.py ARM_JOINT_RAD_PER_UNIT; a unit test pins the two together).
ARM_RAD_PER_UNIT = math.pi / 2.0
ARM_ACTUATOR_INDEX = (1, 2)   # Action.set_actuator index of joint 1, 2 (actuator set 0)
COMMAND_TIMEOUT_S = 10.0      # MAVSDK retries a command for ~2-3 s; this is our outer bound
MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAV_RESULT = {1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
               5: "IN_PROGRESS", 6: "CANCELLED"}


def arm_rad_to_actuator(angle_rad: float) -> float:
    """Joint angle [rad] -> actuator value -1..1 (clipped)."""
    return min(max(angle_rad / ARM_RAD_PER_UNIT, -1.0), 1.0)


def _enum_name(x) -> str:
    return getattr(x, "name", str(x))


class VehicleLink:
    """The app's only door to the vehicle (see the module docstring).

    >>> link = VehicleLink("udpin://0.0.0.0:14540")      # doctest: +SKIP
    >>> await link.connect(timeout_s=10)                  # doctest: +SKIP
    """

    def __init__(self, url: str = DEFAULT_URL, *, clock: Callable[[], float] = time.monotonic,
                 odometry: str = "poll"):
        if odometry not in ODOMETRY_PATHS:
            raise ValueError(f"odometry: expected one of {', '.join(ODOMETRY_PATHS)}, got "
                             f"{odometry!r}")
        self.url = url
        self.odometry_via = odometry          # ODOMETRY_PATHS; set before set_rates
        self.clock = clock
        self.cache = TelemetryCache(clock)
        self._mavsdk = None
        self._system = None
        self._action = None
        self._offboard = None
        self._telemetry = None
        self._param = None
        self._direct = None
        self._attitude_cls = None
        self._attitude_direct = None     # send_attitude's C call (_direct_attitude)
        self._pool = ThreadPoolExecutor(max_workers=3, thread_name_prefix="mavsdk-call")
        self._send_lock = threading.Lock()    # orders setpoint sends vs. the watchdog's stop
        self._setpoints_blocked = False       # set by stop_offboard*: nothing more is sent
        self.hands_off_reason = ""            # set by hands_off(): no command is sent any more
        self.setpoints_sent = 0
        self.setpoint_errors = 0
        self.actuator_sent = 0        # written by the loop only
        self.actuator_answered = 0    # written by MAVSDK's callback thread only
        self.actuator_failed = 0
        self.actuator_last_error = ""
        self._mavsdk_error = Exception
        self.stream_results: dict[str, str] = {}   # set_rates: stream -> "accepted" / why not
        self.odometry_verdict: OdometryVerdict | None = None   # set_rates' probe
        self.odometry_path = ""       # how the samples arrive ("" : not flying on ODOMETRY)
        self._odometry_handle = None

    # ------------------------------------------------------------------ connect
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the connection and wait for an autopilot's heartbeat."""
        route_mavsdk_log()
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk

        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(cfg)
        result = await self._blocking(self._mavsdk.add_any_connection, self.url, timeout_s=5.0,
                                      what=f"opening {self.url}")
        if result != ConnectionResult.SUCCESS:
            hint = ""
            if result == ConnectionResult.CONNECTION_URL_INVALID:
                hint = (" (expected e.g. udpin://0.0.0.0:14540, udpout://HOST:PORT, "
                        "tcpout://HOST:PORT or serial:///dev/ttyACM0:921600)")
            elif result == ConnectionResult.BIND_ERROR:
                hint = " (is another program, e.g. a second uam-offboard, on that port?)"
            raise LinkError(f"cannot open connection {self.url!r}: {_enum_name(result)}{hint}")
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def on_result(system):
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(system))

        handle = self._mavsdk.first_autopilot_async(float(timeout_s), on_result)
        try:
            system = await asyncio.wait_for(fut, timeout_s + 2.0)
        except TimeoutError:
            system = None
        finally:
            self._mavsdk.cancel_first_autopilot(handle)
        if system is None:
            raise LinkError(f"no autopilot heard on {self.url} within {timeout_s:g} s "
                            "(is the vehicle or `uam-offboard sim` running, and sending to "
                            "this port?)")
        self._system = system
        self._make_plugins()
        log.info("connected to system %d on %s", system.get_system_id(), self.url)

    def _make_plugins(self) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Attitude, Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        s = self._system
        self._action = Action(s)
        self._offboard = Offboard(s)
        self._attitude_direct = self._direct_attitude(self._offboard)
        self._telemetry = Telemetry(s)
        self._param = Param(s)
        self._direct = MavlinkDirect(s)
        self._attitude_cls = Attitude
        from mavsdk import MavsdkError

        self._mavsdk_error = MavsdkError
        c, t = self.cache, self._telemetry
        self.cache.connected = bool(s.is_connected())
        s.subscribe_is_connected(lambda connected, _ud=None: c.on_connected(connected))
        t.subscribe_position_velocity_ned(c.on_position_velocity_ned)
        t.subscribe_attitude_quaternion(c.on_attitude_quaternion)
        t.subscribe_attitude_angular_velocity_body(c.on_angular_velocity_body)
        t.subscribe_armed(c.on_armed)
        t.subscribe_flight_mode(c.on_flight_mode)
        t.subscribe_landed_state(c.on_landed_state)
        t.subscribe_in_air(c.on_in_air)
        t.subscribe_health(c.on_health)
        t.subscribe_status_text(c.on_status_text)
        # the side channels only when expected, the arm from one message kind only
        # (mavlink_direct builds a JSON document per message: docs/flying.md "Telemetry")
        sc = c.side_channels
        arm_msg = sc.arm_message
        if arm_msg == "DEBUG_FLOAT_ARRAY":
            self._direct.subscribe_message(arm_msg, c.on_debug_float_array, None)
        elif arm_msg == "NAMED_VALUE_FLOAT":
            self._direct.subscribe_message(arm_msg, c.on_named_value_float, None)
        if sc.truth:
            self._direct.subscribe_message("DEBUG_VECT", c.on_debug_vect, None)

    @property
    def is_open(self) -> bool:
        """True once an autopilot was found (and until :meth:`close`)."""
        return self._system is not None and self._mavsdk is not None

    @property
    def system_id(self) -> int:
        return self._system.get_system_id() if self._system is not None else 0

    async def close(self) -> None:
        """Release MAVSDK (idempotent). Setpoints stop with it."""
        with self._send_lock:
            self._setpoints_blocked = True
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            await asyncio.get_running_loop().run_in_executor(self._pool, m.destroy)
        self._pool.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------------ helpers
    async def _blocking(self, fn, *args, timeout_s: float = COMMAND_TIMEOUT_S, what: str):
        loop = asyncio.get_running_loop()
        try:
            return await asyncio.wait_for(loop.run_in_executor(self._pool, fn, *args),
                                          timeout_s)
        except TimeoutError:
            raise LinkError(f"{what}: no answer within {timeout_s:g} s") from None

    async def _command(self, fn, *args, what: str, timeout_s: float = COMMAND_TIMEOUT_S):
        from mavsdk import MavsdkError

        if self.hands_off_reason:
            raise LinkError(f"{what}: not sent, the pilot is in charge "
                            f"({self.hands_off_reason})")

        try:
            return await self._blocking(fn, *args, timeout_s=timeout_s, what=what)
        except MavsdkError as exc:
            raise LinkError(f"{what}: the vehicle refused or did not answer "
                            f"({_enum_name(getattr(exc, 'result', exc))})") from None

    async def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str,
                       poll_s: float = 0.05) -> None:
        """Poll ``predicate`` on the loop's clock until true; LinkError naming ``what``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not predicate():
            if loop.time() >= deadline:
                raise LinkError(f"timed out after {timeout_s:g} s waiting for {what}")
            await asyncio.sleep(poll_s)

    # ------------------------------------------------------------------ preflight
    async def wait_healthy(self, timeout_s: float = 30.0) -> None:
        """Local position, home position and the armable flag all OK."""
        c = self.cache

        def ok():
            h = c.health
            return (h is not None and h.is_local_position_ok and h.is_home_position_ok
                    and h.is_armable and c.posvel_seq > 0 and c.attitude_seq > 0)

        try:
            await self.wait_for(ok, timeout_s, "vehicle health")
        except LinkError:
            h = c.health
            missing = ["health report"] if h is None else [
                name for name, flag in (("local position", h.is_local_position_ok),
                                        ("home position", h.is_home_position_ok),
                                        ("armable (pre-arm checks)", h.is_armable)) if not flag]
            if c.posvel_seq == 0:
                missing.append("LOCAL_POSITION_NED stream")
            if c.attitude_seq == 0:
                missing.append("ATTITUDE_QUATERNION stream")
            raise LinkError(f"vehicle not ready after {timeout_s:g} s: missing "
                            f"{', '.join(missing) or 'nothing (raced)'}") from None

    async def read_param(self, name: str, kind: str = "f", *, timeout_s: float = 5.0
                         ) -> tuple[float | int | None, str]:
        """One parameter as ``(value, "")``, or ``(None, why)`` when the vehicle does not
        have it or does not answer (PARAM_REQUEST_READ only: nothing changes on the vehicle).

        ``kind`` is the type PX4 gives it ("i" INT32, "f" FLOAT); a WRONG_TYPE answer is
        retried once with the other type (a vehicle that declares it otherwise)."""
        from mavsdk import MavsdkError

        if self._param is None:
            return None, "no link"
        order = ("i", "f") if kind == "i" else ("f", "i")
        why = ""
        for k in order:
            fn = self._param.get_param_int if k == "i" else self._param.get_param_float
            try:
                v = await self._blocking(fn, name, timeout_s=timeout_s,
                                         what=f"reading parameter {name}")
            except MavsdkError as exc:
                why = _enum_name(getattr(exc, "result", exc))
                if why == "WRONG_TYPE":
                    continue
                break
            except LinkError as exc:
                why = str(exc)
                break
            return (int(v) if k == "i" else float(v)), ""
        log.warning("parameter %s not read: %s", name, why)
        return None, why

    async def set_rates(self, rate_hz: float) -> list[str]:
        """Ask the vehicle for the streams the loop needs at the rates it needs them (on this
        link only). First ODOMETRY at the loop rate; when the vehicle accepts it and its
        messages pass :func:`~uam_offboard.link.odometry.odometry_verdict` (frames, estimator,
        reset counter, the cross-check against the other two), the cache switches to it and
        LOCAL_POSITION_NED + ATTITUDE_QUATERNION go down to ``FALLBACK_HZ``; otherwise one
        warning line, ODOMETRY back at the vehicle's default rate, and the two at the loop
        rate as before (:func:`stream_requests`). A refusal or no answer is never fatal (the
        loop copes with slower telemetry and the staleness rules still hold): logged and
        returned as one warning line per stream."""
        warnings = []
        on_odometry = False
        if self.odometry_via != "off":
            on_odometry, text = await self._try_odometry(rate_hz)
            if text:
                log.warning("%s", text)
                warnings.append(text)
        for req in stream_requests(rate_hz, self.cache.side_channels, odometry=on_odometry):
            ok, why = await self.request_message_rate(req.msg_id, req.rate_hz)
            self.stream_results[req.name] = why or "accepted"
            if not ok:
                text = (f"telemetry: {req.name} at {req.rate_hz:g} Hz not set ({why}); "
                        f"flying with the vehicle's own rate ({req.why})")
                log.warning("%s", text)
                warnings.append(text)
        return warnings

    async def _try_odometry(self, rate_hz: float) -> tuple[bool, str]:
        """ODOMETRY at ``rate_hz``, the probe, the switch: ``(True, "")`` when the cache now
        reads it, else ``(False, the warning line)``."""
        req = odometry_request(rate_hz)
        ok, why = await self.request_message_rate(req.msg_id, req.rate_hz)
        self.stream_results[req.name] = why or "accepted"
        if ok:
            samples = await self._probe_odometry()
            verdict = odometry_verdict(samples)
            self.odometry_verdict = verdict
            if verdict.usable and self._subscribe_odometry(verdict):
                log.info("telemetry: flying on ODOMETRY at %g Hz (%s; via %s)", rate_hz,
                         verdict.why, self.odometry_path)
                return True, ""
            why = verdict.why if not verdict.usable else "no MAVSDK subscription"
            self.stream_results[req.name] = f"not used: {why}"
            await self.request_message_rate(req.msg_id, 0.0)   # back to its default rate
        return False, (f"telemetry: ODOMETRY at {rate_hz:g} Hz not used ({why}); flying on "
                       f"{TWO_MESSAGES} at {rate_hz:g} Hz")

    async def _probe_odometry(self, wanted: int = PROBE_SAMPLES,
                              timeout_s: float = PROBE_TIMEOUT_S) -> list:
        """Up to ``wanted`` raw ODOMETRY messages through ``mavlink_direct`` (MAVSDK's own
        ``odometry`` loses the frames, link/odometry.py), each with the latest
        LOCAL_POSITION_NED and ATTITUDE_QUATERNION of the cache when it arrived; then
        unsubscribed (nothing of it runs in flight)."""
        samples: list = []
        if self._direct is None:
            return samples
        c = self.cache

        def on_message(msg, _ud=None):
            if len(samples) >= wanted:
                return
            try:
                fields = json.loads(msg.fields_json)
            except (ValueError, TypeError):
                c.bad_messages += 1
                return
            pv, att = c._posvel, c._att
            samples.append((fields, pv[1] if pv else None, att[1] if att else None))

        handle = self._direct.subscribe_message("ODOMETRY", on_message, None)
        try:
            await self.wait_for(lambda: len(samples) >= wanted, timeout_s, "ODOMETRY",
                                poll_s=0.02)
        except LinkError:
            pass
        finally:
            self._direct.unsubscribe_message(handle)
        return list(samples)

    def _subscribe_odometry(self, verdict: OdometryVerdict) -> bool:
        """Switch the cache to ODOMETRY and subscribe its hot path (``odometry_via``)."""
        c, t = self.cache, self._telemetry
        if t is None:
            return False
        c.use_odometry(velocity_ned=verdict.velocity_ned)
        via = self.odometry_via
        if via == "poll":
            try:
                c.use_odometry_poll(OdometryPoller(t))
            except AttributeError:       # this MAVSDK's wrapper differs: the callback
                via = "struct"
        if via == "struct":
            try:
                self._odometry_handle = subscribe_odometry_struct(t, c.on_odometry)
            except AttributeError:       # this MAVSDK's wrapper differs: the public call
                via = "telemetry"
        if via == "telemetry":
            self._odometry_handle = t.subscribe_odometry(c.on_odometry)
        elif via == "direct":
            self._odometry_handle = self._direct.subscribe_message("ODOMETRY",
                                                                   c.on_odometry_direct, None)
        self.odometry_path = via
        return True

    async def request_message_rate(self, msg_id: int, rate_hz: float, *,
                                   timeout_s: float = 5.0) -> tuple[bool, str]:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511) for ``msg_id`` at ``rate_hz`` (0: the vehicle's
        default rate, < 0: off; MAVSDK's convention) through MAVSDK's ``mavlink_direct``
        (MAVSDK's own ``Telemetry.set_rate_*`` send the same command, for the messages it
        knows). Returns ``(True, "")`` on MAV_RESULT_ACCEPTED, else ``(False, why)``; never
        raises."""
        if self._direct is None or self._system is None:
            return False, "no link"
        from mavsdk import MavsdkError
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        # MAVLink: interval -1 disables the stream, 0 restores its default
        interval_us = 1e6 / rate_hz if rate_hz > 0 else (0.0 if rate_hz == 0 else -1.0)
        fields = {"target_system": self.system_id, "target_component": 1,
                  "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
                  "param1": float(msg_id), "param2": float(interval_us), "param3": 0.0,
                  "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        cmd = MavlinkMessage(message_name="COMMAND_LONG", system_id=0, component_id=0,
                             target_system_id=self.system_id, target_component_id=1,
                             fields_json=json.dumps(fields))
        try:
            ack = await self._blocking(self._direct.send_command, cmd, timeout_s=timeout_s,
                                       what=f"setting message {msg_id}'s rate")
        except (MavsdkError, LinkError) as exc:
            return False, _enum_name(getattr(exc, "result", None)) if hasattr(
                exc, "result") else str(exc)
        try:
            result = int(json.loads(ack.fields_json)["result"])
        except (ValueError, KeyError, TypeError):
            return False, "unreadable COMMAND_ACK"
        if result != 0:
            return False, _MAV_RESULT.get(result, f"MAV_RESULT {result}")
        return True, ""

    # ------------------------------------------------------------------ commands
    async def arm(self) -> None:
        await self._command(self._action.arm, what="arming")

    async def disarm(self) -> None:
        await self._command(self._action.disarm, what="disarming")

    async def takeoff(self, altitude_m: float) -> None:
        """PX4 takeoff to ``altitude_m`` above home (Action.set_takeoff_altitude + takeoff)."""
        await self._command(self._action.set_takeoff_altitude, float(altitude_m),
                            what="setting the takeoff altitude")
        await self._command(self._action.takeoff, what="takeoff")

    async def hold(self) -> None:
        """PX4 Hold (AUTO.LOITER); stops our setpoint stream first if offboard was on."""
        if self._offboard is not None and self._offboard.is_active():
            await self.stop_offboard()
            return
        await self._command(self._action.hold, what="switching to Hold")

    async def land(self) -> None:
        await self._command(self._action.land, what="landing")

    async def start_offboard(self, *, retries: int = 5, retry_wait_s: float = 0.5) -> int:
        """Switch to OFFBOARD (setpoints must already stream). PX4 refuses while the stream
        is too young; retry a refusal up to ``retries`` times. Returns the attempts used."""
        from mavsdk import MavsdkError

        if self.hands_off_reason or self._offboard is None:
            raise LinkError("starting offboard: not sent, the pilot is in charge")

        for attempt in range(1, retries + 2):
            try:
                await self._blocking(self._offboard.start, what="starting offboard")
                return attempt
            except MavsdkError as exc:
                name = _enum_name(getattr(exc, "result", exc))
                if attempt > retries or name not in ("COMMAND_DENIED", "BUSY", "TIMEOUT"):
                    raise LinkError(f"offboard refused {attempt} times ({name}); the vehicle "
                                    "needs a steady setpoint stream first (PX4: > 1 s at "
                                    ">= 2 Hz) and a valid local position") from None
                log.info("offboard refused (%s), attempt %d/%d; retrying in %.1f s", name,
                         attempt, retries + 1, retry_wait_s)
                await asyncio.sleep(retry_wait_s)
        raise AssertionError("unreachable")

    async def stop_offboard(self) -> None:
        """Stop the setpoint stream and switch to Hold (offboard.stop)."""
        with self._send_lock:
            self._setpoints_blocked = True
        if self.hands_off_reason or self._offboard is None:
            raise LinkError("leaving offboard: not sent, the pilot is in charge")
        await self._command(self._offboard.stop, what="leaving offboard (Hold)")

    def stop_offboard_blocking(self) -> str:
        """For the watchdog thread: block further sends, then MAVSDK's synchronous
        ``offboard.stop()`` — which stops MAVSDK's own 20 Hz re-sending *before* it asks for
        Hold, so even an unanswered Hold leaves the autopilot without setpoints and its
        offboard-loss failsafe acts (PX4 COM_OF_LOSS_T). Falls back to ``action.hold()``.
        Returns what happened (for the log). Never raises."""
        from mavsdk import MavsdkError

        if not self._send_lock.acquire(timeout=0.05):
            log.warning("watchdog: send lock busy; blocking setpoints anyway")
            self._setpoints_blocked = True
        else:
            self._setpoints_blocked = True
            self._send_lock.release()
        if self._offboard is None:
            return "no link"
        try:
            self._offboard.stop()
            return "offboard stopped, Hold acknowledged"
        except MavsdkError as exc:
            first = _enum_name(getattr(exc, "result", exc))
        try:
            self._action.hold()
            return f"offboard stop answered {first}; Hold acknowledged"
        except MavsdkError as exc:
            return (f"offboard stop answered {first}, hold answered "
                    f"{_enum_name(getattr(exc, 'result', exc))}: setpoints stopped, the "
                    "vehicle's offboard-loss failsafe acts")

    def block_setpoints(self) -> None:
        """Send no more setpoints (no mode change; MAVSDK's own 20 Hz re-send stops when the
        heartbeat leaves OFFBOARD, or at :meth:`hands_off`)."""
        with self._send_lock:
            self._setpoints_blocked = True

    def hands_off(self, reason: str) -> None:
        """The pilot (or PX4's failsafe) took the vehicle: from now on send nothing that
        changes it. Blocks our setpoints and every command of this link, and releases
        MAVSDK's Offboard plugin: its ``deinit`` stops the 20 Hz re-send *without* the mode
        change ``offboard.stop()`` would send (MAVSDK offboard_impl.cpp)."""
        with self._send_lock:
            self._setpoints_blocked = True
            self.hands_off_reason = reason or "hands off"
            off, self._offboard = self._offboard, None
        if off is not None:
            off.destroy()

    @property
    def setpoints_blocked(self) -> bool:
        return self._setpoints_blocked

    def allow_setpoints(self) -> None:
        """Re-enable sends (before pre-streaming for a new offboard start)."""
        with self._send_lock:
            self._setpoints_blocked = False

    # ------------------------------------------------------------------ hot path
    def send_attitude(self, roll_deg: float, pitch_deg: float, yaw_deg: float,
                      thrust_norm: float) -> bool:
        """One SET_ATTITUDE_TARGET (MAVSDK builds q from these ZYX Euler angles, NED).
        Refuses non-finite values and anything after a stop. Returns True when sent.

        The hot path (250 calls a second) fills one preallocated ``AttitudeCStruct`` and
        calls MAVSDK's C function itself (:meth:`_direct_attitude`): what
        ``Offboard.set_attitude`` does without its per-call ``Attitude`` and C struct, its
        result enum and its method lookups (~20 us of a cold tick in flight). It reads the
        plugin's handle every call and refuses a null one, as the wrapper's
        ``_require_handle`` does; a result other than SUCCESS raises the wrapper's own
        ``OffboardError``. Where the private parts are missing the public call is used."""
        if not (math.isfinite(roll_deg) and math.isfinite(pitch_deg) and math.isfinite(yaw_deg)
                and 0.0 <= thrust_norm <= 1.0) or self._offboard is None:
            return False
        with self._send_lock:
            if self._setpoints_blocked:
                return False
            off = self._offboard
            try:
                direct = self._attitude_direct
                if direct is not None and direct[0] is off:
                    _, fn, cs, ok, err = direct
                    handle = off._handle
                    if not handle:
                        raise RuntimeError("Offboard plugin used after destroy()")
                    cs.roll_deg, cs.pitch_deg, cs.yaw_deg, cs.thrust_value = (
                        roll_deg, pitch_deg, yaw_deg, thrust_norm)
                    code = fn(handle, cs)
                    if code != ok:
                        err(code, roll_deg, pitch_deg, yaw_deg, thrust_norm)
                else:
                    off.set_attitude(self._attitude_cls(roll_deg, pitch_deg, yaw_deg,
                                                        thrust_norm))
            except self._mavsdk_error:
                self.setpoint_errors += 1
                return False
        self.setpoints_sent += 1
        return True

    def _direct_attitude(self, off):
        """(plugin, C function, its C struct, SUCCESS's code, raise-the-error) for
        :meth:`send_attitude`, or None where this MAVSDK has not the parts used."""
        try:
            from mavsdk.plugins.offboard import offboard as O

            fn = off._lib.mavsdk_offboard_set_attitude
            cs = O.AttitudeCStruct()
            ok = int(O.OffboardResult.SUCCESS)
            att_cls, err_cls, res_cls = O.Attitude, O.OffboardError, O.OffboardResult
            _ = off._handle
        except (ImportError, AttributeError):
            return None

        def err(code, *values):
            raise err_cls(res_cls(code), "set_attitude()", att_cls(*values))
        return (off, fn, cs, ok, err)

    def send_arm(self, angles_rad) -> bool:
        """Command both joints (MAV_CMD_DO_SET_ACTUATOR via Action.set_actuator, without
        waiting for the acks; results are counted). Skipped while 4 or more are unanswered."""
        if (self._action is None or self.hands_off_reason
                or self.actuator_sent - self.actuator_answered >= 4):
            return False
        if len(angles_rad) != 2 or not all(math.isfinite(a) for a in angles_rad):
            return False
        for index, a in zip(ARM_ACTUATOR_INDEX, angles_rad, strict=True):
            self._action.set_actuator_async(index, arm_rad_to_actuator(float(a)),
                                            self._on_actuator_result)
            self.actuator_sent += 1
        return True

    def _on_actuator_result(self, result, _ud=None) -> None:
        self.actuator_answered += 1
        if _enum_name(result) != "SUCCESS":
            self.actuator_failed += 1
            self.actuator_last_error = _enum_name(result)
