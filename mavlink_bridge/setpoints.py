"""Setpoint messages → FlightController calls (no ACK exists for these: a refusal is
returned as a reason, which the bridge reports in a rate-limited STATUSTEXT and a log line).

SET_ATTITUDE_TARGET
    Quaternion NED→FRD → thesis (φ, ϑ, ψ); body yaw rate r → thesis −r (a yaw rate given
    overrides the quaternion's yaw, as in ArduCopter); thrust 0..1, in GUIDED a climb rate
    (0.5 holds altitude) unless GUID_OPTIONS bit 3 makes it thrust, as ArduCopter;
    type_mask bits: 1/2/4 body roll/pitch/yaw rate ignored, 64 throttle ignored
    (→ altitude held), 128 attitude ignored. With the attitude ignored and all three body
    rates given (FRD, rad/s: what MAVSDK's offboard ``set_attitude_rate`` sends) the
    body-rate loop flies them (GUIDED); with the attitude ignored and roll and pitch rates
    ignored (or zero) the vehicle is held level and only the yaw rate is flown. Bit 32
    (thrust_body) is refused.
SET_POSITION_TARGET_LOCAL_NED
    Frames LOCAL_NED (from the local origin), LOCAL_OFFSET_NED (from the present
    position), BODY_NED / BODY_OFFSET_NED / BODY_FRD (from the present position, x forward
    and y right along the heading; velocities rotated likewise; yaw relative to the
    heading, as ArduCopter). type_mask bits 1/2/4 position, 8/16/32 velocity, 64/128/256
    acceleration (not flown: the reference shaper makes its own), 1024 yaw, 2048 yaw rate;
    the three bits of position (and of velocity) must agree. MAVSDK's 0x9F8 is
    position + yaw.
SET_POSITION_TARGET_GLOBAL_INT
    GLOBAL_INT (altitude above mean sea level), GLOBAL_RELATIVE_ALT_INT (above home),
    GLOBAL_TERRAIN_ALT_INT (no terrain model: treated as above home), and the float-frame
    numbers of the same three. Velocities NED.
MANUAL_CONTROL
    x pitch (forward +), y roll (right +), z throttle 0..1000, r yaw (clockwise +, as
    ArduPilot reads it), each in −1000..1000; INT16_MAX marks an axis invalid (it keeps
    its last value).
RC_CHANNELS_OVERRIDE
    The channels RCMAP_ROLL, RCMAP_PITCH, RCMAP_THROTTLE, RCMAP_YAW name (1..8; by
    default chan1 roll, chan2 pitch (low PWM = forward, ArduCopter's default), chan3
    throttle, chan4 yaw), scaled by that channel's RCn_MIN/TRIM/MAX/REVERSED (by default
    1000/1500/2000, not reversed); PWM 800..2200 accepted and clamped to MIN..MAX; 0 and
    UINT16_MAX leave a stick as it was.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.setup_params import stick_from_pwm
from mavquad.mavlink_bridge import frames

M = mavlink

# SET_POSITION_TARGET type_mask bits
POS_BITS = 0b111
VEL_BITS = 0b111000
ACC_BITS = 0b111000000
FORCE_BIT = 512
YAW_BIT = 1024
YAW_RATE_BIT = 2048
KNOWN_POS_MASK = 0xFFF | 0x1000 | 0x2000 | 0x4000 | 0x8000
"""All 16 bits (PX4's takeoff/land/loiter/idle bits are accepted and ignored)."""

LOCAL_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED,
                          M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED,
                          M.MAV_FRAME_BODY_FRD})
BODY_FRAMES = frozenset({M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED,
                         M.MAV_FRAME_BODY_FRD})
GLOBAL_AMSL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT})
GLOBAL_REL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                               M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                               M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

MAX_LOCAL_M = 1.0e6
"""Largest local coordinate accepted [m]."""
MAX_SPEED_MS = 100.0
MAX_YAW_RATE_RADS = 20.0
MAX_BODY_RATE_RADS = 100.0
"""Largest body rate accepted from the wire [rad/s] (the flight core refuses what is
beyond its SUP_RATE_MAX, with the reason)."""
QUAT_NORM_TOL = 0.1


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


