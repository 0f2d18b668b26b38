"""What the flight controller hands to the vehicle core for the ticks in which it has
nothing to decide, and what it takes back (``tools/vehicle_core.py``, ``tools/core_kernel.py``).

ArduCopter runs its flight mode, land detector and checks every 400 Hz loop. Here the
flight controller's Python (``FlightController.tick``) runs a tick only when that tick
has something to decide; in between, the compiled core runs the very same per-tick
arithmetic: estimator, the mode's moving reference point and yaw target, the law, the
mixer, the supervisor's checks, the land detector's timer. :func:`program` says whether
the controller's present state can be coasted and writes the program (the ``P_*`` layout
of :mod:`mavquad.core_kernel`, written here as numbers so that the flight core imports
nothing above it); :func:`take_back` writes what the core computed into the controller's
objects, as ``FlightController.tick`` would have left them.

Coasted: armed and in the air; a built-in law (``LawController``), compiled, on the
complementary estimator; no step-shaping move under way, no rate control; GUIDED with a
position or velocity target (its take-off climb included), AUTO on a take-off, waypoint,
loiter or landing item or after the mission's end, RTL (climb, return, descent) and LAND
with a position estimate. Every other state runs ``FlightController.tick`` each tick.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from mavquad.flightcore.estimator import estimate_of
from mavquad.flightcore.land_detector import LAND_CONFIRM_S, LAND_THRUST_FRAC, LAND_VZ_MAX_MS
from mavquad.flightcore.mission import MissionCmd
from mavquad.flightcore.mixer import mixer_output
from mavquad.flightcore.modes import TAKEOFF_DONE_M
from mavquad.flightcore.step_shaping import ANG_JUMP_RAD, POS_JUMP_M, remember
from mavquad.flightcore.types import ControlEffort, XyMode, ZMode

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

# the program (``p``, float64) the core runs
(P_DT, P_MAX_TILT, P_MIX_B, P_MIX_D, P_W2MIN, P_W2MAX, P_WMIN, P_WMAX, P_SUP_COS, P_SUP_RATE,
 P_LAND_U1, P_LAND_VZ, P_LAND_S, P_QUIET,
 P_PX, P_PY, P_PZ, P_VX, P_VY, P_VZ, P_AX, P_AY, P_AZ,
 P_TX, P_TY, P_TZ, P_SXY, P_SUP, P_SDN, P_SACC, P_FFX, P_FFY, P_FFZ,
 P_YAW, P_YAW_RATE, P_YAW_TGT, P_YAW_TGT_RATE, P_YAW_ALWAYS, P_REF_YAW_RATE,
 P_G_ZABOVE, P_G_RX, P_G_RY, P_G_RZ, P_G_R2,
 P_T_STOP, P_STAMP, P_TIMEOUT, P_BATT_NEXT, P_SEND_AT, P_STOP_ON_GPS,
 P_BDT, P_BSTEP, P_LIMITED, P_WC0, P_WC1, P_WC2, P_WC3,
 P_SS_ON, P_SS_PX, P_SS_PY, P_SS_PZ, P_SS_YAW, P_SS_JUMP_M, P_SS_JUMP_RAD,
 P_T_AFTER, P_FOLLOW_XY, P_FOLLOW_Z, P_G_SHZ, P_G_HX, P_G_HY, P_G_H2, P_G_POS_OK,
 P_DESC_ON, P_HOME_Z, P_LAND_LOW, P_DESC_LOW) = range(76)
N_P = 76
"""P_DT the loop's period [s]; the limits (ATC_ANGLE_MAX [rad], the mixer's b, d and Ω²
bounds, the motors' Ω bounds [rad/s], cos SUP_TILT_MAX, SUP_RATE_MAX [rad/s]); the land
detector's thresholds (U1 [N], |vz| [m/s], confirm time [s]) and quiet-since time [s]
(NaN: not quiet); the moving point (position, velocity, acceleration NWU), its target
[m] (NaN: a free axis), speeds [m/s], acceleration [m/s²] and velocity feed-forward
[m/s]; the yaw target [rad], its rate [rad/s], the CONDITION_YAW heading (NaN: none) and
rate, whether the yaw advances every tick (1.0) or only toward a heading (0.0), the
reference's yaw rate; the guards (estimated height at or above [m]; within √P_G_R2 of a
point [m]); the stops (a time [s], the guided stamp and timeout [s], the battery
sensor's due time [s], the telemetry's due time [s], stop on a GPS fix); the pack's time
since its last step [s] and its period [s]; the mixer's last saturation and the motors'
last commands [rad/s]; the step shaper's watch (1.0: on), the last reference's position
[m] and yaw [rad] and its jump thresholds [m, rad]; the time [s] from which a tick is the
call's last (the fence and EKF checks' next, run after it); the target's x, y (1.0) or
z (1.0) taken from the moving point each tick; the guards on the moving point's height
after its step [m], on the horizontal distance to a point (√P_G_H2 [m]) and on the
position estimate's loss (1.0); the descent's height test (1.0: on; home's height and
LAND_ALT_LOW_M [m]; 1.0: the descent below it). Written by :func:`program` and the
shell, carried by the core."""

# the core's outputs (``io``)
(IO_K, IO_WHY, IO_U1, IO_U2, IO_U3, IO_U4, IO_PHID, IO_THD, IO_M1, IO_M2, IO_M3, IO_M4,
 IO_FLAGS, IO_AIR, IO_SAT, IO_NB, IO_B0) = range(17)
NB_MAX = 32
"""Battery steps one call can record for the shell to replay (each: its dt [s] and the
four rotor speeds [rad/s])."""
N_IO = IO_B0 + 5 * NB_MAX
WHY_BUDGET, WHY_DUE, WHY_GUARD, WHY_AFTER = range(4)
"""Why a call ended: its tick budget; a tick that is due in Python (before it ran); a
guard inside a tick (its state to be restored); after a tick (telemetry or a GPS fix)."""

REACH_SLACK = 1e-6
"""Relative margin of the waypoint-radius guard [-]: the core's distance is computed as
√(dx² + dy² + dz²), ``math.dist``'s may differ in the last bit, so the guard fires a
little early and the mode's own test decides."""

