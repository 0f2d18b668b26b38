"""GUIDED's targets and the commands that set them (ArduCopter's mode_guided.cpp and the
SET_POSITION_TARGET / SET_ATTITUDE_TARGET handling of GCS_MAVLink_Copter.cpp):
position and velocity targets, attitude and body-rate targets with their thrust, a
take-off, CONDITION_YAW and DO_REPOSITION. The flight controller's documented commands
(``set_guided_target``, ``set_attitude_target``, ``set_rate_target``, ``takeoff``,
``condition_yaw``, ``reposition``) call these; the GUIDED mode (``flightcore/modes.py``)
flies what they leave in :class:`GuidedState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mavquad.flightcore.failsafe import envelope_violation
from mavquad.flightcore.types import OK, CommandResult, Vec3

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

GUID_OPTION_THRUST = 8
"""GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate."""


@dataclass(slots=True)
class GuidedState:
    kind: str = "position"
    """"position", "velocity", "attitude" or "rate"."""
    pos_nwu_m: Vec3 = (0.0, 0.0, 0.0)
    vel_nwu_ms: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_rads: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    thrust_frac: float | None = None
    climb_rate_ms: float = 0.0
    rate_flu_rads: Vec3 = (0.0, 0.0, 0.0)
    """Body-rate target (p, q, r) FLU [rad/s] when ``kind`` is "rate"."""
    taking_off: bool = False
    takeoff_to_announce: bool = False
    """A take-off whose "Takeoff complete" event is still due (the vehicle itself, not its
    reference, within ``modes.TAKEOFF_DONE_M`` of the altitude)."""
    stamp_s: float = 0.0
    yaw_target_rad: float | None = None


def takeoff(fc: FlightController, alt_m: float) -> CommandResult:
    """Take off to ``alt_m`` above home (GUIDED, armed, landed), as NAV_TAKEOFF: the
    target is home's altitude + ``alt_m``."""
    if not math.isfinite(alt_m) or alt_m <= 0.0:
        return CommandResult(False, "take-off altitude must be positive")
    out = envelope_violation((math.nan, math.nan, fc.home_nwu_m[2] + alt_m), fc.home_nwu_m)
    if out:
        fc.event(4, f"Takeoff refused: {out}")
        return CommandResult(False, out)
    if fc.mode.name != "GUIDED":
        return CommandResult(False, "take-off needs GUIDED mode")
    if not fc.armed:
        return CommandResult(False, "not armed")
    if not fc.landed:
        return CommandResult(False, "already flying")
    e = fc.est
    fc.shaper.reset(e.pos_nwu_m)
    z = fc.home_nwu_m[2] + alt_m
    fc.guided = GuidedState(kind="position", pos_nwu_m=(e.pos_nwu_m[0], e.pos_nwu_m[1], z),
                            yaw_rad=e.euler_rad[2], taking_off=True, takeoff_to_announce=True,
                            stamp_s=fc.t_s)
    fc.event(6, f"Takeoff to {alt_m:.1f} m")
    return CommandResult(True, in_progress=True)


def set_guided_target(fc: FlightController, pos_nwu_m: Vec3 | None = None,
                      vel_nwu_ms: Vec3 | None = None, yaw_rad: float | None = None,
                      yaw_rate_rads: float | None = None) -> CommandResult:
    """Position and/or velocity target (GUIDED). A None part is "not given"; with a
    position the velocity is ignored (the reference shaper makes its own), with a
    velocity alone the vehicle flies it until GUID_TIMEOUT passes without a new one."""
    if "position" not in fc.mode.accepts:
        return CommandResult(False, f"{fc.mode.name} takes no position targets")
    vals = [*(pos_nwu_m or ()), *(vel_nwu_ms or ())]
    vals += [v for v in (yaw_rad, yaw_rate_rads) if v is not None]
    if not all(math.isfinite(v) for v in vals):
        return CommandResult(False, "non-finite setpoint")
    if pos_nwu_m is None and vel_nwu_ms is None and yaw_rad is None and yaw_rate_rads is None:
        return CommandResult(False, "empty setpoint")
    if pos_nwu_m is not None:
        out = envelope_violation(pos_nwu_m, fc.home_nwu_m)
        if out:
            return CommandResult(False, f"target outside the envelope: {out}")
    g = fc.guided
    if g.kind in ("attitude", "rate"):
        fc.hold_here()
        g = fc.guided
    if pos_nwu_m is not None:
        g.kind = "position"
        g.pos_nwu_m = pos_nwu_m
        g.vel_nwu_ms = (0.0, 0.0, 0.0)
        g.taking_off = g.takeoff_to_announce = False
    elif vel_nwu_ms is not None:
        g.kind = "velocity"
        g.vel_nwu_ms = vel_nwu_ms
        g.pos_nwu_m = (math.nan, math.nan, math.nan)
    if yaw_rad is not None:
        g.yaw_target_rad = yaw_rad
        g.yaw_rate_rads = max(abs(yaw_rate_rads or 0.0), 1.0)
    elif yaw_rate_rads is not None:
        g.yaw_target_rad = None
        g.yaw_rate_rads = yaw_rate_rads
    g.stamp_s = fc.t_s
    if not fc.landed:
        fc.mark_flying()
    return OK