class Setpoints:
    """Translates setpoint messages for one flight controller."""

    def __init__(self, fc: Any, origin: frames.GeoOrigin) -> None:
        self.fc = fc
        self.origin = origin
        # last stick values sent (roll, pitch, yaw in [−1, 1], throttle in [0, 1])
        self.sticks = [0.0, 0.0, 0.0, 0.5]

    # ------------------------------------------------------------------ helpers
    def _estimate(self) -> Any:
        return self.fc.telemetry().estimate

    @staticmethod
    def _result(r: Any) -> str:
        return "" if r.ok else (r.reason or "refused")

    # ------------------------------------------------------------------ attitude
    def set_attitude_target(self, m: Any) -> str:
        """SET_ATTITUDE_TARGET → fc.set_attitude_target; returns "" or why refused."""
        mask = int(m.type_mask)
        if mask & ~0xE7 or mask & 0x20:
            return f"SET_ATTITUDE_TARGET: unsupported type_mask 0x{mask:x}"
        q = tuple(float(v) for v in m.q)
        rates = (float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate))
        thrust = float(m.thrust)
        ign_roll = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE)
        ign_pitch = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        ign_yawrate = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        ign_thrust = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        ign_att = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        if ign_att and not (ign_roll or ign_pitch or ign_yawrate):
            return self._body_rates(rates, None if ign_thrust else thrust)
        yaw_rate: float | None = None
        if not ign_yawrate:
            if not math.isfinite(rates[2]) or abs(rates[2]) > MAX_YAW_RATE_RADS:
                return "SET_ATTITUDE_TARGET: bad yaw rate"
            yaw_rate = -rates[2]
        if ign_att:
            for ignored, v in ((ign_roll, rates[0]), (ign_pitch, rates[1])):
                if not ignored and (not math.isfinite(v) or abs(v) > 1e-6):
                    return "SET_ATTITUDE_TARGET: body roll/pitch rates unsupported"
            phi = theta = 0.0
            psi: float | None = None
        else:
            if not _finite(*q):
                return "SET_ATTITUDE_TARGET: non-finite quaternion"
            n = math.sqrt(sum(v * v for v in q))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                return f"SET_ATTITUDE_TARGET: quaternion norm {n:.2f} not 1"
            qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            roll, pitch, yaw = frames.euler_from_quat(qn)
            phi, theta, psi = frames.thesis_euler_from_mav(roll, pitch, yaw)
            if yaw_rate is not None and abs(yaw_rate) > 0.0:
                psi = None
        thrust_frac: float | None = None
        if not ign_thrust:
            if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
                return "SET_ATTITUDE_TARGET: thrust outside [0, 1]"
            thrust_frac = thrust
        r = self.fc.set_attitude_target(phi, theta, psi, yaw_rate, thrust_frac)
        return self._result(r)

    def _body_rates(self, rates_frd: tuple[float, float, float], thrust: float | None) -> str:
        """SET_ATTITUDE_TARGET body rates (attitude ignored) → fc.set_rate_target."""
        if not _finite(*rates_frd) or max(abs(v) for v in rates_frd) > MAX_BODY_RATE_RADS:
            return "SET_ATTITUDE_TARGET: bad body rates"
        if thrust is not None and (not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0):
            return "SET_ATTITUDE_TARGET: thrust outside [0, 1]"
        r = self.fc.set_rate_target(frames.flu_from_frd(rates_frd), thrust)
        return self._result(r)

    # ------------------------------------------------------------------ position
    def _apply_position_target(
        self,
        mask: int,
        pos_nwu: tuple[float, float, float] | None,
        vel_nwu: tuple[float, float, float] | None,
        yaw_psi: float | None,
        yaw_rate_psi: float | None,
    ) -> str:
        if pos_nwu is None and vel_nwu is None and yaw_psi is None and yaw_rate_psi is None:
            return "position target: type_mask ignores everything"
        r = self.fc.set_guided_target(pos_nwu_m=pos_nwu, vel_nwu_ms=vel_nwu, yaw_rad=yaw_psi,
                                      yaw_rate_rads=yaw_rate_psi)
        return self._result(r)

    @staticmethod
    def _check_mask(mask: int, name: str) -> str:
        if mask & ~KNOWN_POS_MASK:
            return f"{name}: unknown type_mask bits 0x{mask:x}"
        pos = mask & POS_BITS
        vel = mask & VEL_BITS
        if pos not in (0, POS_BITS):
            return f"{name}: position bits must all agree (mask 0x{mask:x})"
        if vel not in (0, VEL_BITS):
            return f"{name}: velocity bits must all agree (mask 0x{mask:x})"
        return ""

    @staticmethod
    def _yaw_parts(mask: int, yaw: float, yaw_rate: float, name: str
                   ) -> tuple[str, float | None, float | None]:
        yaw_psi = yaw_rate_psi = None
        if not mask & YAW_BIT:
            if not math.isfinite(yaw):
                return f"{name}: non-finite yaw", None, None
            yaw_psi = frames.thesis_yaw_from_mav(yaw)
        if not mask & YAW_RATE_BIT:
            if not math.isfinite(yaw_rate) or abs(yaw_rate) > MAX_YAW_RATE_RADS:
                return f"{name}: bad yaw rate", None, None
            yaw_rate_psi = -yaw_rate
        return "", yaw_psi, yaw_rate_psi

    def set_position_target_local_ned(self, m: Any) -> str:
        name = "SET_POSITION_TARGET_LOCAL_NED"
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in LOCAL_FRAMES:
            return f"{name}: unsupported frame {frame}"
        err = self._check_mask(mask, name)
        if err:
            return err
        want_pos = not mask & POS_BITS
        want_vel = not mask & VEL_BITS
        p = (float(m.x), float(m.y), float(m.z))
        v = (float(m.vx), float(m.vy), float(m.vz))
        if want_pos and (not _finite(*p) or max(abs(c) for c in p) > MAX_LOCAL_M):
            return f"{name}: bad position"
        if want_vel and (not _finite(*v) or max(abs(c) for c in v) > MAX_SPEED_MS):
            return f"{name}: bad velocity"
        err, yaw_psi, yaw_rate_psi = self._yaw_parts(mask, float(m.yaw), float(m.yaw_rate),
                                                     name)
        if err:
            return err
        pos_nwu = vel_nwu = None
        if frame == M.MAV_FRAME_LOCAL_NED:
            if want_pos:
                pos_nwu = frames.nwu_from_ned(p)
            if want_vel:
                vel_nwu = frames.nwu_from_ned(v)
        else:
            est = self._estimate()
            here = est.pos_nwu_m
            if frame in BODY_FRAMES:
                yaw_now = frames.mav_yaw_from_thesis(est.euler_rad[2])
                if want_pos:
                    n, e = frames.body_yaw_rotate_ne(p[0], p[1], yaw_now)
                    p = (n, e, p[2])
                if want_vel:
                    n, e = frames.body_yaw_rotate_ne(v[0], v[1], yaw_now)
                    v = (n, e, v[2])
                if yaw_psi is not None:  # yaw relative to the present heading
                    yaw_psi = frames.wrap_pi(est.euler_rad[2] + yaw_psi)
            if want_pos:
                d = frames.nwu_from_ned(p)
                pos_nwu = (here[0] + d[0], here[1] + d[1], here[2] + d[2])
            if want_vel:
                vel_nwu = frames.nwu_from_ned(v)
        return self._apply_position_target(mask, pos_nwu, vel_nwu, yaw_psi, yaw_rate_psi)

    def set_position_target_global_int(self, m: Any) -> str:
        name = "SET_POSITION_TARGET_GLOBAL_INT"
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in GLOBAL_AMSL_FRAMES and frame not in GLOBAL_REL_FRAMES:
            return f"{name}: unsupported frame {frame}"
        err = self._check_mask(mask, name)
        if err:
            return err
        want_pos = not mask & POS_BITS
        want_vel = not mask & VEL_BITS
        pos_nwu = vel_nwu = None
        if want_pos:
            lat, lon, alt = int(m.lat_int) * 1e-7, int(m.lon_int) * 1e-7, float(m.alt)
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)
                    and abs(alt) < 1e5):
                return f"{name}: bad position"
            x, y = self.origin.nwu_xy_from_global(lat, lon)
            if frame in GLOBAL_AMSL_FRAMES:
                z = alt - self.origin.alt_m
            else:
                z = alt + self.fc.telemetry().home_nwu_m[2]
            if max(abs(x), abs(y)) > MAX_LOCAL_M:
                return f"{name}: position too far from home"
            pos_nwu = (x, y, z)
        if want_vel:
            v = (float(m.vx), float(m.vy), float(m.vz))
            if not _finite(*v) or max(abs(c) for c in v) > MAX_SPEED_MS:
                return f"{name}: bad velocity"
            vel_nwu = frames.nwu_from_ned(v)
        err, yaw_psi, yaw_rate_psi = self._yaw_parts(mask, float(m.yaw), float(m.yaw_rate),
                                                     name)
        if err:
            return err
        return self._apply_position_target(mask, pos_nwu, vel_nwu, yaw_psi, yaw_rate_psi)

    # ------------------------------------------------------------------ sticks
    def manual_control(self, m: Any) -> str:
        s = self.sticks
        vals = (int(m.x), int(m.y), int(m.z), int(m.r))
        for i, v in enumerate(vals):
            if v == 32767:  # INT16_MAX: axis invalid
                continue
            if not -1000 <= v <= 1000:
                return f"MANUAL_CONTROL: axis {'xyzr'[i]} = {v} outside [-1000, 1000]"
        x, y, z, r = vals
        if z != 32767 and z < 0:
            return f"MANUAL_CONTROL: throttle z = {z} outside [0, 1000]"
        # a refused message leaves every stick as it was: checked whole, then stored
        new = list(s)
        if x != 32767:
            new[1] = x / 1000.0
        if y != 32767:
            new[0] = y / 1000.0
        if z != 32767:
            new[3] = z / 1000.0
        if r != 32767:
            new[2] = r / 1000.0
        reason = self._result(self.fc.set_manual(new[0], new[1], new[2], new[3]))
        if not reason:
            s[:] = new
        return reason

    def rc_channels_override(self, m: Any) -> str:
        """The sticks from the channels RCMAP_ROLL/PITCH/YAW/THROTTLE name, scaled by
        their RCn_MIN/TRIM/MAX/REVERSED (flightcore/setup_params.py; ArduCopter's
        RC_Channels). 0 and UINT16_MAX leave a stick as it was."""
        s = self.sticks
        p = self.fc.p
        chans = (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw,
                 m.chan5_raw, m.chan6_raw, m.chan7_raw, m.chan8_raw)
        new = list(s)
        given = False
        # (stick index, RCMAP parameter, sign): pitch stick forward = low PWM
        for k, mapping, sign in ((0, "RCMAP_ROLL", 1.0), (1, "RCMAP_PITCH", -1.0),
                                 (2, "RCMAP_YAW", 1.0), (3, "RCMAP_THROTTLE", 1.0)):
            ch = int(p(mapping))
            c = int(chans[ch - 1])
            if c in (0, 65535):
                continue
            if not 800 <= c <= 2200:
                return f"RC_CHANNELS_OVERRIDE: chan{ch} = {c} outside [800, 2200]"
            given = True
            new[k] = sign * stick_from_pwm(c, p(f"RC{ch}_MIN"), p(f"RC{ch}_TRIM"),
                                           p(f"RC{ch}_MAX"), p(f"RC{ch}_REVERSED") != 0,
                                           throttle=(k == 3))
        if not given:
            return ""
        s[:] = new
        return self._result(self.fc.set_manual(s[0], s[1], s[2], s[3]))
