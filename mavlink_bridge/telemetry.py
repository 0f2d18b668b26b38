"""Outgoing telemetry: one small builder per MAVLink message, in a registry with its
default rate and its legacy stream group (like PX4's streams / ArduPilot's SRx groups).

Each builder turns one :class:`~mavquad.flightcore.types.Telemetry` snapshot (plus the bridge's
:class:`TelemetryContext`: the clock, the geodetic origin, the last sensor samples) into
one message object; it does no I/O. :class:`StreamSchedule` keeps, per link, each
stream's interval and next due time (``next_due += interval``, so rates hold on average
whatever the loop rate) and the earliest due time of all, so that a tick with nothing due
costs one comparison.

Default rates [Hz] (chosen near what QGroundControl asks of ArduCopter, so a script that
never asks for streams sees what a ground station would; any client changes them with
SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM or asks once with REQUEST_MESSAGE):

=========================  ======  =======================
message                    Hz      REQUEST_DATA_STREAM group
=========================  ======  =======================
HEARTBEAT                  1       (none: always on)
SYS_STATUS                 2       EXTENDED_STATUS
GPS_RAW_INT                2       EXTENDED_STATUS
MISSION_CURRENT            1       EXTENDED_STATUS
POSITION_TARGET_LOCAL_NED  2       EXTENDED_STATUS
FENCE_STATUS               2       EXTENDED_STATUS (only while FENCE_ENABLE = 1)
SCALED_IMU                 2       RAW_SENSORS
SCALED_PRESSURE            2       RAW_SENSORS
HIGHRES_IMU                0 (off) RAW_SENSORS
SERVO_OUTPUT_RAW           2       RC_CHANNELS
GLOBAL_POSITION_INT        4       POSITION
LOCAL_POSITION_NED         4       POSITION
ATTITUDE                   10      EXTRA1
ATTITUDE_QUATERNION        4       EXTRA1
ATTITUDE_TARGET            2       EXTRA1
VFR_HUD                    4       EXTRA2
SYSTEM_TIME                1       EXTRA3
EXTENDED_SYS_STATE         1       EXTRA3
BATTERY_STATUS             1       EXTRA3
EKF_STATUS_REPORT          1       EXTRA3 (as ArduCopter; mavquad.mavlink_bridge.ekf_status)
HOME_POSITION              0 (off) (sent when home changes and on request)
=========================  ======  =======================

Units and conventions on the wire (SPEC §2, converted in :mod:`mavquad.mavlink_bridge.frames`):
NED/FRD, angles in rad (ATTITUDE) or cdeg (GLOBAL_POSITION_INT.hdg, 0..35999), headings
clockwise from north; GLOBAL_POSITION_INT altitudes in mm (``alt`` above mean sea level,
``relative_alt`` above home) and velocities in cm/s; SCALED_IMU in mG, mrad/s, mgauss.

SERVO_OUTPUT_RAW: servo1..4 are the motors M1 front, M2 right, M3 rear, M4 left (the
thesis's '+' frame, M1/M3 spinning one way and M2/M4 the other), as PWM
1000 + 1000·Ω_cmd/Ω_max [µs]; servo5..8 are 0 (unused).

Battery (the flight controller's monitor, mavquad.flightcore.battery): SYS_STATUS carries
voltage_battery [mV], current_battery [cA], battery_remaining [%] and the
MAV_SYS_STATUS_SENSOR_BATTERY bit (present and enabled; healthy while a reading has come and
no battery failsafe has triggered, as ArduPilot). BATTERY_STATUS goes in the EXTRA3 group, as
ArduCopter's GCS_Mavlink.cpp has it, at 1 Hz: voltages[0] is the whole pack (the monitor
measures no cells; ArduPilot's GCS_Common.cpp fills it so for an analog monitor), the rest
UINT16_MAX; current_consumed [mAh], energy_consumed −1, battery_remaining [%],
time_remaining [s], charge_state OK / LOW / CRITICAL. With a battery failsafe triggered the
HEARTBEAT's system_status is MAV_STATE_CRITICAL (ArduCopter's vehicle_system_status: any
failsafe), armed or not, until reboot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.fence import TYPE_ALT_MAX, TYPE_CIRCLE, TYPE_POLYGON
from mavquad.flightcore.types import XyMode
from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge.ekf_status import build_ekf_status_report

if TYPE_CHECKING:
    from mavquad.flightcore.types import Telemetry

Message = Any
"""A pymavlink message object (``mavlink.MAVLink_*_message``)."""

GRAVITY_MSS = 9.80665
"""Standard gravity, for mG [m/s²]."""

UINT16_MAX = 65535
INT16_MAX = 32767

# SYS_STATUS bits this vehicle has
SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
_CONTROL_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)

GUIDED_FLAG_MODES = frozenset({"AUTO", "GUIDED", "LOITER", "RTL", "BRAKE"})
"""Modes in which ArduCopter's heartbeat sets MAV_MODE_FLAG_GUIDED_ENABLED."""