_INF = math.inf
_NAN = math.nan
_COASTED_ITEMS = (MissionCmd.NAV_WAYPOINT, MissionCmd.NAV_LOITER_TIME)



def law_name(fc: FlightController) -> str | None:
    """The built-in law the controller flies compiled ("pid", "backstepping", "smc"), or
    None (a plug-in, the plain path)."""
    from mavquad.flightcore.controllers.base import LawController

    c = fc.controller
    if not isinstance(c, LawController) or not c.compiled:
        return None
    if type(c).update is not LawController.update:
        return None
    return c.law_name


def program(fc: FlightController, p: Any) -> bool:
    """Write the flight controller's part of the program into ``p`` (N_P floats) and
    return True, or return False where this state needs ``FlightController.tick`` every
    tick (the module docstring lists what is coasted)."""
    if not fc.armed or fc.landed or fc._rate_active:
        return False
    ss = fc.step_shaper
    if ss.enabled:
        # a step shaper that shapes nothing passes the reference through; it starts a move
        # only where the raw reference jumps, which the core's guard hands to Python
        prev = ss.prev
        if (ss.active or not ss.seen or prev.xy_mode is not XyMode.POSITION
                or prev.z_mode is not ZMode.POSITION or prev.roll_rad != 0.0
                or prev.pitch_rad != 0.0):
            return False
        p[P_SS_ON] = 1.0
        p[P_SS_PX], p[P_SS_PY], p[P_SS_PZ] = prev.pos_nwu_m
        p[P_SS_YAW] = prev.yaw_rad
        p[P_SS_JUMP_M] = POS_JUMP_M
        p[P_SS_JUMP_RAD] = ANG_JUMP_RAD
    else:
        p[P_SS_ON] = 0.0
    if not fc.mixer.compiled or not getattr(fc.estimator, "compiled", False):
        return False
    if not _mode_program(fc, p):
        return False
    c = fc._param_cache
    sh = fc.shaper
    p[P_PX], p[P_PY], p[P_PZ] = sh.pos
    p[P_VX], p[P_VY], p[P_VZ] = sh.vel
    p[P_AX], p[P_AY], p[P_AZ] = sh.acc
    p[P_T_AFTER] = min(fc.fence_next_s, fc.ekf_check.next_check_s)
    mixer = fc.mixer
    p[P_DT] = fc.dt_s
    p[P_MAX_TILT] = fc.angle_max_rad
    p[P_MIX_B] = mixer.b
    p[P_MIX_D] = mixer.d
    p[P_W2MIN] = mixer.w2_min
    p[P_W2MAX] = mixer.w2_max
    p[P_SUP_COS] = math.cos(c["SUP_TILT_MAX"])
    p[P_SUP_RATE] = c["SUP_RATE_MAX"]
    p[P_LAND_U1] = LAND_THRUST_FRAC * fc.model.hover_thrust_n
    p[P_LAND_VZ] = LAND_VZ_MAX_MS
    p[P_LAND_S] = LAND_CONFIRM_S
    q = fc.land_detector.quiet_since_s
    p[P_QUIET] = _NAN if q is None else q
    p[P_LIMITED] = 1.0 if fc.mix.saturated else 0.0
    p[P_WC0], p[P_WC1], p[P_WC2], p[P_WC3] = fc.omega_cmd
    return True


