"""ArduCopter's failsafes that are not battery, fence or sensor faults, the crash check and
the flight envelope, for :class:`~mavquad.flightcore.flight_controller.FlightController`.

- Ground-station loss (FS_GCS_ENABLE, FS_GCS_TIMEOUT, MAV_GCS_SYSID; ArduCopter
  events.cpp ``failsafe_gcs_check``/``failsafe_gcs_on_event``): HEARTBEAT, MANUAL_CONTROL
  and RC_CHANNELS_OVERRIDE from system MAV_GCS_SYSID refresh "GCS last seen" (as
  libraries/GCS_MAVLink/GCS_Common.cpp calls ``sysid_mygcs_seen``); nothing happens
  before the first one. Ground stations live in wall-clock time and the vehicle may run
  faster or slower than that, so the failsafe trips only when BOTH the simulated and the
  wall-clock time since the last one exceed FS_GCS_TIMEOUT: 1 Hz wall-clock heartbeats
  never trip it at any speed-up (lockstep included), and silence trips it after
  FS_GCS_TIMEOUT of wall time at speed-up 1 and above. The wall clock is injected
  (``FlightController.wall_clock``); the flight core never reads the machine's clock.
- Radio failsafe (FS_THR_ENABLE, RC_FS_TIMEOUT): a manual mode (STABILIZE, ALT_HOLD,
  LOITER) flying with no pilot (no MANUAL_CONTROL, RC_CHANNELS_OVERRIDE or attitude
  target ever, or none for RC_FS_TIMEOUT of both clocks) takes FS_THR_ENABLE's action
  rather than flying with a zero throttle. GUIDED, AUTO, RTL, LAND and BRAKE need no pilot.
- Crash check (FS_CRASH_CHECK; ArduCopter crash_check.cpp): armed, flying, not landed,
  thrust-vector attitude error over 30° with the 1 Hz filtered earth-frame acceleration
  under 3 m/s² for 2 s disarms with "Crash: Disarming: AngErr=…>30, Accel=…<3.0".
- The envelope: every target (take-off, GUIDED position, reposition, mission items) must
  lie within :data:`ENVELOPE_ALT_MAX_M` above home and :data:`ENVELOPE_RADIUS_MAX_M` of
  home horizontally.

Action numbers are ArduCopter 4.7's (ArduCopter/defines.h, Parameters.cpp): 0 disabled,
1 RTL, 2 continue the mission in AUTO (else RTL; ArduCopter 4.0+ turns this legacy
value into an FS_OPTIONS bit), 3 SmartRTL or RTL, 4 SmartRTL or LAND, 5 LAND, 6 AUTO
DO_LAND_START or RTL, 7 BRAKE or LAND. There is no SmartRTL or DO_LAND_START here, so 3
and 6 fly RTL and 4 lands, as ArduCopter does when those are unavailable. RTL falls back
to LAND where it cannot be entered (no position estimate), as
``set_mode_RTL_or_land_with_pause``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mavquad.flightcore.params import ParamDef
from mavquad.flightcore.types import Vec3

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

ENVELOPE_ALT_MAX_M = 1000.0
"""Highest target allowed, above home [m] (the take-off cap, for every way in)."""
ENVELOPE_RADIUS_MAX_M = 10000.0
"""Farthest target allowed from home horizontally [m] (well beyond the thesis airframe's
reach on one battery)."""

CHECK_RATE_HZ = 10.0
"""How often the failsafes and the crash check run [Hz of simulated time] (ArduCopter
runs its failsafe checks at 10 Hz from the scheduler)."""

CRASH_ANGLE_DEG = 30.0
CRASH_ACCEL_MAX_MSS = 3.0
CRASH_TRIGGER_S = 2.0
"""crash_check.cpp: CRASH_CHECK_ANGLE_DEVIATION_DEG, CRASH_CHECK_ACCEL_MAX,
CRASH_CHECK_TRIGGER_SEC."""

SUP_TILT_MARGIN_RAD = 0.35
"""SUP_TILT_MAX must exceed ATC_ANGLE_MAX by this much (20°: a vehicle commanded to
ATC_ANGLE_MAX overshoots it briefly; a supervisor that trips there stops a normal flight)."""
SUP_RATE_FLOOR_RADS = 6.0
"""SUP_RATE_MAX may not be set below this, nor below 2 × PILOT_Y_RATE (in rad/s): a
full-stick yaw reaches PILOT_Y_RATE plus the yaw loop's overshoot, and the attitude
loop's roll/pitch rates in a full ATC_ANGLE_MAX stick step stay well below 6 rad/s on the
tuned gains (tests/test_failsafes.py flies both with the supervisor at its floor)."""

ACTION_NAMES = {0: "none", 1: "RTL", 2: "continue AUTO, else RTL", 3: "RTL", 4: "LAND",
                5: "LAND", 6: "RTL", 7: "BRAKE, else LAND"}
"""What each FS_GCS_ENABLE value does here (FS_THR_ENABLE: through THR_TO_GCS_ACTION)."""

_ACTIONS = "0 off, 1 RTL, 2 continue AUTO else RTL, 3 RTL, 4 LAND, 5 LAND, 6 RTL, 7 BRAKE"
"""FS_GCS_ENABLE's values (ArduCopter: 3 SmartRTL or RTL, 4 SmartRTL or Land, 5 Land, 6
Auto DO_LAND_START or RTL, 7 Brake or Land; no SmartRTL or DO_LAND_START here: their
fallbacks)."""
_THR_ACTIONS = "0 off, 1 RTL, 2 RTL, 3 LAND, 4 RTL, 5 LAND, 6 RTL, 7 BRAKE"
"""FS_THR_ENABLE's values (ArduCopter numbers them apart from FS_GCS_ENABLE: 3 always
Land, 4 SmartRTL or RTL, 5 SmartRTL or Land, 6 Auto DO_LAND_START or RTL, 7 Brake or
Land; events.cpp failsafe_radio_on_event)."""
THR_TO_GCS_ACTION = {3: 5, 4: 3}
"""FS_THR_ENABLE value → the FS_GCS_ENABLE value of the same action (the rest agree)."""


def failsafe_param_defs() -> list[ParamDef]:
    """ArduCopter 4.7's names, units and defaults (FS_GCS_ENABLE off, FS_THR_ENABLE RTL)."""
    return [
        ParamDef("FS_GCS_ENABLE", 0, 0, 7, "", f"Ground-station failsafe: {_ACTIONS}",
                 is_int=True),
        ParamDef("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "s",
                 "No GCS heartbeat for this long (wall and sim time) trips it"),
        ParamDef("MAV_GCS_SYSID", 255, 1, 255, "",
                 "System id of the ground station (MAVSDK uses 245)", is_int=True),
        ParamDef("FS_THR_ENABLE", 1, 0, 7, "",
                 f"Radio failsafe (manual mode, no pilot): {_THR_ACTIONS}", is_int=True),
        ParamDef("RC_FS_TIMEOUT", 1.0, 0.5, 10.0, "s",
                 "No pilot input for this long in a manual mode: radio failsafe"),
        ParamDef("FS_CRASH_CHECK", 1, 0, 1, "", "Crash check: 0 off, 1 disarm on crash",
                 is_int=True),
    ]