@dataclass(slots=True)
class TelemetryContext:
    """What builders need beside the snapshot; owned and updated by the bridge."""

    fc: Any
    """The FlightController (for its model's Ω_max and thrust, and pre-arm checks)."""
    origin: frames.GeoOrigin
    boot_epoch_us: int
    """UNIX time of the emulator's boot [µs]; SYSTEM_TIME = this + clock."""
    now_s: float = 0.0
    """Simulated time of the message being built [s since boot]."""
    errors_comm: int = 0
    """Garbage bursts seen on all links (SYS_STATUS.errors_comm)."""
    mission_count: int = 0
    """Items in the flight core's mission (without the home item 0)."""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def time_boot_ms(self) -> int:
        return int(self.now_s * 1000.0) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.now_s * 1e6)


# --------------------------------------------------------------------------- helpers


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    i = int(round(v))
    return lo if i < lo else hi if i > hi else i


def _i16(v: float) -> int:
    return _clamp_int(v, -32768, 32767)


def base_mode(tel: Telemetry) -> int:
    """HEARTBEAT.base_mode as ArduCopter sets it."""
    m = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
         | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if tel.mode in GUIDED_FLAG_MODES:
        m |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if tel.armed:
        m |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return m


def landed_state(ctx: TelemetryContext, tel: Telemetry) -> int:
    """MAV_LANDED_STATE from the snapshot."""
    if tel.landed:
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    if tel.mode == "LAND" or (tel.mode == "RTL" and tel.estimate.vel_nwu_ms[2] < -0.2):
        return mavlink.MAV_LANDED_STATE_LANDING
    if tel.taking_off:
        return mavlink.MAV_LANDED_STATE_TAKEOFF
    return mavlink.MAV_LANDED_STATE_IN_AIR


def prearm_ok(ctx: TelemetryContext, tel: Telemetry) -> bool:
    """Pre-arm checks pass (or the vehicle is armed, as ArduPilot reports it)."""
    return tel.armed or tel.prearm_failure == ""


def max_thrust_n(ctx: TelemetryContext) -> float:
    try:
        return float(ctx.fc.model.max_thrust_n)
    except AttributeError:
        return 1.0


def omega_max_rads(ctx: TelemetryContext) -> float:
    try:
        return float(ctx.fc.model.omega_max_rads)
    except AttributeError:
        return 1.0


# --------------------------------------------------------------------------- builders


def fence_bits(ctx: TelemetryContext) -> tuple[bool, bool, bool]:
    """MAV_SYS_STATUS_GEOFENCE (present, enabled, healthy) as ArduPilot's
    GCS_MAVLINK::update_sensor_status_flags and AC_Fence::sys_status_* set them: present
    when a configured fence type exists, enabled when also FENCE_ENABLE and an action
    other than report-only, unhealthy only while an enabled fence is breached (MAVProxy
    says "fence breach" when the health bit clears)."""
    fc = ctx.fc
    fence = getattr(fc, "fence", None)
    if fence is None:
        return False, False, True
    cfg = fc.fence_config()
    present = fence.present(cfg) != 0
    enabled = present and cfg.enabled and cfg.action != 0
    failed = present and cfg.enabled and fence.breaches != 0
    return present, enabled, not failed