def _mode_program(fc: FlightController, p: Any) -> bool:
    """The mode's part of the program: the moving point's target, speeds and feed-forward,
    the yaw target, the guards where the mode decides something, as ``modes.py``'s
    ``run`` of GUIDED, AUTO, RTL and LAND would fly this tick; False where it is not
    coasted."""
    mode = fc.mode
    name = mode.name
    g = fc.guided
    c = fc._param_cache
    tx = ty = tz = _NAN
    ffx = ffy = ffz = 0.0
    p[P_SXY] = fc.speed_xy
    p[P_SUP] = c["WP_SPD_UP"]
    p[P_SDN] = c["WP_SPD_DN"]
    p[P_SACC] = c["WP_ACC"]
    p[P_FOLLOW_XY] = p[P_FOLLOW_Z] = 0.0
    p[P_G_ZABOVE] = p[P_G_SHZ] = _INF
    p[P_G_R2] = p[P_G_H2] = -1.0
    p[P_G_POS_OK] = p[P_DESC_ON] = 0.0
    p[P_STAMP] = 0.0
    p[P_TIMEOUT] = p[P_T_STOP] = _INF
    # the yaw: GUIDED turns its own target every tick; AUTO turns toward a CONDITION_YAW
    # heading only; RTL and LAND hold theirs
    p[P_YAW_TGT] = _NAN if g.yaw_target_rad is None else g.yaw_target_rad
    p[P_YAW_TGT_RATE] = g.yaw_rate_rads
    p[P_YAW_RATE] = p[P_YAW_ALWAYS] = p[P_REF_YAW_RATE] = 0.0
    if name == "GUIDED":
        if g.kind == "position":
            tx, ty, tz = g.pos_nwu_m
        elif g.kind == "velocity":
            tz = g.pos_nwu_m[2] if math.isfinite(g.pos_nwu_m[2]) else _NAN
            p[P_STAMP] = g.stamp_s
            p[P_TIMEOUT] = c["GUID_TIMEOUT"]
        else:
            return False
        ffx, ffy, ffz = g.vel_nwu_ms
        if g.taking_off:  # (the climb ends when the moving point nears the target)
            p[P_G_SHZ] = g.pos_nwu_m[2] - 0.05
        if g.takeoff_to_announce:
            p[P_G_ZABOVE] = g.pos_nwu_m[2] - TAKEOFF_DONE_M
        p[P_YAW] = g.yaw_rad
        p[P_YAW_RATE] = p[P_REF_YAW_RATE] = g.yaw_rate_rads
        p[P_YAW_ALWAYS] = 1.0
    elif name == "AUTO":
        it = mode.item  # type: ignore[attr-defined]
        if mode.sub is not None:  # type: ignore[attr-defined]
            return False  # (an RTL item: AUTO turns its own yaw beside RTL's)
        p[P_YAW] = mode.yaw  # type: ignore[attr-defined]
        if it is None:
            tx, ty, tz = g.pos_nwu_m
        elif it.cmd in _COASTED_ITEMS:
            tx, ty, tz = it.pos_nwu_m
            hold = mode.hold_until  # type: ignore[attr-defined]
            if hold is None:
                radius = it.param2 if it.cmd == MissionCmd.NAV_WAYPOINT and it.param2 > 0 \
                    else c["WP_RADIUS_M"]
                if not radius >= 0.0 or not all(map(math.isfinite, it.pos_nwu_m)):
                    return False
                p[P_G_RX], p[P_G_RY], p[P_G_RZ] = it.pos_nwu_m
                p[P_G_R2] = _slack(radius) ** 2
            else:
                p[P_T_STOP] = hold
        elif it.cmd == MissionCmd.NAV_TAKEOFF:
            tz = it.pos_nwu_m[2]
            p[P_FOLLOW_XY] = 1.0
            p[P_G_ZABOVE] = tz - 0.3
        elif it.cmd == MissionCmd.NAV_LAND:
            lx, ly = mode.land_xy  # type: ignore[attr-defined]
            if mode.land_phase == "approach":  # type: ignore[attr-defined]
                tx, ty = lx, ly
                p[P_FOLLOW_Z] = 1.0
                _horizontal_guard(p, lx, ly, 0.5)
            else:
                return _descend(fc, p, lx, ly)
        else:
            return False
    elif name == "RTL":
        p[P_YAW] = mode.yaw  # type: ignore[attr-defined]
        p[P_YAW_TGT] = _NAN
        rx, ry = mode.target[0], mode.target[1]  # type: ignore[attr-defined]
        phase = mode.phase  # type: ignore[attr-defined]
        if phase == "climb":
            tz = mode.alt  # type: ignore[attr-defined]
            p[P_FOLLOW_XY] = 1.0
            p[P_G_ZABOVE] = tz - 0.3
        elif phase == "return":
            tx, ty, tz = rx, ry, mode.alt  # type: ignore[attr-defined]
            _horizontal_guard(p, rx, ry, 0.5)
        else:
            return _descend(fc, p, rx, ry)
    elif name == "LAND":
        if mode.no_gps:  # type: ignore[attr-defined]
            return False
        p[P_YAW] = mode.yaw  # type: ignore[attr-defined]
        p[P_YAW_TGT] = _NAN
        p[P_G_POS_OK] = 1.0
        x, y = mode.xy  # type: ignore[attr-defined]
        return _descend(fc, p, x, y)
    else:
        return False
    p[P_TX], p[P_TY], p[P_TZ] = tx, ty, tz
    p[P_FFX], p[P_FFY], p[P_FFZ] = ffx, ffy, ffz
    return True


