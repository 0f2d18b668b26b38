"""The vehicle's onboard log: every armed flight as an ArduPilot DataFlash ``.bin``.

What is logged, and how often (ArduCopter 4.7's defaults, Copter.cpp's logging loops, with
LOG_BITMASK's bits as ArduCopter defines them in ArduCopter/defines.h):

=======  =====================================  ========================================
message  when                                   LOG_BITMASK bit
=======  =====================================  ========================================
FMT, UNIT, MULT, FMTU, PARM  at the start of each log (PARM again on every change)
MODE     at the start and on every mode change  always
MSG      every flight event (the STATUSTEXTs    always
         of the event fan-out; not the bridge's
         own answers to ground stations)
ARM      arming and disarming                   always
ATT      10 Hz ("always write AHRS attitude at  any bit; loop rate with 0 ATTITUDE_FAST
         10Hz", Copter::ten_hz_logging_loop)
RATE     10 Hz                                  1 ATTITUDE_MED; loop rate with 0
QCTL     with RATE: the thesis controller's     1 / 0 (as RATE)
         efforts and errors (below)
CTUN     10 Hz                                  4 CTUN
GPS      every fix, at most 10 Hz               2 GPS
IMU      25 Hz (loop rate with 18 IMU_FAST)     7 IMU
BARO     10 Hz                                  7 IMU (AP_Baro's log bit on Copter)
BAT      10 Hz, once the monitor has a reading  9 CURRENT
RCOU     10 Hz                                  10 RCOUT
=======  =====================================  ========================================

The default LOG_BITMASK is ArduCopter's 176126 (ATTITUDE_MED, GPS, PM, CTUN, NTUN, RCIN,
IMU, CMD, CURRENT, RCOUT, OPTFLOW, COMPASS, CAMERA, MOTBATT: bits this vehicle has no
messages for are accepted and write nothing). LOG_BITMASK 0 writes no log at all.
LOG_DISARMED (AP_Logger's): 0 a log per armed flight, opened at arming and closed at
disarming; 1 log from boot, disarmed too; 2 as 1 (it means "not while USB is connected";
there is no USB); 3 as 1, but a log in which the vehicle never armed is deleted at the
next boot (LASTLOG.TXT's "D" mark, AP_Logger_File::Init). LOG_MAX_FILES: logs kept (the
numbers wrap and the oldest is overwritten).

Frames and units are ArduPilot's (NED/FRD, degrees, centi-units where its formats say
so), converted as ``mavquad.mavlink_bridge.frames`` does for the MAVLink face. Fields this
vehicle has nothing for are 0 (counts, temperatures of parts it does not simulate) or
NaN (RATE's RDes and PDes: the thesis laws go from attitude to torque, there is no
body-rate target). The emulator's own message, **QCTL** (thesis controller), in the
thesis's frames (NWU, FLU, thesis Euler angles):

``TimeUS`` s · ``U1`` thrust N · ``U2``, ``U3`` roll and pitch forces at arm length N ·
``U4`` yaw torque N·m (eq. 2.52) · ``EX``, ``EY``, ``EZ`` position error reference −
estimate m (0 on axes not flown by position) · ``ERll``, ``EPit``, ``EYaw`` attitude
error set-point − estimate rad · ``Lim`` mixer limits: 1 saturated, 2 yaw, 4 thrust
upper, 8 thrust lower, 16 roll/pitch.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mavquad.flightcore.dataflash import (
    MSG,
    PARM,
    DataFlashWriter,
    LogDirectory,
    log_format,
)
from mavquad.flightcore.params import ParamDef
from mavquad.mavlink_bridge.frames import GeoOrigin

# ArduCopter/defines.h LOG_BITMASK bits
MASK_ATTITUDE_FAST = 1 << 0
MASK_ATTITUDE_MED = 1 << 1
MASK_GPS = 1 << 2
MASK_CTUN = 1 << 4
MASK_IMU = 1 << 7
MASK_CURRENT = 1 << 9
MASK_RCOUT = 1 << 10
MASK_IMU_FAST = 1 << 18
DEFAULT_LOG_BITMASK = 176126
"""ArduCopter's DEFAULT_LOG_BITMASK (ArduCopter/config.h)."""