def fence_breached(ctx: TelemetryContext) -> bool:
    fence = getattr(ctx.fc, "fence", None)
    return fence is not None and fence.breaches != 0


def build_heartbeat(ctx: TelemetryContext, tel: Telemetry) -> Message:
    status = mavlink.MAV_STATE_ACTIVE if tel.armed else mavlink.MAV_STATE_STANDBY
    fs = getattr(ctx.fc, "failsafes", None)
    if (tel.armed and fence_breached(ctx) or fs is not None and fs.active
            or tel.battery is not None and tel.battery.failsafe or _ekf_failsafe(ctx)):
        status = mavlink.MAV_STATE_CRITICAL  # ArduCopter: any failsafe triggered
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode(tel),
        int(tel.mode_number) & 0xFFFFFFFF, status, 3)


def _ekf_failsafe(ctx: TelemetryContext) -> bool:
    """The EKF failsafe (flightcore/ekf_check.py) is in force."""
    ekf = getattr(ctx.fc, "ekf_check", None)
    return bool(ekf is not None and ekf.failsafe)


def build_sys_status(ctx: TelemetryContext, tel: Telemetry) -> Message:
    h = tel.sensors_healthy
    est = tel.estimate
    health = _CONTROL_BITS if not tel.failsafe_reason else 0
    if h.get("gyro", est.attitude_ok):
        health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    if h.get("accel", est.attitude_ok):
        health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    if h.get("mag", est.attitude_ok):
        health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    if h.get("baro", est.altitude_ok):
        health |= mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    if h.get("gps", est.position_ok):
        health |= mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if est.attitude_ok and not _ekf_failsafe(ctx):  # ArduPilot: AHRS unhealthy in the
        health |= mavlink.MAV_SYS_STATUS_AHRS       # EKF failsafe
    if prearm_ok(ctx, tel):
        health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    present, enabled = SENSORS_PRESENT, SENSORS_PRESENT
    f_present, f_enabled, f_healthy = fence_bits(ctx)
    if f_present:
        present |= mavlink.MAV_SYS_STATUS_GEOFENCE
    if f_enabled:
        enabled |= mavlink.MAV_SYS_STATUS_GEOFENCE
    if f_healthy:
        health |= mavlink.MAV_SYS_STATUS_GEOFENCE
    # RC receiver: present once a pilot (MANUAL_CONTROL, RC override) has been heard,
    # unhealthy in the radio failsafe, as ArduPilot
    fs = getattr(ctx.fc, "failsafes", None)
    if fs is not None and (fs.pilot.ever or fs.radio_failsafe):
        present |= mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        enabled |= mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        if not fs.radio_failsafe:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    b = tel.battery
    if b is None:
        mv, ca, pct = UINT16_MAX, -1, -1
    else:
        mv = _clamp_int(b.voltage_v * 1000.0, 0, UINT16_MAX - 1)
        ca = _i16(b.current_a * 100.0)
        pct = b.remaining_pct
        if not b.failsafe:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    return mavlink.MAVLink_sys_status_message(
        present, enabled, health, 0, mv, ca, pct, 0,
        min(ctx.errors_comm, UINT16_MAX), 0, 0, 0, 0)


_CHARGE_STATE = (mavlink.MAV_BATTERY_CHARGE_STATE_OK, mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                 mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL)


