"""The command protocol: COMMAND_LONG / COMMAND_INT (and the SET_MODE message) →
FlightController calls → COMMAND_ACK.

Every command is answered, from component 1, with the same command id and
target_system/target_component set to the requester's ids; unknown commands get
MAV_RESULT_UNSUPPORTED. Results: ACCEPTED when done (NAV_TAKEOFF too: ArduCopter answers
it ACCEPTED at once rather than IN_PROGRESS, which MAVSDK would treat as not final);
DENIED when the command's own parameters are unusable (non-finite, out of range);
FAILED when the flight core refuses (with its reason in a STATUSTEXT);
TEMPORARILY_REJECTED for calibration while armed. NaN in a parameter means "leave as is".

Duplicates: the same command with the same parameters from the same sender within
``DUPLICATE_WINDOW_S`` (simulated), or any resend with confirmation > 0 of a command
already answered, is answered again with the first answer and not executed twice; a plain
repeat (confirmation 0) of a refused command is judged afresh (it changed nothing). Requests
for information (REQUEST_MESSAGE and friends) are served again each time.

Commands:

==========================================  ==================================================
COMPONENT_ARM_DISARM (400)                  param1 1 arm / 0 disarm, param2 21196 = force
DO_SET_MODE (176)                           param1 base mode with bit 1 (custom) set,
                                            param2 ArduCopter mode number
NAV_TAKEOFF (22)                            param7 altitude above home [m] (GUIDED, armed)
NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20)    mode LAND / RTL
CONDITION_YAW (115)                         param1 angle [deg], param2 rate [deg/s],
                                            param3 direction −1 ccw / 1 cw, param4 relative
DO_CHANGE_SPEED (178)                       param1 type (0/1 horizontal), param2 [m/s]
DO_REPOSITION (192)                         param4 yaw [deg], 5/6 lat/lon, 7 altitude
                                            (COMMAND_INT: frame; COMMAND_LONG: AMSL)
MISSION_START (300)                         param1 first item (0 = current) → AUTO
DO_SET_MISSION_CURRENT (224)                param1 item
SET_MESSAGE_INTERVAL (511)                  param1 message id, param2 interval [µs]
                                            (−1 off, 0 default); for the asking link
GET_MESSAGE_INTERVAL (510)                  → MESSAGE_INTERVAL
REQUEST_MESSAGE (512)                       param1 message id: AUTOPILOT_VERSION,
                                            HOME_POSITION, any stream message
REQUEST_AUTOPILOT_CAPABILITIES (520)        → AUTOPILOT_VERSION
GET_HOME_POSITION (410)                     → HOME_POSITION
PREFLIGHT_CALIBRATION (241)                 gyro / baro: ACCEPTED (simulated sensors need
                                            none); others UNSUPPORTED
DO_SET_HOME (179)                           param1 1 = here, else param5/6 lat/lon,
                                            param7 altitude AMSL
INJECT_FAILURE (420)                        param1 unit, param2 type, param3 instance: to
                                            the simulator (sim_plant/faults.py); DENIED
                                            unless SYS_FAILURE_EN is 1
==========================================  ==================================================
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge.links import Source
from mavquad.mavlink_bridge.telemetry import STREAM_BY_ID
from mavquad.mavlink_bridge.throttle import Throttle

REPORT_INTERVAL_S = 2.0
"""The same refused command is logged, and its STATUSTEXT sent, at most once per this
time [s, wall clock] (a flood of commands must not flood the terminal or the GCS)."""

if TYPE_CHECKING:
    from mavquad.mavlink_bridge.bridge import Bridge

M = mavlink

DUPLICATE_WINDOW_S = 1.0
"""A repeat of the same command within this time is a duplicate [s, simulated]."""
_CARRIED_OUT = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)
FORCE_MAGIC = 21196
"""param2 of COMPONENT_ARM_DISARM that forces it (ArduPilot)."""

REPEATABLE = frozenset({
    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_MESSAGE_INTERVAL,
})

Result = tuple[int, str]
"""(MAV_RESULT, reason for a refusal)."""

ACCEPTED: Result = (M.MAV_RESULT_ACCEPTED, "")


def command_name(cmd: int) -> str:
    e = M.enums.get("MAV_CMD", {}).get(cmd)
    return e.name.removeprefix("MAV_CMD_") if e is not None else f"command {cmd}"


def _fc_result(r: Any) -> Result:
    return ACCEPTED if r.ok else (M.MAV_RESULT_FAILED, r.reason or "refused")


def _denied(reason: str) -> Result:
    return (M.MAV_RESULT_DENIED, reason)


def _target_result(r: Any) -> Result:
    """A target the flight core refused: DENIED when it lies outside the flight
    envelope (an invalid parameter), FAILED for anything else."""
    if not r.ok and ("envelope" in r.reason or "beyond" in r.reason):
        return _denied(r.reason)
    return _fc_result(r)


def _key_float(v: float) -> bytes:
    return struct.pack("<d", v)  # NaN-safe equality for the duplicate cache


class CommandHandler:
    """Executes commands for a :class:`~mavquad.mavlink_bridge.bridge.Bridge`."""

    def __init__(self, bridge: Bridge) -> None:
        self.b = bridge
        self.fc = bridge.fc
        self._recent: dict[tuple, tuple[float, int, str]] = {}
        self._after_ack: list[Callable[[], object]] = []
        """Replies to send after the COMMAND_ACK (as ArduPilot orders them)."""
        self._log_throttled = Throttle(bridge.log, REPORT_INTERVAL_S)
        self._text_throttled = Throttle(lambda t: bridge.statustext(4, t), REPORT_INTERVAL_S,
                                        suffix=False)
        self._table: dict[int, Callable[[tuple[float, ...], int, Source, bool], Result]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            M.MAV_CMD_DO_SET_MODE: self.do_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self.takeoff,
            M.MAV_CMD_NAV_LAND: lambda p, f, s, i: _fc_result(self.fc.land()),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, f, s, i: _fc_result(self.fc.rtl()),
            M.MAV_CMD_CONDITION_YAW: self.condition_yaw,
            M.MAV_CMD_DO_CHANGE_SPEED: self.change_speed,
            M.MAV_CMD_DO_REPOSITION: self.reposition,
            M.MAV_CMD_MISSION_START: self.mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.request_capabilities,
            M.MAV_CMD_DO_SEND_BANNER: self.send_banner,
            M.MAV_CMD_GET_HOME_POSITION: self.get_home,
            M.MAV_CMD_DO_SET_HOME: self.set_home,
            M.MAV_CMD_PREFLIGHT_CALIBRATION: self.calibration,
            M.MAV_CMD_INJECT_FAILURE: self.inject_failure,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self.reboot,
        }

    # ------------------------------------------------------------------ entry points
    def on_command_long(self, m: Any, src: Source) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._run(int(m.command), tuple(float(v) for v in params), M.MAV_FRAME_GLOBAL, src,
                  False, int(m.confirmation))

    def on_command_int(self, m: Any, src: Source) -> None:
        params = (float(m.param1), float(m.param2), float(m.param3), float(m.param4),
                  float(int(m.x)), float(int(m.y)), float(m.z))
        self._run(int(m.command), params, int(m.frame), src, True, 0)

    def on_set_mode(self, m: Any, src: Source) -> None:
        """The SET_MODE message (QGroundControl): answered with COMMAND_ACK command=11."""
        base = int(m.base_mode)
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result: Result = _denied("SET_MODE needs the custom-mode flag")
        else:
            result = self._mode(int(m.custom_mode))
        self._answer(M.MAVLINK_MSG_ID_SET_MODE, result, src, "SET_MODE")

    # ------------------------------------------------------------------ machinery
    def _run(self, cmd: int, params: tuple[float, ...], frame: int, src: Source,
             is_int: bool, confirmation: int) -> None:
        now = self.b.clock()
        key = (src.key(), cmd, is_int, frame, b"".join(_key_float(v) for v in params))
        if cmd not in REPEATABLE:
            prev = self._recent.get(key)
            # a resend (confirmation > 0) gets the first answer; a plain repeat within the
            # window only if the first was carried out: a refused command changed nothing,
            # so a script that fixed the cause and asks again is judged afresh
            if prev is not None and (confirmation > 0 or now - prev[0] <= DUPLICATE_WINDOW_S
                                     and prev[1] in _CARRIED_OUT):
                self.b.send(src, self._ack(cmd, prev[1], src))
                return
        handler = self._table.get(cmd)
        if handler is None:
            result: Result = (M.MAV_RESULT_UNSUPPORTED, "")
        else:
            try:
                result = handler(params, frame, src, is_int)
            except Exception as exc:  # noqa: BLE001  (a flight-core bug must not kill the link)
                self.b.log(f"{command_name(cmd)}: internal error {exc!r}")
                result = (M.MAV_RESULT_FAILED, "internal error")
                self._after_ack.clear()
        if cmd not in REPEATABLE:
            if len(self._recent) > 64:
                # a flood of distinct commands: keep the 64 latest (filtering a dict
                # of every command of the last second, per command, froze the loop)
                for old_key in list(self._recent)[:len(self._recent) - 64]:
                    del self._recent[old_key]
            self._recent[key] = (now, result[0], result[1])
        self._answer(cmd, result, src, command_name(cmd))

    def _ack(self, cmd: int, result: int, src: Source) -> Any:
        return M.MAVLink_command_ack_message(cmd, result, 0, 0, src.sysid, src.compid)

    def _answer(self, cmd: int, result: Result, src: Source, name: str) -> None:
        code, reason = result
        self.b.send(src, self._ack(cmd, code, src))
        after, self._after_ack = self._after_ack, []
        for reply in after:
            reply()
        told = self.b.flush_events()
        if code not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_UNSUPPORTED) and reason \
                and not told:
            self._text_throttled((name, reason), f"{name}: {reason}")
        if code != M.MAV_RESULT_ACCEPTED:
            self._log_throttled((name, code, reason),
                                f"{name} from {src.sysid}/{src.compid}: result {code}"
                                + (f" ({reason})" if reason else ""))

    # ------------------------------------------------------------------ vehicle
    def arm_disarm(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                   ) -> Result:
        force = p[1] == FORCE_MAGIC
        if p[0] == 1.0:
            return _fc_result(self.fc.arm(force=force))
        if p[0] == 0.0:
            return _fc_result(self.fc.disarm(force=force))
        return _denied(f"param1 {p[0]:g} is neither 0 nor 1")

    def _mode(self, number: int) -> Result:
        from mavquad.flightcore.modes import MODE_BY_NUMBER

        if number not in MODE_BY_NUMBER:
            return (M.MAV_RESULT_FAILED, f"unknown mode {number}")
        return _fc_result(self.fc.set_mode(number))

    def do_set_mode(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                    ) -> Result:
        if not math.isfinite(p[0]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _denied("param1 needs the custom-mode flag (1)")
        if not math.isfinite(p[1]) or p[1] != round(p[1]) or p[1] < 0:
            return _denied(f"bad mode number {p[1]:g}")
        return self._mode(int(p[1]))

    def takeoff(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool) -> Result:
        alt = p[6]
        if not math.isfinite(alt) or not 0.0 < alt:
            return _denied(f"take-off altitude {alt:g} m")
        return _target_result(self.fc.takeoff(alt))  # (the envelope caps it)

    def condition_yaw(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                      ) -> Result:
        angle, rate, direction, relative = p[0], p[1], p[2], p[3]
        if not math.isfinite(angle) or abs(angle) > 3600.0:
            return _denied(f"bad angle {angle:g}")
        rate = 0.0 if not math.isfinite(rate) else rate
        if rate < 0.0 or rate > 1000.0:
            return _denied(f"bad rate {rate:g}")
        direction = 0.0 if not math.isfinite(direction) else direction
        rel = bool(math.isfinite(relative) and relative != 0.0)
        mav_dir = 1 if direction > 0 else -1 if direction < 0 else 0
        if rel:
            # relative: thesis direction is +1 counter-clockwise; 0 turns clockwise
            fc_dir = 1 if mav_dir < 0 else -1
            return _fc_result(self.fc.condition_yaw(math.radians(abs(angle)),
                                                    math.radians(rate), fc_dir, True))
        psi = frames.thesis_yaw_from_mav(math.radians(angle))
        return _fc_result(self.fc.condition_yaw(psi, math.radians(rate), -mav_dir, False))

    def change_speed(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                     ) -> Result:
        kind = 1.0 if not math.isfinite(p[0]) else p[0]
        speed = p[1]
        if not math.isfinite(speed) or speed == -1.0 or speed == -2.0:
            return ACCEPTED  # no change
        if kind >= 2.0:
            return _denied("climb/descent speed change unsupported")
        if speed <= 0.0:
            return _denied(f"speed {speed:g} m/s")
        return _fc_result(self.fc.set_speed(speed))

    def reposition(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                   ) -> Result:
        tel = self.fc.telemetry()
        here = tel.estimate.pos_nwu_m
        origin = self.b.origin
        if is_int:
            xi, yi = int(p[4]), int(p[5])
            latlon_given = not (xi == 0 and yi == 0) and xi != 2**31 - 1
            lat, lon = xi * 1e-7, yi * 1e-7
            amsl = frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
            if frame not in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT,
                             M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
                return _denied(f"frame {frame} unsupported")
        else:
            lat, lon = p[4], p[5]
            latlon_given = math.isfinite(lat) and math.isfinite(lon) \
                and not (lat == 0.0 and lon == 0.0)
            amsl = True
        if latlon_given:
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return _denied("latitude/longitude out of range")
            x, y = origin.nwu_xy_from_global(lat, lon)
        else:
            x, y = here[0], here[1]
        alt = p[6]
        if math.isfinite(alt):
            z = alt - origin.alt_m if amsl else alt + tel.home_nwu_m[2]
        else:
            z = here[2]
        if abs(x) > 1e6 or abs(y) > 1e6 or abs(z) > 1e5:
            return _denied("target too far away")
        speed = p[0]
        if math.isfinite(speed) and speed > 0.0:
            r = self.fc.set_speed(speed)
            if not r.ok:
                return (M.MAV_RESULT_DENIED, r.reason)
        r = self.fc.reposition((x, y, z))
        if not r.ok:
            return _target_result(r)
        if math.isfinite(p[3]):
            r = self.fc.set_guided_target(pos_nwu_m=(x, y, z),
                                          yaw_rad=frames.thesis_yaw_from_mav(math.radians(p[3])))
        return _fc_result(r)

    def set_home(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool) -> Result:
        tel = self.fc.telemetry()
        if p[0] == 1.0:
            target = tel.estimate.pos_nwu_m
        else:
            lat, lon = (p[4] * 1e-7, p[5] * 1e-7) if is_int else (p[4], p[5])
            if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(p[6])
                    and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return _denied("home latitude/longitude/altitude invalid")
            x, y = self.b.origin.nwu_xy_from_global(lat, lon)
            target = (x, y, p[6] - self.b.origin.alt_m)
        # (the bridge sends HOME_POSITION by itself when it sees home move)
        return _fc_result(self.fc.set_home(target))

    # ------------------------------------------------------------------ missions
    def mission_start(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                      ) -> Result:
        if not self.b.missions.items:
            return (M.MAV_RESULT_FAILED, "no mission")
        first = p[0]
        if math.isfinite(first) and first >= 1.0:
            ok, reason = self.b.missions.set_current(int(first))
            if not ok:
                return _denied(reason)
        return _fc_result(self.fc.set_mode("AUTO"))

    def set_mission_current(self, p: tuple[float, ...], frame: int, src: Source,
                            is_int: bool) -> Result:
        if not math.isfinite(p[0]) or p[0] < 0 or p[0] != round(p[0]):
            return _denied(f"bad item {p[0]:g}")
        ok, reason = self.b.missions.set_current(int(p[0]))
        return ACCEPTED if ok else (M.MAV_RESULT_FAILED, reason)

    # ------------------------------------------------------------------ messages
    def set_message_interval(self, p: tuple[float, ...], frame: int, src: Source,
                             is_int: bool) -> Result:
        mid, interval_us = p[0], p[1]
        if not math.isfinite(mid) or mid != round(mid) or not math.isfinite(interval_us):
            return _denied("bad message id or interval")
        if int(mid) not in STREAM_BY_ID:
            return (M.MAV_RESULT_UNSUPPORTED, "")
        if interval_us == -1.0:
            hz: float | None = 0.0
        elif interval_us == 0.0:
            hz = None
        elif interval_us > 0.0:
            hz = 1e6 / interval_us
        else:
            return _denied(f"bad interval {interval_us:g}")
        self.b.set_stream_rate(src, int(mid), hz)
        return ACCEPTED

    def get_message_interval(self, p: tuple[float, ...], frame: int, src: Source,
                             is_int: bool) -> Result:
        mid = p[0]
        if not math.isfinite(mid) or int(mid) not in STREAM_BY_ID:
            return (M.MAV_RESULT_UNSUPPORTED, "")
        hz = self.b.stream_rate(src, int(mid))
        interval = -1 if hz <= 0.0 else int(round(1e6 / hz))
        msg = M.MAVLink_message_interval_message(int(mid), interval)
        self._after_ack.append(lambda: self.b.send(src, msg))
        return ACCEPTED

    def request_message(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                        ) -> Result:
        mid = p[0]
        if not math.isfinite(mid) or mid != round(mid):
            return _denied("bad message id")
        if not self.b.can_send_message(int(mid)):
            return (M.MAV_RESULT_UNSUPPORTED, "")
        self._after_ack.append(lambda: self.b.send_message_now(src, int(mid)))
        return ACCEPTED

    def request_capabilities(self, p: tuple[float, ...], frame: int, src: Source,
                             is_int: bool) -> Result:
        self._after_ack.append(
            lambda: self.b.send_message_now(src, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        return ACCEPTED

    def send_banner(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                    ) -> Result:
        """MAV_CMD_DO_SEND_BANNER (ArduPilot's handle_command_do_send_banner): the version
        banner again, after the ACK (parameter tools read the firmware from it)."""
        self._after_ack.append(lambda: self.b.send_banner(src))
        return ACCEPTED

    def get_home(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool) -> Result:
        self._after_ack.append(
            lambda: self.b.send_message_now(src, M.MAVLINK_MSG_ID_HOME_POSITION))
        return ACCEPTED

    def calibration(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                    ) -> Result:
        if self.fc.telemetry().armed:
            return (M.MAV_RESULT_TEMPORARILY_REJECTED, "cannot calibrate while armed")
        vals = [0.0 if not math.isfinite(v) else v for v in p]
        gyro, mag, baro = vals[0], vals[1], vals[2]
        others = vals[3:7]
        if mag != 0.0 or any(v != 0.0 for v in others):
            return (M.MAV_RESULT_UNSUPPORTED, "")
        if gyro != 0.0 or baro != 0.0:
            self.b.statustext(6, "Calibration: simulated sensors need none")
        return ACCEPTED

    # ------------------------------------------------------------------ simulation
    def inject_failure(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool
                       ) -> Result:
        """MAV_CMD_INJECT_FAILURE (as MAVSDK's Failure plugin sends it): param1
        FAILURE_UNIT, param2 FAILURE_TYPE, param3 instance; handed to the simulator
        (sim_plant/faults.py), whose text goes out as a flight event (STATUSTEXT,
        terminal, summary)."""
        inject = self.fc.fault_injector
        if inject is None:
            return (M.MAV_RESULT_UNSUPPORTED, "")
        code, text = inject(p[0], p[1], p[2])
        if text:
            self.fc.event(4 if code == M.MAV_RESULT_ACCEPTED else 3, text)
        return (code, text)

    def reboot(self, p: tuple[float, ...], frame: int, src: Source, is_int: bool) -> Result:
        """PREFLIGHT_REBOOT_SHUTDOWN: param1 1 reboots the autopilot (ACK first, then the
        vehicle starts afresh at home on the ground, parameters, mission and links kept);
        refused while armed, as ArduPilot; 0 does nothing; shutdown and bootloader are
        unsupported."""
        if p[0] == 0.0:
            return ACCEPTED
        if p[0] != 1.0:
            return (M.MAV_RESULT_UNSUPPORTED, "")
        handler = self.b.reboot_handler
        if handler is None:
            return (M.MAV_RESULT_UNSUPPORTED, "")
        if self.fc.armed:
            return (M.MAV_RESULT_FAILED, "Reboot refused: armed")
        self._after_ack.append(handler)
        return ACCEPTED
