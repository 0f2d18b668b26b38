"""ArduCopter's setup parameters: what a ground station reads to judge that the vehicle is
set up (radio mapped and calibrated, sensors calibrated, frame chosen, flight modes).

QGroundControl's ArduPilot setup pages decide "setup required" from these parameters
(src/AutoPilotPlugins/APM/): APMRadioComponent.cc (RCMAP_ROLL/PITCH/YAW/THROTTLE > 0 and
one mapped channel's RCn_MIN/MAX/TRIM off 1100/1900/1500), Sensors/APMSensorsComponent.cc
(a compass with COMPASS_DEV_IDn and COMPASS_USEn set needs all three COMPASS_OFSn_* non
zero; INS_ACCOFFS_X/Y/Z not all zero), APMAirframeComponent.cc (FRAME_CLASS ≠ 0),
APMPowerComponent.cc (BATT_CAPACITY ≠ 0, in flightcore/battery.py), and its summaries and
toolbar indicators read the rest listed here (APMSensorParams.qml, the flight mode and
power summaries). A name that does not exist is reported to the user as "Parameters are
missing from firmware" (ParameterManager::getParameter → QGCApplication::
reportMissingParameter). Names, units, ranges and defaults are ArduCopter 4.7's.

What they do here:

- RCMAP_ROLL/PITCH/THROTTLE/YAW choose which RC channel (1..8 of RC_CHANNELS_OVERRIDE)
  carries each stick, and RCn_MIN/MAX/TRIM/REVERSED scale it (as RC_Channel does: the
  angle sticks about TRIM, throttle from MIN to MAX): :func:`stick_from_pwm`, used by the
  bridge's RC_CHANNELS_OVERRIDE handling. The defaults (channels 1-4, 1000/2000/1500, not
  reversed) read sticks exactly as before these parameters existed.
- The rest describe the simulated hardware and are inert (setting them changes nothing):
  the simulated compass and accelerometer are calibrated (their models add no offsets the
  flight core would have to remove; the offsets stated are SITL's defaults
  (Tools/autotest/default_params/copter.parm), as SITL too states offsets its simulated
  sensors do not have), the device ids are SITL's, the frame is a quad in '+'
  (FRAME_CLASS 1, FRAME_TYPE 0; mavquad's motor order is its own, flightcore/mixer.py),
  BATT_MONITOR 4 (analog voltage and current: the simulated pack gives both), FLTMODE1..6
  and FLTMODE_CH name flight modes for a mode switch that is not read (modes are set over
  MAVLink), FS_OPTIONS has no option implemented.
"""

from __future__ import annotations

from mavquad.flightcore.params import ParamDef

__all__ = ["RC_CHANNELS", "setup_param_defs", "stick_from_pwm"]

RC_CHANNELS = 8
"""RC channels with parameters (RC_CHANNELS_OVERRIDE's chan1..chan8)."""

SITL_COMPASS_DEV_ID = 97539
"""AP_Compass_SITL's device id (bus type SITL), as SITL reports its first compass."""
SITL_ACCEL_DEV_ID = 2753028
"""SITL's first IMU device id."""
SITL_BARO_DEV_ID = 65540
"""SITL's first barometer device id."""


def _rc_defs() -> list[ParamDef]:
    defs = [
        ParamDef("RCMAP_ROLL", 1, 1, RC_CHANNELS, "", "RC channel of the roll stick",
                 is_int=True),
        ParamDef("RCMAP_PITCH", 2, 1, RC_CHANNELS, "", "RC channel of the pitch stick",
                 is_int=True),
        ParamDef("RCMAP_THROTTLE", 3, 1, RC_CHANNELS, "",
                 "RC channel of the throttle stick", is_int=True),
        ParamDef("RCMAP_YAW", 4, 1, RC_CHANNELS, "", "RC channel of the yaw stick",
                 is_int=True),
    ]
    for n in range(1, RC_CHANNELS + 1):
        defs += [
            ParamDef(f"RC{n}_MIN", 1000, 800, 2200, "PWM", f"RC channel {n} minimum PWM",
                     is_int=True),
            ParamDef(f"RC{n}_TRIM", 1500, 800, 2200, "PWM",
                     f"RC channel {n} trim (centre) PWM", is_int=True),
            ParamDef(f"RC{n}_MAX", 2000, 800, 2200, "PWM", f"RC channel {n} maximum PWM",
                     is_int=True),
            ParamDef(f"RC{n}_REVERSED", 0, 0, 1, "",
                     f"RC channel {n} reversed: 0 normal, 1 reversed", is_int=True),
        ]
    return defs