def build_battery_status(ctx: TelemetryContext, tel: Telemetry) -> Message | None:
    """BATTERY_STATUS of battery 0 (None before the monitor's first reading)."""
    b = tel.battery
    if b is None:
        return None
    volts = [UINT16_MAX] * 10
    volts[0] = _clamp_int(b.voltage_v * 1000.0, 0, UINT16_MAX - 1)
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, volts,
        _i16(b.current_a * 100.0), _clamp_int(b.consumed_mah, 0, 2**31 - 1), -1,
        b.remaining_pct, max(0, b.time_remaining_s), _CHARGE_STATE[min(b.failsafe, 2)],
        [0, 0, 0, 0], 0, 0)


def build_attitude(ctx: TelemetryContext, tel: Telemetry) -> Message:
    est = tel.estimate
    roll, pitch, yaw = frames.mav_euler_from_thesis(est.euler_rad)
    p, q, r = frames.frd_from_flu(est.body_rate_flu_rads)
    return mavlink.MAVLink_attitude_message(ctx.time_boot_ms, roll, pitch, yaw, p, q, r)


def build_attitude_quaternion(ctx: TelemetryContext, tel: Telemetry) -> Message:
    est = tel.estimate
    w, x, y, z = frames.mav_quat_from_thesis(est.euler_rad)
    p, q, r = frames.frd_from_flu(est.body_rate_flu_rads)
    return mavlink.MAVLink_attitude_quaternion_message(ctx.time_boot_ms, w, x, y, z, p, q, r,
                                                       (0.0, 0.0, 0.0, 0.0))


def build_local_position_ned(ctx: TelemetryContext, tel: Telemetry) -> Message:
    est = tel.estimate
    x, y, z = frames.ned_from_nwu(est.pos_nwu_m)
    vx, vy, vz = frames.ned_from_nwu(est.vel_nwu_ms)
    return mavlink.MAVLink_local_position_ned_message(ctx.time_boot_ms, x, y, z, vx, vy, vz)


def build_global_position_int(ctx: TelemetryContext, tel: Telemetry) -> Message:
    est = tel.estimate
    lat, lon, alt_mm = ctx.origin.global_int_from_nwu(est.pos_nwu_m)
    rel_mm = (est.pos_nwu_m[2] - tel.home_nwu_m[2]) * 1000.0
    vn, ve, vd = frames.ned_from_nwu(est.vel_nwu_ms)
    hdg = int(round(frames.heading_deg_from_thesis(est.euler_rad[2]) * 100.0)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        ctx.time_boot_ms, lat, lon, alt_mm, _clamp_int(rel_mm, -2**31, 2**31 - 1),
        _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), hdg)


GPS_STALE_S = 1.0
"""A GPS sample older than this is not reported as raw GPS [s] (see build_gps_raw_int)."""


def build_gps_raw_int(ctx: TelemetryContext, tel: Telemetry) -> Message:
    """The newest GPS fix as the receiver gave it (stamped with its measurement time).
    No fix yet: fix type NO_GPS; none for GPS_STALE_S: the last one, marked NO_FIX."""
    g = tel.gps
    if g is None:
        return mavlink.MAVLink_gps_raw_int_message(
            ctx.time_usec, mavlink.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, UINT16_MAX, UINT16_MAX,
            UINT16_MAX, UINT16_MAX, 0)
    fix_type = int(g.fix_type)
    if ctx.now_s - g.t_s > GPS_STALE_S:
        fix_type = mavlink.GPS_FIX_TYPE_NO_FIX
    lat, lon, alt_mm = ctx.origin.global_int_from_nwu(g.pos_nwu_m)
    vn, ve, _ = frames.ned_from_nwu(g.vel_nwu_ms)
    speed = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000 \
        if speed > 0.2 else UINT16_MAX
    return mavlink.MAVLink_gps_raw_int_message(
        int(g.t_s * 1e6), fix_type, lat, lon, alt_mm,
        _clamp_int(g.eph_m * 100.0, 0, UINT16_MAX - 1),
        _clamp_int(g.epv_m * 100.0, 0, UINT16_MAX - 1),
        _clamp_int(speed * 100.0, 0, UINT16_MAX - 1), cog, int(g.num_sats) & 0xFF,
        alt_mm, _clamp_int(g.eph_m * 1000.0, 0, 2**31 - 1),
        _clamp_int(g.epv_m * 1000.0, 0, 2**31 - 1), 0, 0, 0)