def envelope_violation(pos_nwu_m: Vec3, home_nwu_m: Vec3) -> str:
    """"" if a target lies inside the envelope around home, else why not (one line)."""
    x, y, z = pos_nwu_m
    hx, hy, hz = home_nwu_m
    if math.isfinite(z) and z - hz > ENVELOPE_ALT_MAX_M:
        return f"alt {z - hz:.0f} m > {ENVELOPE_ALT_MAX_M:.0f} m above home"
    if math.isfinite(x) and math.isfinite(y):
        d = math.hypot(x - hx, y - hy)
        if d > ENVELOPE_RADIUS_MAX_M:
            return f"{d / 1000:.1f} km > {ENVELOPE_RADIUS_MAX_M / 1000:.0f} km from home"
    return ""


@dataclass(slots=True)
class _Seen:
    """When something was last heard of, on both clocks [s]."""

    sim_s: float = -math.inf
    wall_s: float = -math.inf
    ever: bool = False

    def note(self, sim_s: float, wall_s: float) -> None:
        self.sim_s, self.wall_s, self.ever = sim_s, wall_s, True

    def silent_for(self, timeout_s: float, sim_now: float, wall: Callable[[], float]) -> bool:
        """Silent for longer than ``timeout_s`` on both clocks (the wall clock is read
        only when the simulated time says so)."""
        if sim_now - self.sim_s <= timeout_s:
            return False
        return wall() - self.wall_s > timeout_s