def _slack(r: float) -> float:
    return r * (1.0 + REACH_SLACK) + REACH_SLACK


def _horizontal_guard(p: Any, x: float, y: float, r: float) -> None:
    """Hand the tick to Python where the estimate comes within ``r`` [m] of (x, y)."""
    p[P_G_HX], p[P_G_HY] = x, y
    p[P_G_H2] = _slack(r) ** 2


def _descend(fc: FlightController, p: Any, x: float, y: float) -> bool:
    """``FlightController.descend`` toward (x, y): the descent rate of the height band the
    estimate is in now; the core hands the tick on which it changes band to Python."""
    c = fc._param_cache
    low = c["LAND_ALT_LOW_M"]
    below = fc.est.pos_nwu_m[2] - fc.home_nwu_m[2] < low
    rate = c["LAND_SPD_MS"] if below else fc.land_spd_high_ms
    p[P_TX], p[P_TY], p[P_TZ] = x, y, _NAN
    p[P_SDN] = max(rate, 0.1)
    p[P_FFX], p[P_FFY], p[P_FFZ] = 0.0, 0.0, -rate
    p[P_DESC_ON] = 1.0
    p[P_HOME_Z] = fc.home_nwu_m[2]
    p[P_LAND_LOW] = low
    p[P_DESC_LOW] = 1.0 if below else 0.0
    return True


def take_back(fc: FlightController, p: Any, io: list[float], k: int, t_s: float,
              eo: list[float]) -> None:
    """After ``k`` >= 1 coasted ticks, the last at time ``t_s`` [s]: leave the controller
    as ``FlightController.tick`` would have, and run the last tick's checks (fence, EKF,
    failsafes: ``FlightController.checks``) (``io`` the core's outputs as a list, ``eo``
    the estimator's output as a list; the sensors' samples are the caller's)."""
    fc.t_s = t_s
    fc.est = estimate_of(t_s, eo)
    sh = fc.shaper
    sh.pos = [p[P_PX], p[P_PY], p[P_PZ]]
    sh.vel = [p[P_VX], p[P_VY], p[P_VZ]]
    sh.acc = [p[P_AX], p[P_AY], p[P_AZ]]
    yaw = p[P_YAW]
    if fc.mode.name == "GUIDED":
        fc.guided.yaw_rad = yaw
    else:
        fc.mode.yaw = yaw  # type: ignore[attr-defined]
    fc.reference = ref = sh.reference(yaw, p[P_REF_YAW_RATE])
    if p[P_SS_ON] != 0.0:
        remember(fc.step_shaper.prev, ref)
    fc.effort = ControlEffort(io[IO_U1], io[IO_U1 + 1], io[IO_U1 + 2], io[IO_U1 + 3],
                              io[IO_PHID], io[IO_THD], yaw)
    w = (io[IO_M1], io[IO_M1 + 1], io[IO_M1 + 2], io[IO_M1 + 3])
    fc.mix = mixer_output(w, int(io[IO_FLAGS]))
    fc.omega_cmd = w
    q = p[P_QUIET]
    fc.land_detector.quiet_since_s = None if math.isnan(q) else q
    stats = fc.stats
    stats.ticks_airborne += int(io[IO_AIR])
    stats.ticks_saturated += int(io[IO_SAT])
    fc._fs_countdown -= k - 1
    fc.checks(fc.est)  # (the last tick's; the core stopped before any earlier was due)