def build_vfr_hud(ctx: TelemetryContext, tel: Telemetry) -> Message:
    est = tel.estimate
    vx, vy, vz = est.vel_nwu_ms
    speed = math.hypot(vx, vy)
    heading = int(round(frames.heading_deg_from_thesis(est.euler_rad[2]))) % 360
    throttle = 0
    if tel.armed:
        throttle = _clamp_int(100.0 * tel.effort.u1_n / max_thrust_n(ctx), 0, 100)
    return mavlink.MAVLink_vfr_hud_message(speed, speed, heading, throttle,
                                           ctx.origin.alt_m + est.pos_nwu_m[2], vz)


def build_scaled_imu(ctx: TelemetryContext, tel: Telemetry) -> Message | None:
    imu = tel.imu
    if imu is None:
        return None
    ax, ay, az = frames.frd_from_flu(imu.accel_flu_mss)
    gx, gy, gz = frames.frd_from_flu(imu.gyro_flu_rads)
    k = 1000.0 / GRAVITY_MSS
    mx = my = mz = 0.0
    if tel.mag is not None:
        mx, my, mz = frames.frd_from_flu(tel.mag.field_flu_gauss)
    return mavlink.MAVLink_scaled_imu_message(
        ctx.time_boot_ms, _i16(ax * k), _i16(ay * k), _i16(az * k),
        _i16(gx * 1000.0), _i16(gy * 1000.0), _i16(gz * 1000.0),
        _i16(mx * 1000.0), _i16(my * 1000.0), _i16(mz * 1000.0), 0)


def build_highres_imu(ctx: TelemetryContext, tel: Telemetry) -> Message | None:
    imu = tel.imu
    if imu is None:
        return None
    ax, ay, az = frames.frd_from_flu(imu.accel_flu_mss)
    gx, gy, gz = frames.frd_from_flu(imu.gyro_flu_rads)
    updated = 0x3F
    mx = my = mz = 0.0
    if tel.mag is not None:
        mx, my, mz = frames.frd_from_flu(tel.mag.field_flu_gauss)
        updated |= 0x1C0
    press = alt = temp = 0.0
    if tel.baro is not None:
        b = tel.baro
        press, alt, temp = b.pressure_pa / 100.0, ctx.origin.alt_m + b.alt_m, b.temperature_c
        updated |= 0x200 | 0x800 | 0x1000
    return mavlink.MAVLink_highres_imu_message(
        ctx.time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, press, 0.0, alt, temp, updated, 0)


def build_scaled_pressure(ctx: TelemetryContext, tel: Telemetry) -> Message | None:
    b = tel.baro
    if b is None:
        return None
    return mavlink.MAVLink_scaled_pressure_message(
        ctx.time_boot_ms, b.pressure_pa / 100.0, 0.0,
        _i16(b.temperature_c * 100.0), 0)


def build_servo_output_raw(ctx: TelemetryContext, tel: Telemetry) -> Message:
    wmax = omega_max_rads(ctx)
    pwm = [_clamp_int(1000.0 + 1000.0 * w / wmax, 1000, 2000) if tel.armed else 1000
           for w in tel.mixer.omega_cmd_rads]
    return mavlink.MAVLink_servo_output_raw_message(
        ctx.time_usec & 0xFFFFFFFF, 0, pwm[0], pwm[1], pwm[2], pwm[3], 0, 0, 0, 0)


def build_extended_sys_state(ctx: TelemetryContext, tel: Telemetry) -> Message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC,
                                                      landed_state(ctx, tel))