class Failsafes:
    """State and checks of the ground-station and radio failsafes and the crash check."""

    def __init__(self) -> None:
        self.gcs = _Seen()
        self.pilot = _Seen()
        self.gcs_failsafe = False
        self.radio_failsafe = False
        self.crashed = False
        self._crash_s = 0.0
        self._acc_f: list[float] = [0.0, 0.0, 0.0]

    @property
    def active(self) -> bool:
        """Any failsafe in force (HEARTBEAT system_status CRITICAL, as ArduCopter's
        ``any_failsafe_triggered``)."""
        return self.gcs_failsafe or self.radio_failsafe

    # ------------------------------------------------------------------ inputs
    def note_gcs(self, fc: FlightController, sysid: int, sim_s: float, wall_s: float) -> None:
        """A HEARTBEAT, MANUAL_CONTROL or RC_CHANNELS_OVERRIDE from ``sysid``."""
        if sysid == int(fc.p("MAV_GCS_SYSID")):
            self.gcs.note(sim_s, wall_s)

    # ------------------------------------------------------------------ checks
    def check(self, fc: FlightController, dt_s: float) -> None:
        """Run at :data:`CHECK_RATE_HZ`; ``dt_s`` is the time since the last call."""
        self.check_gcs(fc)
        self.check_radio(fc)
        if fc.p("FS_CRASH_CHECK") and fc.armed:
            self._crash_check(fc, dt_s)
        else:
            self._crash_s = 0.0

    def check_gcs(self, fc: FlightController) -> None:
        enabled = int(fc.p("FS_GCS_ENABLE"))
        if not enabled or not self.gcs.ever:
            if self.gcs_failsafe and not enabled:
                self.gcs_failsafe = False
            return
        lost = self.gcs.silent_for(fc.p("FS_GCS_TIMEOUT"), fc.t_s, fc.wall_clock)
        if not lost:
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                fc.event(4, "GCS Failsafe Cleared")
            return
        if self.gcs_failsafe:
            return
        self.gcs_failsafe = True
        if not fc.armed:
            fc.event(4, "GCS Failsafe")
            return
        if enabled == 2 and fc.mode.name == "AUTO":
            fc.event(4, "GCS Failsafe - Continuing Auto Mode")
            return
        self._act(fc, "GCS", enabled)

    def pilot_missing(self, fc: FlightController) -> bool:
        """No pilot input ever, or none for RC_FS_TIMEOUT on both clocks."""
        if not fc.sticks.present or not self.pilot.ever:
            return True
        return self.pilot.silent_for(fc.p("RC_FS_TIMEOUT"), fc.t_s, fc.wall_clock)

    def check_radio(self, fc: FlightController) -> None:
        """A manual mode flying without a pilot takes FS_THR_ENABLE's action."""
        if not fc.mode.needs_pilot or not fc.armed or fc.landed:
            if self.radio_failsafe and not self.pilot_missing(fc):
                self.radio_failsafe = False
                fc.event(4, "Radio Failsafe Cleared")
            return
        if not self.pilot_missing(fc):
            if self.radio_failsafe:
                self.radio_failsafe = False
                fc.event(4, "Radio Failsafe Cleared")
            return
        self.radio_failsafe = True
        action = int(fc.p("FS_THR_ENABLE"))
        if action == 0:
            return
        self._act(fc, "Radio", THR_TO_GCS_ACTION.get(action, action))

    def _act(self, fc: FlightController, kind: str, action: int) -> None:
        """ArduCopter's ``do_failsafe_action``: disarm if landed, else the action."""
        if fc.landed:
            fc.event(4, f"{kind} Failsafe - Disarming")
            fc.disarm(force=True, reason=f"{kind} failsafe")
            return
        fc.event(4, f"{kind} Failsafe")
        if action == 7 and fc.set_mode("BRAKE").ok:
            return
        if action in (1, 2, 3, 6) and fc.set_mode("RTL").ok:
            return
        fc.set_mode("LAND")

    def _crash_check(self, fc: FlightController, dt_s: float) -> None:
        if fc.landed:
            self._crash_s = 0.0
            return
        # 1 Hz low-pass of the earth-frame acceleration (gravity removed)
        a = fc.est.accel_nwu_mss
        k = min(1.0, 2.0 * math.pi * 1.0 * dt_s)
        f = self._acc_f
        for i in range(3):
            f[i] += k * (a[i] - f[i])
        acc = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        err = math.degrees(thrust_angle_error(fc.est.euler_rad, fc.effort.roll_sp_rad,
                                              fc.effort.pitch_sp_rad))
        if acc >= CRASH_ACCEL_MAX_MSS or not err > CRASH_ANGLE_DEG:
            self._crash_s = 0.0
            return
        self._crash_s += dt_s
        if self._crash_s >= CRASH_TRIGGER_S - 1e-9:
            self._crash_s = 0.0
            fc.event(0, f"Crash: Disarming: AngErr={err:.0f}>{CRASH_ANGLE_DEG:.0f}, "
                        f"Accel={acc:.1f}<{CRASH_ACCEL_MAX_MSS:.1f}")
            fc.disarm(force=True, reason="crash")


def thrust_angle_error(euler_rad: Vec3, roll_sp_rad: float, pitch_sp_rad: float) -> float:
    """Angle between the body z axis and the one the attitude setpoint asks for [rad]
    (ArduCopter's thrust-vector error, yaw left out)."""
    phi, th, _ = euler_rad
    a = (math.cos(phi) * math.sin(th), -math.sin(phi), math.cos(phi) * math.cos(th))
    b = (math.cos(roll_sp_rad) * math.sin(pitch_sp_rad), -math.sin(roll_sp_rad),
         math.cos(roll_sp_rad) * math.cos(pitch_sp_rad))
    c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if not math.isfinite(c):
        return math.pi
    return math.acos(max(-1.0, min(1.0, c)))