def setup_param_defs() -> list[ParamDef]:
    """The setup parameters (module docstring), ArduCopter 4.7 names and units."""
    inert = " (describes the simulated vehicle; inert)"
    return [
        *_rc_defs(),
        ParamDef("FLTMODE_CH", 5, 0, 16, "", "Flight mode switch channel (0 none)" + inert,
                 is_int=True),
        *(ParamDef(f"FLTMODE{i}", mode, 0, 29, "", f"Flight mode at switch position {i}"
                   + inert, is_int=True)
          for i, mode in enumerate((0, 2, 5, 6, 9, 4), start=1)),
        ParamDef("FRAME_CLASS", 1, 0, 17, "", "Frame class: 1 Quad" + inert, is_int=True),
        ParamDef("FRAME_TYPE", 0, 0, 19, "", "Frame type: 0 Plus" + inert, is_int=True),
        ParamDef("COMPASS_USE", 1, 0, 1, "", "Use compass 1 for yaw" + inert, is_int=True),
        ParamDef("COMPASS_USE2", 0, 0, 1, "", "Use compass 2 for yaw" + inert, is_int=True),
        ParamDef("COMPASS_USE3", 0, 0, 1, "", "Use compass 3 for yaw" + inert, is_int=True),
        ParamDef("COMPASS_DEV_ID", SITL_COMPASS_DEV_ID, 0, 16777215, "",
                 "Compass 1 device id (SITL's)" + inert, is_int=True),
        ParamDef("COMPASS_DEV_ID2", 0, 0, 16777215, "", "Compass 2 device id (none)" + inert,
                 is_int=True),
        ParamDef("COMPASS_DEV_ID3", 0, 0, 16777215, "", "Compass 3 device id (none)" + inert,
                 is_int=True),
        ParamDef("COMPASS_PRIO1_ID", SITL_COMPASS_DEV_ID, 0, 16777215, "",
                 "Compass device id of priority 1" + inert, is_int=True),
        ParamDef("COMPASS_PRIO2_ID", 0, 0, 16777215, "", "Compass device id of priority 2"
                 + inert, is_int=True),
        ParamDef("COMPASS_PRIO3_ID", 0, 0, 16777215, "", "Compass device id of priority 3"
                 + inert, is_int=True),
        *(ParamDef(f"COMPASS_OFS{k}_{ax}", v if not k else 0.0, -400.0, 400.0, "mGauss",
                   f"Compass {k or 1} {ax} offset (calibrated)" + inert)
          for k in ("", "2", "3") for ax, v in zip("XYZ", (5.0, 13.0, -18.0), strict=True)),
        ParamDef("COMPASS_ORIENT", 0, 0, 101, "", "Compass 1 orientation: 0 none" + inert,
                 is_int=True),
        ParamDef("COMPASS_EXTERNAL", 0, 0, 2, "", "Compass 1 external: 0 internal" + inert,
                 is_int=True),
        ParamDef("COMPASS_DEC", 0.0, -3.142, 3.142, "rad", "Magnetic declination (the "
                 "simulated field has none)" + inert),
        *(ParamDef(f"INS_ACCOFFS_{ax}", 0.001, -3.5, 3.5, "m/s^2",
                   f"Accelerometer {ax} offset (calibrated)" + inert) for ax in "XYZ"),
        *(ParamDef(f"INS_ACCSCAL_{ax}", 1.001, 0.8, 1.2, "",
                   f"Accelerometer {ax} scale (calibrated)" + inert) for ax in "XYZ"),
        ParamDef("INS_ACC_ID", SITL_ACCEL_DEV_ID, 0, 16777215, "",
                 "Accelerometer 1 device id (SITL's)" + inert, is_int=True),
        ParamDef("BARO1_DEVID", SITL_BARO_DEV_ID, 0, 16777215, "",
                 "Barometer 1 device id (SITL's)" + inert, is_int=True),
        ParamDef("AHRS_ORIENTATION", 0, 0, 101, "", "Board orientation: 0 none" + inert,
                 is_int=True),
        ParamDef("BATT_MONITOR", 4, 0, 4, "",
                 "Battery monitor: 4 analog voltage and current" + inert, is_int=True),
        ParamDef("FS_OPTIONS", 0, 0, 65535, "", "Failsafe options bitmask (none "
                 "implemented)" + inert, is_int=True),
    ]


def stick_from_pwm(pwm: float, rc_min: float, rc_trim: float, rc_max: float,
                   reversed_: bool, throttle: bool) -> float:
    """One RC channel's PWM [µs] → stick: angle sticks in [-1, 1] about ``rc_trim``,
    throttle in [0, 1] from ``rc_min`` to ``rc_max`` (RC_Channel::pwm_to_angle /
    pwm_to_range); ``reversed_`` mirrors it. PWM outside [min, max] is clamped."""
    lo, hi = min(rc_min, rc_max), max(rc_min, rc_max)
    p = min(max(pwm, lo), hi)
    if throttle:
        span = hi - lo
        v = (p - lo) / span if span > 0 else 0.0
        return 1.0 - v if reversed_ else v
    trim = min(max(rc_trim, lo), hi)
    if p >= trim:
        v = (p - trim) / (hi - trim) if hi > trim else 0.0
    else:
        v = (p - trim) / (trim - lo) if trim > lo else 0.0
    return -v if reversed_ else v