def set_attitude_target(fc: FlightController, roll_rad: float, pitch_rad: float,
                        yaw_rad: float | None, yaw_rate_rads: float | None = None,
                        thrust_frac: float | None = None, climb_rate_ms: float = 0.0
                        ) -> CommandResult:
    """Attitude (+ thrust in [0, 1], or None to hold altitude) in GUIDED, STABILIZE or
    ALT_HOLD; in the latter two it acts as the pilot's sticks would."""
    vals = [roll_rad, pitch_rad] + [v for v in (yaw_rad, yaw_rate_rads, thrust_frac)
                                    if v is not None]
    if not all(math.isfinite(v) for v in vals):
        return CommandResult(False, "non-finite setpoint")
    if thrust_frac is not None and not 0.0 <= thrust_frac <= 1.0:
        return CommandResult(False, "thrust outside [0, 1]")
    amax = fc.angle_max_rad
    if abs(roll_rad) > amax + 1e-6 or abs(pitch_rad) > amax + 1e-6:
        return CommandResult(False, f"tilt beyond ATC_ANGLE_MAX {fc.p('ATC_ANGLE_MAX'):g} deg")
    if "attitude" not in fc.mode.accepts:
        return CommandResult(False, f"{fc.mode.name} takes no attitude targets")
    if fc.mode.name in ("STABILIZE", "ALT_HOLD"):
        s = fc.sticks
        s.roll, s.pitch = roll_rad / amax, pitch_rad / amax
        if thrust_frac is not None:
            s.throttle = thrust_frac
        s.present = True
        s.stamp_s = fc.t_s
        fc.failsafes.pilot.note(fc.t_s, fc.wall_clock())
        if yaw_rad is not None:
            fc.pilot_yaw_rad = yaw_rad
        return OK
    g = fc.guided
    if g.kind not in ("attitude", "rate"):
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
    was_attitude = g.kind == "attitude"
    g.kind = "attitude"
    g.roll_rad, g.pitch_rad = roll_rad, pitch_rad
    if yaw_rad is not None:
        g.yaw_rad = yaw_rad
    elif not was_attitude:
        g.yaw_rad = fc.est.euler_rad[2]
    # (else the yaw target goes on from where the last target's yaw rate has turned it:
    # GUIDED integrates a yaw rate, as ArduCopter's ModeGuided::angle_control_run does)
    g.yaw_rate_rads = yaw_rate_rads or 0.0
    _thrust(fc, g, thrust_frac, climb_rate_ms)
    return OK