ATT = log_format(64, "ATT", "QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF",
                 "sddddhh-", "F000000-")
RATE = log_format(65, "RATE", "Qfffffffffffff",
                  "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut,AOutSlew",
                  "skk-kk-kk-oo--", "F?????????BB--")
IMU = log_format(66, "IMU", "QBffffffIIfBBHH",
                 "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
                 "s#EEEooo--O--zz", "F-000000-----00")
GPS = log_format(67, "GPS", "QBBIHBcLLeffffB",
                 "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
                 "s#-s-S-DUmnhnh-", "F--C-0BGGB000--")
BARO = log_format(68, "BARO", "QBfffcfIffBf",
                  "TimeUS,I,Alt,AltAMSL,Press,Temp,CRt,SMS,Offset,GndTemp,H,CPress",
                  "s#mmPOnsmO-P", "F-000B0C?0-0")
CTUN = log_format(69, "CTUN", "Qffffffefffhh",
                  "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
                  "s----mmmmmmnn", "F----00B000BB")
BAT = log_format(70, "BAT", "QBfffffcfBBB",
                 "TimeUS,Inst,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res,RemPct,H,SH",
                 "s#vvAaXOw%-%", "F-000C0?0000")
MODE = log_format(71, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn", "s---", "F---")
RCOU = log_format(72, "RCOU", "QHHHHHHHHHHHHHH",
                  "TimeUS,C1,C2,C3,C4,C5,C6,C7,C8,C9,C10,C11,C12,C13,C14",
                  "sYYYYYYYYYYYYYY", "F--------------")
ARM = log_format(73, "ARM", "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method", "s----",
                 "F----")
QCTL = log_format(74, "QCTL", "QffffffffffB", "TimeUS,U1,U2,U3,U4,EX,EY,EZ,ERll,EPit,EYaw,Lim",
                  "sNNNTmmmrrr-", "F0000000000-")
FORMATS = (ATT, RATE, IMU, GPS, BARO, CTUN, BAT, MODE, RCOU, ARM, QCTL)

GPS_MIN_INTERVAL_S = 0.099
"""GPS entries at most 10 Hz (the perfect-sensing model gives a fix every tick; a
receiver gives 5-10; ArduPilot logs each fix) [s]."""
TRANSFER_QUIET_S = 10.0
"""Logging while disarmed waits this long after the last log protocol message [s]."""
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
"""Home without a bridge (mavquad.emulator.DEFAULT_HOME)."""
GPS_EPOCH_UNIX_S = 315964800
GPS_LEAP_S = 18
_NAN = float("nan")
_DEG = 180.0 / math.pi


def log_param_defs() -> list[ParamDef]:
    """AP_Logger's parameters (ArduCopter 4.7 names and meanings) and Copter's bitmask."""
    return [
        ParamDef("LOG_BITMASK", DEFAULT_LOG_BITMASK, 0, 2**22 - 1, "",
                 "What the onboard log holds (ArduCopter's bits; 0 = no log)", is_int=True),
        ParamDef("LOG_DISARMED", 0, 0, 3, "",
                 "0 log armed flights only, 1 log while disarmed too, 2 as 1, 3 as 1 and "
                 "delete a log that never armed at the next boot", is_int=True),
        ParamDef("LOG_MAX_FILES", 500, 2, 65535, "",
                 "Onboard logs kept (numbers wrap; the oldest is overwritten)", is_int=True),
    ]


def onboard_log_dir(log_dir: Path | None, params_file: Path | None) -> Path | None:
    """Where a vehicle's onboard logs go: ``log_dir`` if given, else a ``logs`` directory
    beside the parameter file (as SITL keeps ``logs/`` beside ``eeprom.bin``), else
    nowhere (None: no onboard log). The one place this is decided."""
    if log_dir is not None:
        return Path(log_dir)
    if params_file is not None:
        return Path(params_file).parent / "logs"
    return None


class OnboardLog:
    """Writes ``fc``'s onboard log into ``directory`` (module docstring).

    Call :meth:`tick` once per flight-loop tick after the flight controller's, hand it
    the flight events (:meth:`on_event`, an event sink) and call :meth:`close` at the
    end. A tick costs a few attribute tests when nothing is due; packing is the only work
    in the loop's thread (measured by ``mavquad bench``)."""

    def __init__(self, fc: Any, directory: Path, loop_rate_hz: float,
                 to_global: Callable[[tuple[float, float, float]],
                                     tuple[float, float, float]] | None = None,
                 boot_epoch_s: float | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.fc = fc
        self.params = fc.params
        self.directory = LogDirectory(Path(directory),
                                      lambda: int(self.params["LOG_MAX_FILES"]))
        self.writer = DataFlashWriter(FORMATS)
        self._finalizer = weakref.finalize(self, self.writer.shutdown)
        self.loop_rate_hz = float(loop_rate_hz)
        self.to_global = to_global or DEFAULT_ORIGIN.global_from_nwu
        """Local NWU [m] → (latitude [deg], longitude [deg], altitude AMSL [m]); the
        owner gives the bridge's home (``Bridge.origin``) when there is one."""
        self.boot_epoch_s = time.time() if boot_epoch_s is None else float(boot_epoch_s)
        self.log = log or (lambda _t: None)
        self.log_num = 0
        """Number of the log being written (0: none)."""
        self._every10 = max(1, round(loop_rate_hz / 10.0))
        self._every25 = max(1, round(loop_rate_hz / 25.0))
        self._c10 = 1
        self._c25 = 1
        self._armed = False
        self._was_armed_in_log = False
        self._disarm_seen = 0
        self._mode = -1
        self._last_gps: Any = None
        self._energy_wh = 0.0
        self._errors_told = 0
        self._discarding = False
        self._last_started = 0
        self._erased = False
        self._paused = False
        self._restart_pending = False
        self._quiet_until_s = 0.0
        self._next_gps_s = 0.0
        self._set_mask()
        self.params.subscribe(self._on_param)
        self._discard_unarmed_log()
        if self._log_disarmed():
            self._start()

    # ------------------------------------------------------------------ parameters
    def _set_mask(self) -> None:
        m = int(self.params["LOG_BITMASK"])
        self.mask = m
        self._fast = bool(m & MASK_ATTITUDE_FAST)
        self._rate10 = bool(m & MASK_ATTITUDE_MED) and not self._fast
        self._imu = bool(m & (MASK_IMU | MASK_IMU_FAST))
        self._imu_fast = bool(m & MASK_IMU_FAST)
        self._gps = bool(m & MASK_GPS)
        self._ctun = bool(m & MASK_CTUN)
        self._baro = bool(m & MASK_IMU)
        self._bat = bool(m & MASK_CURRENT)
        self._rcou = bool(m & MASK_RCOUT)

    def _log_disarmed(self) -> bool:
        return self.mask != 0 and int(self.params["LOG_DISARMED"]) != 0

    def _on_param(self, name: str, value: float) -> None:
        if name == "LOG_BITMASK":
            self._set_mask()
        if name in ("LOG_BITMASK", "LOG_DISARMED") and not self.fc.armed:
            # as AP_Logger's 1 Hz check: start or stop logging while disarmed
            if self._log_disarmed() and not self.writer.is_open:
                self._start()
            elif not self._log_disarmed() and self.writer.is_open:
                self.close()
        if self.writer.is_open:
            d = self.params.definition(name)
            self.writer.write(PARM, self._now_us(), name.encode(), float(value),
                              float(d.default))

    # ------------------------------------------------------------------ life cycle
    def _now_us(self) -> int:
        return int(self.fc.t_s * 1e6)

    def _start(self) -> None:
        """Open the next log (AP_Logger_File::start_new_log) and write its head."""
        if self.mask == 0:
            return
        d = self.directory
        if self._last_started and not self._erased:
            num = self._last_started + 1  # (LASTLOG.TXT may still be on its way)
            if num > d.max_files():
                num = 1
        else:
            try:
                num = d.next_number()
            except OSError as exc:
                self.log(f"onboard log: no log started: cannot read {d.path}: "
                         f"{exc.strerror or exc}")
                return
        self._last_started = num
        self._erased = False
        self.log_num = num
        discard = int(self.params["LOG_DISARMED"]) == 3 and not self.fc.armed
        self._was_armed_in_log = self.fc.armed
        w = self.writer
        t = self._now_us()
        w.open(d.file_of(num), t)
        w.run_in_background(lambda: d.write_lastlog(num, discard))
        self._discarding = discard
        for name in self.params.names():
            w.write(PARM, t, name.encode(), float(self.params[name]),
                    float(self.params.definition(name).default))
        w.write(MSG, t, b"ArduCopter V4.7.0-dev (mavquad)")
        self._mode = -1
        self._last_gps = None
        self._next_gps_s = 0.0
        self._c10 = self._c25 = 1
        self.log(f"onboard log {d.file_of(num)}")

    def close(self) -> None:
        """Close the log being written (what is buffered goes to the file)."""
        if self.writer.is_open:
            self.writer.close()
        self.log_num = 0

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Close and wait until every byte is in the file; stop the writer thread."""
        self.close()
        self.writer.shutdown(timeout_s)

    def reboot(self) -> None:
        """The vehicle reboots: the log ends (a new one starts if LOG_DISARMED says so)."""
        self.close()
        self._armed = False
        if self._log_disarmed():
            self._start()

    # ------------------------------------------------------------------ log transfer
    @property
    def busy(self) -> bool:
        """File operations are still under way (list and read after they are done)."""
        return not self.writer.idle

    def note_transfer(self) -> None:
        """A log protocol message came in: logging while disarmed does not (re)start for
        TRANSFER_QUIET_S (AP_Logger::in_log_download: 10 s after the last one), so a
        download bin by bin does not make a new log between its requests."""
        self._quiet_until_s = self.fc.t_s + TRANSFER_QUIET_S

    def pause(self) -> None:
        """A log is read out: stop writing (AP_Logger_File::get_log_data stops logging
        while a log is open for reading)."""
        self._paused = True
        self.close()

    def resume(self) -> None:
        """The transfer ended: logging while disarmed starts again (a new log)."""
        if self._paused:
            self._paused = False
            self._restart_pending = True

    def erase_all(self) -> None:
        """LOG_ERASE: every log and LASTLOG.TXT removed (in the writer thread); logging
        while disarmed starts again afterwards, from log 1."""
        self.close()
        self._erased = True
        self.writer.run_in_background(self.directory.erase_all)
        self._restart_pending = True

    def _discard_unarmed_log(self) -> None:
        """LOG_DISARMED 3: the newest log, marked "D" and never armed, goes at boot."""
        try:
            num, discard = self.directory.read_lastlog()
        except OSError:
            return  # (kept: a log is removed only when LASTLOG.TXT says so)
        if discard and num:
            try:
                self.directory.file_of(num).unlink()
            except OSError:
                pass

    # ------------------------------------------------------------------ the loop
    def coast_budget(self) -> int:
        """Ticks the vehicle core may fly before this log's :meth:`tick` must run again
        (``mavquad.vehicle_core``): 0 when it has work this tick, a large number when it
        has none while it does not record; while it records, the ticks up to its next
        10 Hz or IMU record (the core's last tick then calls :meth:`tick`, after
        :meth:`coast_skip` of the others)."""
        fc = self.fc
        if fc.armed != self._armed or self._disarm_seen:
            return 0
        if not self.recording:
            return 0 if self._restart_pending else 1 << 30
        if fc.mode.number != self._mode or self._fast or self._imu_fast:
            return 0
        return min(self._c10, self._c25) if self._imu else self._c10

    @property
    def recording(self) -> bool:
        """A log file is open (a GPS fix is then a record: the core stops on one)."""
        return self.writer.path is not None

    def coast_skip(self, n: int) -> None:
        """``n`` ticks in which :meth:`tick` would only have counted (within
        :meth:`coast_budget`, less the one that calls it)."""
        if not self.recording:
            return
        if self._imu:
            self._c25 -= n
        self._c10 -= n

    def tick(self) -> None:
        """Once per flight-loop tick, after the flight controller's."""
        fc = self.fc
        w = self.writer
        if fc.armed != self._armed:
            self._arm_changed(fc.armed)
        elif self._disarm_seen and w.is_open:
            self._disarm_seen = 0  # (a tick later: the disarm's own events are in)
            if not self._log_disarmed():
                self.close()
        if w.path is None:
            if self._restart_pending and w.idle and fc.t_s >= self._quiet_until_s:
                self._restart_pending = False
                if self._log_disarmed() and not self._paused:
                    self._start()
            return
        if fc.mode.number != self._mode:
            self._mode = mode = fc.mode.number
            w.write(MODE, int(fc.t_s * 1e6), mode, mode, 0)
        if self._fast:
            self._attitude(int(fc.t_s * 1e6), rates=True)
        if fc.last_gps is not self._last_gps:
            gps = self._last_gps = fc.last_gps
            if self._gps and gps is not None and gps.t_s >= self._next_gps_s:
                self._next_gps_s = gps.t_s + GPS_MIN_INTERVAL_S
                self._write_gps(int(fc.t_s * 1e6), gps)
        if self._imu:
            self._c25 -= 1
            if self._imu_fast or self._c25 <= 0:
                self._c25 = self._every25
                self._write_imu(int(fc.t_s * 1e6))
        self._c10 -= 1
        if self._c10 <= 0:
            self._c10 = self._every10
            self._ten_hz(int(fc.t_s * 1e6))
            if len(w.errors) > self._errors_told:
                self._errors_told = len(w.errors)
                self.log(f"onboard log: {w.errors[-1]}")

    def _arm_changed(self, armed: bool) -> None:
        self._armed = armed
        w = self.writer
        if armed:
            self._paused = False  # a flight's log comes before any transfer
            if not w.is_open:
                self._start()
            elif self._discarding:  # LOG_DISARMED 3: armed now, the log is kept
                num = self.log_num
                self._discarding = False
                w.run_in_background(lambda: self.directory.write_lastlog(num, False))
            self._was_armed_in_log = True
        else:
            self._disarm_seen = 1
        if w.is_open:
            w.write(ARM, self._now_us(), int(armed), 0, 0, 0)

    def on_event(self, t_s: float, ev: Any) -> None:
        """A flight event (an event sink): MSG."""
        if self.writer.is_open:
            self.writer.write(MSG, int(t_s * 1e6), ev.text.encode("utf-8")[:64])

    # ------------------------------------------------------------------ messages
    def _attitude(self, t: int, rates: bool) -> None:
        fc = self.fc
        e = fc.est
        eff = fc.effort
        phi, th, psi = e.euler_rad
        w = self.writer
        w.write(ATT, t, eff.roll_sp_rad * _DEG, phi * _DEG, -eff.pitch_sp_rad * _DEG,
                -th * _DEG, (-eff.yaw_sp_rad * _DEG) % 360.0, (-psi * _DEG) % 360.0, 3)
        if not rates:
            return
        m = fc.model
        p, q, r = e.body_rate_flu_rads
        rp_max = m.b * m.omega_max_rads ** 2
        yaw_max = 2.0 * m.d * m.omega_max_rads ** 2
        ref = fc.reference
        w.write(RATE, t, _NAN, p * _DEG, eff.u2_n / rp_max, _NAN, -q * _DEG,
                -eff.u3_n / rp_max, -ref.yaw_rate_rads * _DEG, -r * _DEG,
                -eff.u4_nm / yaw_max, ref.acc_nwu_mss[2] * 100.0, e.accel_nwu_mss[2] * 100.0,
                eff.u1_n / m.max_thrust_n, 0.0)
        if ref.xy_mode == 1:
            ex = ref.pos_nwu_m[0] - e.pos_nwu_m[0]
            ey = ref.pos_nwu_m[1] - e.pos_nwu_m[1]
        else:
            ex = ey = 0.0
        ez = ref.pos_nwu_m[2] - e.pos_nwu_m[2] if ref.z_mode == 1 else 0.0
        mix = fc.mix
        lim = (mix.saturated | mix.limit_yaw << 1 | mix.limit_thrust_upper << 2
               | mix.limit_thrust_lower << 3 | mix.limit_rp << 4)
        w.write(QCTL, t, eff.u1_n, eff.u2_n, eff.u3_n, eff.u4_nm, ex, ey, ez,
                eff.roll_sp_rad - phi, eff.pitch_sp_rad - th,
                math.remainder(eff.yaw_sp_rad - psi, 2.0 * math.pi), lim)

    def _ten_hz(self, t: int) -> None:
        fc = self.fc
        w = self.writer
        if not self._fast:
            self._attitude(t, rates=self._rate10)
        e = fc.est
        if self._ctun:
            m = fc.model
            ref = fc.reference
            alt = e.pos_nwu_m[2] - fc.home_nwu_m[2]
            dalt = ref.pos_nwu_m[2] - fc.home_nwu_m[2] if ref.z_mode == 1 else alt
            baro = fc.last_baro
            balt = baro.alt_m if baro is not None else 0.0
            vz = e.vel_nwu_ms[2]
            dvz = ref.vel_nwu_ms[2] if ref.z_mode == 1 else vz
            w.write(CTUN, t, fc.sticks.throttle, 1.0, fc.effort.u1_n / m.max_thrust_n,
                    m.hover_thrust_n / m.max_thrust_n, dalt, alt, _clamp32(balt * 100.0),
                    _NAN, _NAN, 0.0, _clamp16(dvz * 100.0), _clamp16(vz * 100.0))
        if self._baro:
            b = fc.last_baro
            if b is not None:
                w.write(BARO, t, 0, b.alt_m, self.to_global(e.pos_nwu_m)[2] - e.pos_nwu_m[2]
                        + b.alt_m, b.pressure_pa, _clamp16(b.temperature_c * 100.0),
                        e.vel_nwu_ms[2], int(b.t_s * 1000.0) & 0xFFFFFFFF, 0.0,
                        b.temperature_c, 1, b.pressure_pa)
        if self._bat:
            bat = fc.battery
            if bat.healthy:
                s = bat.status(fc.p("BATT_CAPACITY"))
                self._energy_wh += s.voltage_v * s.current_a / 36000.0
                w.write(BAT, t, 0, s.voltage_v, s.voltage_v, s.current_a, s.consumed_mah,
                        self._energy_wh, 0, 0.0, max(0, s.remaining_pct), 1, 100)
        if self._rcou:
            wmax = fc.model.omega_max_rads
            if fc.armed:
                pwm = [min(2000, max(1000, int(1000.0 + 1000.0 * o / wmax)))
                       for o in fc.omega_cmd]
            else:
                pwm = [1000, 1000, 1000, 1000]
            w.write(RCOU, t, *pwm, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _write_imu(self, t: int) -> None:
        imu = self.fc.last_imu
        if imu is None:
            return
        gx, gy, gz = imu.gyro_flu_rads
        ax, ay, az = imu.accel_flu_mss
        b = self.fc.last_baro
        temp = b.temperature_c if b is not None else 25.0
        hz = int(self.loop_rate_hz)
        # FRD; an accelerometer at rest reads (0, 0, −g) in FRD
        self.writer.write(IMU, t, 0, gx, -gy, -gz, ax, -ay, -az, 0, 0, temp, 1, 1, hz, hz)

    def _write_gps(self, t: int, g: Any) -> None:
        lat, lon, alt = self.to_global(g.pos_nwu_m)
        vn, vw, vu = g.vel_nwu_ms
        speed = math.hypot(vn, vw)
        course = math.degrees(math.atan2(-vw, vn)) % 360.0 if speed > 0.2 else 0.0
        gps_s = self.boot_epoch_s + g.t_s - GPS_EPOCH_UNIX_S + GPS_LEAP_S
        week = int(gps_s // 604800)
        ms = int((gps_s - week * 604800) * 1000.0)
        self.writer.write(GPS, t, 0, int(g.fix_type), ms, week, int(g.num_sats) & 0xFF,
                          _clamp16(g.eph_m * 100.0), int(round(lat * 1e7)),
                          int(round(lon * 1e7)), _clamp32(alt * 100.0), speed, course,
                          -vu, 0.0, 1)


def _clamp16(x: float) -> int:
    if not x == x:  # NaN
        return 0
    return max(-32768, min(32767, int(round(x))))


def _clamp32(x: float) -> int:
    if not x == x:
        return 0
    return max(-2**31, min(2**31 - 1, int(round(x))))