def build_attitude_target(ctx: TelemetryContext, tel: Telemetry) -> Message:
    e = tel.effort
    w, x, y, z = frames.mav_quat_from_thesis((e.roll_sp_rad, e.pitch_sp_rad, e.yaw_sp_rad))
    thrust = max(0.0, min(1.0, e.u1_n / max_thrust_n(ctx)))
    ref = tel.reference
    if ref.xy_mode == XyMode.RATE:  # the body-rate loop's target (FRD), no attitude
        p, q, r = frames.frd_from_flu(ref.body_rate_flu_rads)
        return mavlink.MAVLink_attitude_target_message(
            ctx.time_boot_ms, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, (w, x, y, z),
            p, q, r, thrust)
    mask = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
    yaw_rate = -ref.yaw_rate_rads
    return mavlink.MAVLink_attitude_target_message(ctx.time_boot_ms, mask, (w, x, y, z),
                                                   0.0, 0.0, yaw_rate, thrust)


def build_position_target_local_ned(ctx: TelemetryContext, tel: Telemetry) -> Message:
    from mavquad.flightcore.types import XyMode, ZMode

    r = tel.reference
    x, y, z = frames.ned_from_nwu(r.pos_nwu_m)
    vx, vy, vz = frames.ned_from_nwu(r.vel_nwu_ms)
    ax, ay, az = frames.ned_from_nwu(r.acc_nwu_mss)
    mask = 0
    if r.xy_mode != XyMode.POSITION:
        mask |= 0b011011011  # x, y position, velocity, acceleration ignored
    if r.z_mode != ZMode.POSITION:
        mask |= 0b100100100  # z position, velocity, acceleration ignored
    return mavlink.MAVLink_position_target_local_ned_message(
        ctx.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, ax, ay, az,
        frames.mav_yaw_from_thesis(r.yaw_rad), -r.yaw_rate_rads)


def build_system_time(ctx: TelemetryContext, tel: Telemetry) -> Message:
    return mavlink.MAVLink_system_time_message(ctx.boot_epoch_us + ctx.time_usec,
                                               ctx.time_boot_ms)


def build_mission_current(ctx: TelemetryContext, tel: Telemetry) -> Message:
    n = ctx.mission_count
    if n == 0:
        return mavlink.MAVLink_mission_current_message(0, UINT16_MAX,
                                                       mavlink.MISSION_STATE_NO_MISSION, 0)
    seq = min(int(tel.mission_seq), n) + 1
    auto = tel.mode == "AUTO"
    if tel.mission_seq >= n:
        state = mavlink.MISSION_STATE_COMPLETE
        seq = n
    elif auto:
        state = mavlink.MISSION_STATE_ACTIVE
    elif tel.mission_seq > 0:
        state = mavlink.MISSION_STATE_PAUSED
    else:
        state = mavlink.MISSION_STATE_NOT_STARTED
    return mavlink.MAVLink_mission_current_message(seq, n, state, 1 if auto else 0)


def build_fence_status(ctx: TelemetryContext, tel: Telemetry) -> Message | None:
    """FENCE_STATUS as ArduPilot's GCS_MAVLINK::send_fence_status: only while the fence
    is enabled; breach_type MAXALT or BOUNDARY (circle, polygon), breach_time in ms since
    boot, breach_mitigation NONE (ArduCopter's fence does not limit velocity)."""
    fence = getattr(ctx.fc, "fence", None)
    if fence is None or not ctx.fc.fence_config().enabled:
        return None
    b = fence.breaches
    kind = mavlink.FENCE_BREACH_NONE
    if b & TYPE_ALT_MAX:
        kind = mavlink.FENCE_BREACH_MAXALT
    if b & (TYPE_CIRCLE | TYPE_POLYGON):
        kind = mavlink.FENCE_BREACH_BOUNDARY
    return mavlink.MAVLink_fence_status_message(
        1 if fence.breaches else 0, min(fence.breach_count, 0xFFFF), kind,
        int(fence.breach_time_s * 1000.0) & 0xFFFFFFFF, mavlink.FENCE_MITIGATE_NONE)


