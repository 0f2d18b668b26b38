"""Arming and disarming with ArduCopter's checks (AP_Arming, AP_Arming_Copter).

:func:`prearm_failure` is the first pre-arm check that fails; :func:`arm` runs them (or
skips them, ``force``) and starts a flight's state; :func:`disarm` refuses in the air
unless forced (MAV_CMD_COMPONENT_ARM_DISARM's 21196 magic). The flight controller's
``arm``, ``disarm`` and ``prearm_failure`` call these.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mavquad.flightcore.types import OK, CommandResult

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

# ARMING_SKIPCHK bits (AP_Arming.h, enum class Check): a set bit skips that check;
# -1 skips all of them (then only the mode's own refusal stays, as ArduCopter's
# mandatory checks).
SKIP_BARO = 1 << 1
SKIP_GPS = 1 << 3
SKIP_INS = 1 << 4
SKIP_RC = 1 << 6
SKIP_BATTERY = 1 << 8
SKIPCHK_MASK = (1 << 20) - 1

LEAN_MAX_RAD = 0.43
"""The "Leaning" check's tilt limit [rad] (about 25°)."""


def prearm_failure(fc: FlightController) -> str:
    """The first pre-arm check that fails ("" if none), less those ARMING_SKIPCHK skips
    (its bits as AP_Arming's; the mode and fence checks are never skipped here, -1 skips
    all in :func:`arm`)."""
    e = fc.est
    p = fc.param_values
    skip = int(p["ARMING_SKIPCHK"]) & SKIPCHK_MASK
    if not e.attitude_ok and not skip & SKIP_INS:
        return "AHRS not healthy"
    if not e.altitude_ok and not skip & SKIP_BARO:
        return "Altitude estimate not ready"
    if fc.mode.needs_position and not e.position_ok and not skip & SKIP_GPS:
        return "Need Position Estimate"
    if not fc.mode.allows_arming:
        return f"Mode {fc.mode.name} not armable"
    if p["FENCE_ENABLE"] != 0:
        why = fc.fence.prearm_failure(fc.fence_config(),
                                      e.pos_nwu_m if e.position_ok else None,
                                      home_if_armed_now(fc))
        if why:
            return why
    if fc.sticks.present and fc.mode.manual_throttle and fc.sticks.throttle > 0.1 \
            and not skip & SKIP_RC:
        return "Throttle too high"
    phi, th, _ = e.euler_rad
    if math.acos(max(-1.0, min(1.0, math.cos(phi) * math.cos(th)))) > LEAN_MAX_RAD \
            and not skip & SKIP_INS:
        return "Leaning"
    return "" if skip & SKIP_BATTERY else fc.battery.prearm_failure(p)


def home_if_armed_now(fc: FlightController) -> tuple[float, float, float]:
    """Home as arming would set it (arming moves home to the vehicle, unless a ground
    station locked it)."""
    if fc.home_locked:
        return fc.home_nwu_m
    return (fc.est.pos_nwu_m[0], fc.est.pos_nwu_m[1], 0.0)


def arm(fc: FlightController, force: bool = False) -> CommandResult:
    """Arm with ArduCopter's checks (refused with the reason where one fails); a new
    flight: home here, the laws and the shaper reset, the guided target here."""
    from mavquad.flightcore.guided import GuidedState

    if fc.armed:
        return OK
    if fc.failsafes.crashed and not force:
        reason = "Crashed: reboot the vehicle first"
        fc.event(3, f"Arm: {reason}")
        return CommandResult(False, reason)
    if not force:
        # ARMING_SKIPCHK = -1 skips the checks, never the mode's own refusal
        reason = prearm_failure(fc) if fc.p("ARMING_SKIPCHK") != -1 else (
            "" if fc.mode.allows_arming else f"Mode {fc.mode.name} not armable")
        if reason:
            fc.event(3, f"Arm: {reason}")
            return CommandResult(False, reason)
    fc.armed = True
    fc.landed = True
    fc.land_detector.on_arm(fc.t_s)
    fc.failsafe_reason = ""
    fc.stats.ticks_airborne = fc.stats.ticks_saturated = 0
    fc.controller.reset()
    fc.rate_loop.reset()
    e = fc.est
    fc.home_nwu_m = home_if_armed_now(fc)
    fc.shaper.reset(e.pos_nwu_m)
    fc.pilot_yaw_rad = e.euler_rad[2]
    fc.guided = GuidedState(pos_nwu_m=e.pos_nwu_m, yaw_rad=e.euler_rad[2], stamp_s=fc.t_s)
    fc.event(6, "Arming motors")
    return OK


def disarm(fc: FlightController, force: bool = False, reason: str = "") -> CommandResult:
    """Disarm; refused in flight unless forced (ArduCopter's 21196 magic)."""
    if not fc.armed:
        return OK
    if not fc.landed and not force:
        fc.event(3, "Disarm refused: flying")
        return CommandResult(False, "flying")
    fc.armed = False
    fc.guided.taking_off = fc.guided.takeoff_to_announce = False
    fc.event(6, f"Disarming motors{': ' + reason if reason else ''}")
    return OK