def set_rate_target(fc: FlightController, rate_flu_rads: Vec3, thrust: float | None = None
                    ) -> CommandResult:
    """Body rates (p, q, r) FLU [rad/s] in GUIDED, flown by the body-rate loop, with
    SET_ATTITUDE_TARGET's ``thrust`` in [0, 1]: a climb rate (0.5 holds altitude, 1
    climbs at WP_SPD_UP, 0 sinks at WP_SPD_DN) unless GUID_OPTIONS bit 3 (8)
    makes it thrust, as ArduCopter (GCS_MAVLink_Copter.cpp,
    handle_message_set_attitude_target); None holds altitude. Until GUID_TIMEOUT passes
    without a new one; then level, altitude held (ModeGuided::angle_control_run)."""
    vals = [*rate_flu_rads] + ([] if thrust is None else [thrust])
    if not all(math.isfinite(v) for v in vals):
        return CommandResult(False, "non-finite setpoint")
    if thrust is not None and not 0.0 <= thrust <= 1.0:
        return CommandResult(False, "thrust outside [0, 1]")
    lim = fc.p("SUP_RATE_MAX")
    if max(abs(v) for v in rate_flu_rads) > lim:
        return CommandResult(False, f"body rate beyond SUP_RATE_MAX {lim:g} rad/s")
    if "rate" not in fc.mode.accepts:
        return CommandResult(False, f"{fc.mode.name} takes no body-rate targets")
    g = fc.guided
    if g.kind not in ("attitude", "rate"):
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
    g.kind = "rate"
    g.rate_flu_rads = (float(rate_flu_rads[0]), float(rate_flu_rads[1]),
                       float(rate_flu_rads[2]))
    g.yaw_rate_rads = 0.0
    g.yaw_target_rad = None
    _thrust(fc, g, thrust, 0.0)
    return OK


def _thrust(fc: FlightController, g: GuidedState, thrust: float | None,
            climb_rate_ms: float) -> None:
    """SET_ATTITUDE_TARGET's thrust for GUIDED: thrust with GUID_OPTIONS bit 3, else
    ArduCopter's climb rate from it (None: ``climb_rate_ms``); stamps the target and
    leaves the ground on a climb or thrust (ModeGuided::angle_control_run)."""
    if thrust is not None and not int(fc.p("GUID_OPTIONS")) & GUID_OPTION_THRUST:
        if thrust > 0.5:
            climb_rate_ms = (thrust - 0.5) * 2.0 * fc.p("WP_SPD_UP")
        elif thrust < 0.5:
            climb_rate_ms = (thrust - 0.5) * 2.0 * fc.p("WP_SPD_DN")
        else:
            climb_rate_ms = 0.0
        thrust = None
    g.thrust_frac = thrust
    g.climb_rate_ms = climb_rate_ms
    g.stamp_s = fc.t_s
    if (thrust is not None and thrust > 0.3) or (thrust is None and climb_rate_ms > 0.0):
        fc.mark_flying()


def condition_yaw(fc: FlightController, yaw_rad: float, rate_rads: float, direction: int,
                  relative: bool) -> CommandResult:
    """MAV_CMD_CONDITION_YAW: turn to a heading (thesis ψ, counter-clockwise positive)
    at ``rate_rads`` (0: 1 rad/s); ``direction`` +1 counter-clockwise, −1 clockwise, 0
    shortest; ``relative``: ``yaw_rad`` from the present yaw target, GUIDED's or AUTO's
    own (ArduCopter's auto_yaw.set_fixed_yaw, which both modes fly at the given rate)."""
    if fc.mode.name not in ("GUIDED", "AUTO"):
        return CommandResult(False, f"{fc.mode.name} does not take yaw commands")
    if not (math.isfinite(yaw_rad) and math.isfinite(rate_rads)):
        return CommandResult(False, "non-finite yaw")
    g = fc.guided
    base = fc.mode.yaw if fc.mode.name == "AUTO" else g.yaw_rad  # type: ignore[attr-defined]
    target = base + direction * abs(yaw_rad) if relative else yaw_rad
    g.yaw_target_rad = math.atan2(math.sin(target), math.cos(target))
    g.yaw_rate_rads = abs(rate_rads) if rate_rads > 0 else 1.0
    return OK


def reposition(fc: FlightController, pos_nwu_m: Vec3) -> CommandResult:
    """MAV_CMD_DO_REPOSITION: go to a point (switching to GUIDED, as ArduCopter)."""
    if not all(math.isfinite(v) for v in pos_nwu_m):
        return CommandResult(False, "non-finite position")
    if not fc.armed or fc.landed:
        return CommandResult(False, "not flying")
    out = envelope_violation(pos_nwu_m, fc.home_nwu_m)
    if out:
        fc.event(4, f"Reposition refused: {out}")
        return CommandResult(False, f"target outside the envelope: {out}")
    if fc.mode.name != "GUIDED":
        r = fc.set_mode("GUIDED")
        if not r.ok:
            return r
    return fc.set_guided_target(pos_nwu_m=pos_nwu_m)