def build_home_position(ctx: TelemetryContext, tel: Telemetry) -> Message:
    h = tel.home_nwu_m
    lat, lon, alt_mm = ctx.origin.global_int_from_nwu(h)
    x, y, z = frames.ned_from_nwu(h)
    return mavlink.MAVLink_home_position_message(lat, lon, alt_mm, x, y, z,
                                                 (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                                 ctx.time_usec)


# --------------------------------------------------------------------------- registry


Builder = Callable[[TelemetryContext, "Telemetry"], Message | None]


@dataclass(frozen=True, slots=True)
class StreamDef:
    msg_id: int
    name: str
    default_hz: float
    """0 = off unless asked for."""
    group: int | None
    """MAV_DATA_STREAM group for REQUEST_DATA_STREAM (None: not in any group)."""
    build: Builder


_M = mavlink
_DS = (_M.MAV_DATA_STREAM_RAW_SENSORS, _M.MAV_DATA_STREAM_EXTENDED_STATUS,
       _M.MAV_DATA_STREAM_RC_CHANNELS, _M.MAV_DATA_STREAM_POSITION, _M.MAV_DATA_STREAM_EXTRA1,
       _M.MAV_DATA_STREAM_EXTRA2, _M.MAV_DATA_STREAM_EXTRA3)

STREAMS: tuple[StreamDef, ...] = (
    StreamDef(_M.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", 1.0, None, build_heartbeat),
    StreamDef(_M.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", 2.0,
              _M.MAV_DATA_STREAM_EXTENDED_STATUS, build_sys_status),
    StreamDef(_M.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT", 2.0,
              _M.MAV_DATA_STREAM_EXTENDED_STATUS, build_gps_raw_int),
    StreamDef(_M.MAVLINK_MSG_ID_MISSION_CURRENT, "MISSION_CURRENT", 1.0,
              _M.MAV_DATA_STREAM_EXTENDED_STATUS, build_mission_current),
    StreamDef(_M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, "POSITION_TARGET_LOCAL_NED", 2.0,
              _M.MAV_DATA_STREAM_EXTENDED_STATUS, build_position_target_local_ned),
    StreamDef(_M.MAVLINK_MSG_ID_FENCE_STATUS, "FENCE_STATUS", 2.0,
              _M.MAV_DATA_STREAM_EXTENDED_STATUS, build_fence_status),
    StreamDef(_M.MAVLINK_MSG_ID_SCALED_IMU, "SCALED_IMU", 2.0,
              _M.MAV_DATA_STREAM_RAW_SENSORS, build_scaled_imu),
    StreamDef(_M.MAVLINK_MSG_ID_SCALED_PRESSURE, "SCALED_PRESSURE", 2.0,
              _M.MAV_DATA_STREAM_RAW_SENSORS, build_scaled_pressure),
    StreamDef(_M.MAVLINK_MSG_ID_HIGHRES_IMU, "HIGHRES_IMU", 0.0,
              _M.MAV_DATA_STREAM_RAW_SENSORS, build_highres_imu),
    StreamDef(_M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, "SERVO_OUTPUT_RAW", 2.0,
              _M.MAV_DATA_STREAM_RC_CHANNELS, build_servo_output_raw),
    StreamDef(_M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "GLOBAL_POSITION_INT", 4.0,
              _M.MAV_DATA_STREAM_POSITION, build_global_position_int),
    StreamDef(_M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", 4.0,
              _M.MAV_DATA_STREAM_POSITION, build_local_position_ned),
    StreamDef(_M.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", 10.0,
              _M.MAV_DATA_STREAM_EXTRA1, build_attitude),
    StreamDef(_M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", 4.0,
              _M.MAV_DATA_STREAM_EXTRA1, build_attitude_quaternion),
    StreamDef(_M.MAVLINK_MSG_ID_ATTITUDE_TARGET, "ATTITUDE_TARGET", 2.0,
              _M.MAV_DATA_STREAM_EXTRA1, build_attitude_target),
    StreamDef(_M.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD", 4.0,
              _M.MAV_DATA_STREAM_EXTRA2, build_vfr_hud),
    StreamDef(_M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME", 1.0,
              _M.MAV_DATA_STREAM_EXTRA3, build_system_time),
    StreamDef(_M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE", 1.0,
              _M.MAV_DATA_STREAM_EXTRA3, build_extended_sys_state),
    StreamDef(_M.MAVLINK_MSG_ID_BATTERY_STATUS, "BATTERY_STATUS", 1.0,
              _M.MAV_DATA_STREAM_EXTRA3, build_battery_status),
    StreamDef(_M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, "EKF_STATUS_REPORT", 1.0,
              _M.MAV_DATA_STREAM_EXTRA3, build_ekf_status_report),
    StreamDef(_M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION", 0.0, None,
              build_home_position),
)

STREAM_BY_ID: MappingProxyType[int, StreamDef] = MappingProxyType(
    {s.msg_id: s for s in STREAMS})

STREAM_GROUPS: MappingProxyType[int, tuple[int, ...]] = MappingProxyType({
    g: tuple(s.msg_id for s in STREAMS if s.group == g) for g in _DS
} | {_M.MAV_DATA_STREAM_ALL: tuple(s.msg_id for s in STREAMS if s.group is not None)})
"""REQUEST_DATA_STREAM group → message ids (ALL = every grouped message)."""

MIN_INTERVAL_S = 0.001
"""Fastest stream interval accepted [s] (1 kHz; in practice capped by the loop rate)."""

_EPS_S = 1e-9


class StreamSchedule:
    """Per-link stream intervals and due times, on the simulated clock."""

    __slots__ = ("interval_s", "next_s", "next_due")

    def __init__(self, now_s: float) -> None:
        self.interval_s: dict[int, float] = {}
        """msg id → interval [s] (streams that are on)."""
        self.next_s: dict[int, float] = {}
        for s in STREAMS:
            if s.default_hz > 0.0:
                self.interval_s[s.msg_id] = 1.0 / s.default_hz
                self.next_s[s.msg_id] = now_s
        self.next_due = now_s
        """Earliest due time of all streams [s] (inf when none is on)."""

    def set_rate(self, msg_id: int, hz: float | None, now_s: float) -> None:
        """Stream ``msg_id`` at ``hz`` (0: off; None: back to its default)."""
        if hz is None:
            d = STREAM_BY_ID.get(msg_id)
            hz = d.default_hz if d is not None else 0.0
        if hz <= 0.0 or not math.isfinite(hz):
            self.interval_s.pop(msg_id, None)
            self.next_s.pop(msg_id, None)
        else:
            interval = max(1.0 / hz, MIN_INTERVAL_S)
            old = self.interval_s.get(msg_id)
            self.interval_s[msg_id] = interval
            if old is None or self.next_s.get(msg_id, math.inf) > now_s + interval:
                self.next_s[msg_id] = now_s
        self._recompute()

    def rate_hz(self, msg_id: int) -> float:
        """The rate now in force [Hz] (0 = off)."""
        i = self.interval_s.get(msg_id)
        return 0.0 if i is None else 1.0 / i

    def pop_due(self, now_s: float) -> list[int]:
        """The streams due at ``now_s``; each moves on by one interval (or, if it fell a
        whole interval behind, to ``now_s`` + interval)."""
        t = now_s + _EPS_S
        due = []
        nxt = self.next_s
        for mid, when in nxt.items():
            if when <= t:
                due.append(mid)
                i = self.interval_s[mid]
                when += i
                if when <= t:
                    when = now_s + i
                nxt[mid] = when
        self._recompute()
        return due

    def _recompute(self) -> None:
        self.next_due = min(self.next_s.values(), default=math.inf)
