"""Flight modes, one class each, with ArduCopter's numbers and behaviour (SPEC §6).

A mode turns pilot/ground-station intent into this tick's :class:`Reference` for the
controller. Each says what it allows: arming in it, whether it needs a position
estimate, which setpoints it accepts. Modes read the flight controller's command state
through the :class:`FlightController` they are run by (as ArduCopter's modes read
``copter``) and never touch controllers, the mixer or the bridge.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

from mavquad.flightcore.laws.guidance import shaper_step
from mavquad.flightcore.mission import MissionCmd, MissionItem
from mavquad.flightcore.types import Reference, StateEstimate, Vec3, XyMode, ZMode

TAKEOFF_DONE_M = 0.1
"""A GUIDED take-off is complete (event "Takeoff complete") when the estimated height is
within this of its target [m]: the vehicle, not its reference, has arrived."""

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController


# --------------------------------------------------------------------------- shaping


@dataclass(slots=True)
class Shaper:
    """A moving reference point that chases a target with limited speed and acceleration
    (the "carrot" of a waypoint controller); gives position, velocity, acceleration."""

    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def reset(self, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.pos = list(pos)
        self.vel = list(vel)
        self.acc = [0.0, 0.0, 0.0]

    def step(
        self, target: Vec3, dt: float, speed_xy: float, speed_up: float, speed_dn: float,
        accel: float, vel_ff: Vec3 = (0.0, 0.0, 0.0),
    ) -> None:
        """Move toward ``target`` (or along ``vel_ff`` on axes where the target is NaN):
        ``laws.guidance.shaper_step``, which the vehicle core runs compiled."""
        shaper_step(self.pos, self.vel, self.acc, target[0], target[1], target[2], dt,
                    speed_xy, speed_up, speed_dn, accel, vel_ff[0], vel_ff[1], vel_ff[2])

    def reference(self, yaw_rad: float, yaw_rate_rads: float = 0.0) -> Reference:
        return Reference(
            xy_mode=XyMode.POSITION,
            z_mode=ZMode.POSITION,
            pos_nwu_m=(self.pos[0], self.pos[1], self.pos[2]),
            vel_nwu_ms=(self.vel[0], self.vel[1], self.vel[2]),
            acc_nwu_mss=(self.acc[0], self.acc[1], self.acc[2]),
            yaw_rad=yaw_rad,
            yaw_rate_rads=yaw_rate_rads,
        )


# --------------------------------------------------------------------------- base


class Mode:
    name: ClassVar[str]
    number: ClassVar[int]
    allows_arming: ClassVar[bool] = True
    needs_position: ClassVar[bool] = False
    accepts: ClassVar[frozenset[str]] = frozenset()
    """Setpoint kinds it takes: "position", "velocity", "attitude", "manual"."""
    is_landing: ClassVar[bool] = False
    """Disarm once landed."""
    needs_pilot: ClassVar[bool] = False
    """Flown from the sticks: without a pilot it takes the radio failsafe's action
    (flightcore/failsafe.py)."""
    manual_throttle: ClassVar[bool] = False
    """The throttle stick is the thrust (ArduCopter's has_manual_throttle: STABILIZE,
    ACRO): arming wants it low, a fence breach at zero throttle disarms."""

    def enter(self, fc: FlightController) -> str:
        """Prepare; return "" or why the mode cannot be entered now."""
        return ""

    def exit(self, fc: FlightController) -> None:
        """Leave the mode."""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        raise NotImplementedError

    def on_landed(self, fc: FlightController) -> bool:
        """The land detector fired; return True to disarm (landing modes do)."""
        return self.is_landing

    # shared pieces -----------------------------------------------------------------
    @staticmethod
    def idle(fc: FlightController, est: StateEstimate) -> Reference:
        """On the ground, armed, not taking off: rotors at spin-arm speed, level."""
        return Reference(thrust_n=fc.idle_thrust_n, yaw_rad=est.euler_rad[2])

    @staticmethod
    def manual_attitude(fc: FlightController, est: StateEstimate, dt: float) -> tuple[float, float]:
        """Roll/pitch setpoints from the sticks; advances the pilot's yaw target."""
        s = fc.sticks
        amax = fc.angle_max_rad
        fc.pilot_yaw_rad = pilot_yaw(fc, dt)
        # stick forward (pitch > 0) means nose down = positive thesis ϑ; roll right = +φ
        return s.roll * amax, s.pitch * amax


class StabilizeMode(Mode):
    name = "STABILIZE"
    number = 0
    needs_pilot = True
    manual_throttle = True
    accepts = frozenset({"manual", "attitude"})

    def enter(self, fc: FlightController) -> str:
        fc.pilot_yaw_rad = fc.est.euler_rad[2]
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        roll, pitch = self.manual_attitude(fc, est, dt)
        thrust = fc.throttle_to_thrust(fc.sticks.throttle if fc.sticks.present else 0.0)
        if fc.landed:
            # flying once the thrust could lift it (the land detector's threshold, as in
            # ACRO), so the supervisor and the land detector watch a stick-flown flight
            if thrust > 0.75 * fc.model.hover_thrust_n:
                fc.mark_flying()
            elif thrust < fc.idle_thrust_n:
                thrust = fc.idle_thrust_n
        return Reference(roll_rad=roll, pitch_rad=pitch, yaw_rad=fc.pilot_yaw_rad,
                         thrust_n=thrust)


class AltHoldMode(Mode):
    name = "ALT_HOLD"
    number = 2
    needs_pilot = True
    accepts = frozenset({"manual", "attitude"})

    def enter(self, fc: FlightController) -> str:
        fc.pilot_yaw_rad = fc.est.euler_rad[2]
        fc.shaper.reset(fc.est.pos_nwu_m, (0.0, 0.0, fc.est.vel_nwu_ms[2]))
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        roll, pitch = self.manual_attitude(fc, est, dt)
        climb = fc.sticks.climb_rate(fc.p("PILOT_SPD_UP"), fc.pilot_spd_dn_ms)
        if fc.landed and climb <= 0.0:
            fc.shaper.reset(est.pos_nwu_m)
            return self.idle(fc, est)
        fc.shaper.step((math.nan, math.nan, math.nan), dt, 0.0, fc.p("PILOT_SPD_UP"),
                       fc.pilot_spd_dn_ms, fc.p("WP_ACC"), (0.0, 0.0, climb))
        fc.mark_flying()
        r = fc.shaper.reference(fc.pilot_yaw_rad)
        r.xy_mode = XyMode.ATTITUDE
        r.roll_rad, r.pitch_rad = roll, pitch
        return r


def rate_reference(r: Reference, est: StateEstimate, rate_flu_rads: Vec3) -> Reference:
    """Make ``r`` a body-rate reference: XyMode.RATE with the rates, and the present
    attitude as the attitude setpoint (so the active controller's attitude loops, whose U1
    is still used, see no error)."""
    r.xy_mode = XyMode.RATE
    r.body_rate_flu_rads = rate_flu_rads
    r.roll_rad, r.pitch_rad, r.yaw_rad = est.euler_rad
    r.yaw_rate_rads = 0.0
    return r


def input_expo(v: float, expo: float) -> float:
    """ArduPilot's input_expo (AP_Math): stick ``v`` in [−1, 1] shaped by ``expo`` < 0.95,
    (1 − expo)·v / (1 − expo·|v|)."""
    v = max(-1.0, min(1.0, v))
    if expo < 0.95:
        return (1.0 - expo) * v / (1.0 - expo * abs(v))
    return v


class AcroMode(Mode):
    """The sticks as body rates, manual throttle (ArduCopter's ACRO, mode_acro.cpp:
    ModeAcro::run and get_pilot_desired_rates_rads with ACRO_TRAINER 0 and
    ACRO_OPTIONS "rate loop only": no self-levelling, no attitude hold overlay)."""

    name = "ACRO"
    number = 1
    needs_pilot = True
    manual_throttle = True
    accepts = frozenset({"manual"})

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        s = fc.sticks
        roll, pitch = s.roll, s.pitch
        n = math.hypot(roll, pitch)
        if n > 1.0:  # circular limit of the roll/pitch stick
            roll, pitch = roll / n, pitch / n
        rp = math.radians(fc.p("ACRO_RP_RATE"))
        rp_expo = fc.p("ACRO_RP_EXPO")
        # stick right → +p (right side down), forward → +q (nose down, FLU), yaw stick
        # right (clockwise) → −r (r is counter-clockwise positive in FLU)
        rates = (rp * input_expo(roll, rp_expo), rp * input_expo(pitch, rp_expo),
                 -math.radians(fc.p("ACRO_Y_RATE")) * input_expo(s.yaw, fc.p("ACRO_Y_EXPO")))
        thrust = fc.throttle_to_thrust(acro_throttle(fc))
        if fc.landed:
            if thrust > 0.75 * fc.model.hover_thrust_n:  # (the land detector's threshold)
                fc.mark_flying()
            elif thrust < fc.idle_thrust_n:
                thrust = fc.idle_thrust_n
        return rate_reference(Reference(thrust_n=thrust), est, rates)


def acro_throttle(fc: FlightController) -> float:
    """Mode::get_pilot_desired_throttle with ModeAcro::throttle_hover: the stick (0 without
    a pilot) through the expo that puts ACRO_THR_MID (when > 0) at mid stick. Here the
    hover throttle is 0.5 (``throttle_to_thrust``), so ACRO_THR_MID 0 is the identity."""
    t = fc.sticks.throttle if fc.sticks.present else 0.0
    mid = fc.p("ACRO_THR_MID")
    if mid <= 0.0:
        mid = 0.5
    expo = max(-0.5, min(1.0, -(mid - 0.5) / 0.375))
    return t * (1.0 - expo) + expo * t * t * t


class GuidedMode(Mode):
    """Position/velocity/attitude targets from a ground station or script (GUIDED)."""

    name = "GUIDED"
    number = 4
    needs_position = True
    accepts = frozenset({"position", "velocity", "attitude", "rate"})

    def enter(self, fc: FlightController) -> str:
        fc.hold_here()
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        g = fc.guided
        if fc.landed and not g.taking_off:
            fc.shaper.reset(est.pos_nwu_m)
            return self.idle(fc, est)
        now = fc.t_s
        if g.kind == "rate" and now - g.stamp_s > fc.p("GUID_TIMEOUT"):
            # ArduCopter (ModeGuided::angle_control_run): level, present heading, climb
            # rate zero; here that is an attitude target, which in its turn times out
            # into a position hold
            fc.event(4, "Guided rate setpoints timed out: levelling")
            g.kind = "attitude"
            g.roll_rad = g.pitch_rad = g.yaw_rate_rads = 0.0
            g.yaw_rad = est.euler_rad[2]
            g.thrust_frac = None
            g.climb_rate_ms = 0.0
            g.stamp_s = now
        if g.kind in ("velocity", "attitude") and now - g.stamp_s > fc.p("GUID_TIMEOUT"):
            # a setpoint stream that stops: hold position, as ArduCopter does
            fc.event(4, f"Guided {g.kind} setpoints timed out: holding position")
            fc.hold_here()
        if g.kind == "rate":
            r = fc.shaper_hold_alt(dt, g.climb_rate_ms)
            rate_reference(r, est, g.rate_flu_rads)
            if g.thrust_frac is not None:
                r.z_mode = ZMode.THRUST
                r.thrust_n = fc.throttle_to_thrust(g.thrust_frac)
            return r
        if g.kind == "attitude":
            r = fc.shaper_hold_alt(dt, g.climb_rate_ms)
            r.xy_mode = XyMode.ATTITUDE
            r.roll_rad, r.pitch_rad = g.roll_rad, g.pitch_rad
            if g.yaw_rate_rads != 0.0:  # a yaw rate turns the target until the next one
                g.yaw_rad = _wrap(g.yaw_rad + g.yaw_rate_rads * dt)
            r.yaw_rad = g.yaw_rad
            r.yaw_rate_rads = g.yaw_rate_rads
            if g.thrust_frac is not None:
                r.z_mode = ZMode.THRUST
                r.thrust_n = fc.throttle_to_thrust(g.thrust_frac)
            return r
        target = g.pos_nwu_m if g.kind == "position" else (math.nan, math.nan, math.nan)
        if g.kind == "velocity" and math.isfinite(g.pos_nwu_m[2]):
            target = (math.nan, math.nan, g.pos_nwu_m[2])
        fc.shaper.step(target, dt, fc.speed_xy, fc.p("WP_SPD_UP"), fc.p("WP_SPD_DN"),
                       fc.p("WP_ACC"), g.vel_nwu_ms)
        if g.taking_off and fc.shaper.pos[2] >= g.pos_nwu_m[2] - 0.05:
            g.taking_off = False
        if g.takeoff_to_announce and fc.est.pos_nwu_m[2] >= g.pos_nwu_m[2] - TAKEOFF_DONE_M:
            g.takeoff_to_announce = False
            fc.event(6, "Takeoff complete")
        if not fc.landed or fc.shaper.pos[2] > 0.2:
            fc.mark_flying()
        g.yaw_rad = fc.advance_yaw(g.yaw_rad, g.yaw_rate_rads, dt)
        return fc.shaper.reference(g.yaw_rad, g.yaw_rate_rads)


class LoiterMode(Mode):
    """Hold position; sticks move the target (LOITER)."""

    name = "LOITER"
    number = 5
    needs_pilot = True
    needs_position = True
    accepts = frozenset({"manual"})

    def enter(self, fc: FlightController) -> str:
        fc.hold_here()
        fc.pilot_yaw_rad = fc.est.euler_rad[2]
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        s = fc.sticks
        climb = s.climb_rate(fc.p("PILOT_SPD_UP"), fc.pilot_spd_dn_ms)
        if fc.landed and climb <= 0.0:
            fc.shaper.reset(est.pos_nwu_m)
            fc.guided.pos_nwu_m = tuple(est.pos_nwu_m)  # type: ignore[assignment]
            return self.idle(fc, est)
        fc.mark_flying()
        fc.pilot_yaw_rad = pilot_yaw(fc, dt)
        speed = fc.p("LOIT_SPEED_MS")
        psi = est.euler_rad[2]
        # stick forward → along the heading; stick right → to the right (−y in FLU)
        vb_x, vb_y = s.pitch * speed, -s.roll * speed
        vx = math.cos(psi) * vb_x - math.sin(psi) * vb_y
        vy = math.sin(psi) * vb_x + math.cos(psi) * vb_y
        if abs(s.pitch) > 0.05 or abs(s.roll) > 0.05 or abs(climb) > 0.0:
            fc.shaper.step((math.nan, math.nan, math.nan), dt, speed, fc.p("PILOT_SPD_UP"),
                           fc.pilot_spd_dn_ms, fc.p("WP_ACC"), (vx, vy, climb))
            fc.guided.pos_nwu_m = tuple(fc.shaper.pos)  # type: ignore[assignment]
        else:
            fc.shaper.step(fc.guided.pos_nwu_m, dt, speed, fc.p("PILOT_SPD_UP"),
                           fc.pilot_spd_dn_ms, fc.p("WP_ACC"))
        return fc.shaper.reference(fc.pilot_yaw_rad)


class BrakeMode(Mode):
    """Stop as fast as allowed and hold there (BRAKE)."""

    name = "BRAKE"
    number = 17
    needs_position = True
    allows_arming = False

    def enter(self, fc: FlightController) -> str:
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
        self.yaw = fc.est.euler_rad[2]
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        if fc.landed:
            return self.idle(fc, est)
        # target = where it is going: the shaper then decelerates at WP_ACC
        fc.shaper.step((math.nan, math.nan, math.nan), dt, fc.speed_xy, fc.p("WP_SPD_UP"),
                       fc.p("WP_SPD_DN"), 2.0 * fc.p("WP_ACC"))
        return fc.shaper.reference(self.yaw)


class LandMode(Mode):
    name = "LAND"
    number = 9
    allows_arming = False
    is_landing = True
    no_gps = False
    """True while landing without a position estimate (see :meth:`run`)."""

    def enter(self, fc: FlightController) -> str:
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
        self.xy = (fc.est.pos_nwu_m[0], fc.est.pos_nwu_m[1])
        self.yaw = fc.est.euler_rad[2]
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        if fc.landed:
            return self.idle(fc, est)
        if not est.position_ok:
            # ArduCopter's land without GPS (mode_land.cpp nogps_run): no horizontal
            # position control, level (or the pilot's roll/pitch), descending as usual
            self.no_gps = True
            roll, pitch = self.manual_attitude(fc, est, dt)
            r = fc.descend((math.nan, math.nan), self.yaw, dt)
            r.xy_mode = XyMode.ATTITUDE
            r.roll_rad, r.pitch_rad = roll, pitch
            return r
        if self.no_gps:  # position back: hold where it is now
            self.no_gps = False
            fc.shaper.reset(est.pos_nwu_m, est.vel_nwu_ms)
            self.xy = (est.pos_nwu_m[0], est.pos_nwu_m[1])
        return fc.descend(self.xy, self.yaw, dt)


def rtl_target(fc: FlightController) -> tuple[Vec3, bool]:
    """Where RTL goes (x, y NWU [m], z: the point's altitude above the local origin, or
    home's), as ArduCopter's AP_Rally::calc_best_rally_or_home_location: the nearest rally
    point inside the enabled fences (AP_Rally_Copter::is_valid drops the others), ignored
    when all are farther than RALLY_LIMIT_KM (home is used then) or when RALLY_INCL_HOME
    is set and home is nearer. Returns (target, is a rally point)."""
    home = fc.home_nwu_m
    cfg = fc.fence_config()
    pts = [p for p in fc.rally_points_nwu_m if fc.fence.destination_within(cfg, p, home)]
    if not pts:
        return home, False
    x, y, _ = fc.est.pos_nwu_m
    best = min(pts, key=lambda p: math.hypot(p[0] - x, p[1] - y))
    d = math.hypot(best[0] - x, best[1] - y)
    limit_m = fc.p("RALLY_LIMIT_KM") * 1000.0
    if limit_m > 0.0 and d > limit_m:
        return home, False
    if fc.p("RALLY_INCL_HOME") != 0 and math.hypot(home[0] - x, home[1] - y) <= d:
        return home, False
    return best, True


class RtlMode(Mode):
    """Climb to RTL_ALT_M (or the rally point's altitude if higher), fly to home or the
    nearest rally point (:func:`rtl_target`), land (RTL)."""

    name = "RTL"
    number = 6
    needs_position = True
    allows_arming = False
    is_landing = True

    def enter(self, fc: FlightController) -> str:
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
        self.target, rally = rtl_target(fc)
        # (RTL_ALT_M above home, as ArduCopter's RTL_ALT)
        self.alt = max(fc.home_nwu_m[2] + fc.p("RTL_ALT_M"), fc.est.pos_nwu_m[2],
                       self.target[2] if rally else -math.inf)
        self.phase = "climb"
        self.yaw = fc.est.euler_rad[2]
        if rally:
            fc.event(6, "RTL: going to rally point")
        return ""

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        if fc.landed:
            return self.idle(fc, est)
        tx, ty = self.target[0], self.target[1]
        if self.phase == "climb":
            target = (fc.shaper.pos[0], fc.shaper.pos[1], self.alt)
            if est.pos_nwu_m[2] >= self.alt - 0.3:
                self.phase = "return"
        elif self.phase == "return":
            target = (tx, ty, self.alt)
            if math.hypot(est.pos_nwu_m[0] - tx, est.pos_nwu_m[1] - ty) < 0.5:
                self.phase = "land"
        else:
            return fc.descend((tx, ty), self.yaw, dt)
        fc.shaper.step(target, dt, fc.speed_xy, fc.p("WP_SPD_UP"), fc.p("WP_SPD_DN"),
                       fc.p("WP_ACC"))
        return fc.shaper.reference(self.yaw)


class AutoMode(Mode):
    """Fly the stored mission (AUTO)."""

    name = "AUTO"
    number = 3
    needs_position = True
    allows_arming = False

    def enter(self, fc: FlightController) -> str:
        if not fc.mission_items:
            return "no mission"
        fc.shaper.reset(fc.est.pos_nwu_m, fc.est.vel_nwu_ms)
        self.yaw = fc.est.euler_rad[2]
        """AUTO's yaw target [rad]: the heading at entry, a waypoint's param4, turned to a
        CONDITION_YAW heading at its rate (``fc.advance_yaw``, every tick)."""
        fc.guided.yaw_target_rad = None  # (a turn GUIDED had not finished is not AUTO's)
        self.jumps_done: dict[int, int] = {}
        self.start_item(fc, fc.mission_current)
        return ""

    def start_item(self, fc: FlightController, seq: int) -> None:
        """Begin item ``seq``, running DO_ items at once until a NAV item."""
        items = fc.mission_items
        guard = 0
        while 0 <= seq < len(items) and not items[seq].is_nav and guard < 1000:
            it = items[seq]
            guard += 1
            if it.cmd == MissionCmd.DO_CHANGE_SPEED:
                if math.isfinite(it.param2) and it.param2 > 0:
                    fc.speed_xy = it.param2
                fc.mission_reached(seq)
                seq += 1
            elif it.cmd == MissionCmd.DO_JUMP:
                done = self.jumps_done.get(seq, 0)
                if it.param2 < 0 or done < it.param2:
                    self.jumps_done[seq] = done + 1
                    seq = int(it.param1)
                else:
                    seq += 1
            else:
                seq += 1
        fc.mission_current = seq
        self.item: MissionItem | None = items[seq] if 0 <= seq < len(items) else None
        self.hold_until: float | None = None
        self.sub: Mode | None = None
        if self.item is None:
            fc.event(6, "Mission complete: holding position")
            fc.hold_here()
            return
        fc.event(6, f"Mission: {seq} {self.item.cmd.name}")
        if self.item.cmd == MissionCmd.NAV_RETURN_TO_LAUNCH:
            self.sub = RtlMode()
            self.sub.enter(fc)
        elif self.item.cmd == MissionCmd.NAV_LAND:
            self.sub = None
            p = self.item.pos_nwu_m
            self.land_xy = (p[0], p[1]) if math.isfinite(p[0]) and math.isfinite(p[1]) \
                else (fc.est.pos_nwu_m[0], fc.est.pos_nwu_m[1])
            self.land_phase = "approach"
        if math.isfinite(self.item.param4) and self.item.cmd == MissionCmd.NAV_WAYPOINT:
            self.yaw = self.item.param4
            fc.guided.yaw_target_rad = None  # (the waypoint's yaw replaces a CONDITION_YAW)

    def on_landed(self, fc: FlightController) -> bool:
        """Landing items end on touchdown: mark them reached and disarm."""
        it = self.item
        if it is not None and it.cmd in (MissionCmd.NAV_LAND, MissionCmd.NAV_RETURN_TO_LAUNCH):
            self._next(fc)
            return True
        return False

    def _next(self, fc: FlightController) -> None:
        fc.mission_reached(fc.mission_current)
        self.start_item(fc, fc.mission_current + 1)

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        it = self.item
        if fc.guided.yaw_target_rad is not None:  # a CONDITION_YAW turn, at its rate
            self.yaw = fc.advance_yaw(self.yaw, 0.0, dt)
        if it is None:
            if fc.landed:
                return self.idle(fc, est)
            fc.shaper.step(fc.guided.pos_nwu_m, dt, fc.speed_xy, fc.p("WP_SPD_UP"),
                           fc.p("WP_SPD_DN"), fc.p("WP_ACC"))
            return fc.shaper.reference(self.yaw)
        if self.sub is not None:
            return self.sub.run(fc, est, dt)
        pos = est.pos_nwu_m
        if it.cmd == MissionCmd.NAV_TAKEOFF:
            alt = it.pos_nwu_m[2]
            if fc.landed:
                fc.shaper.reset(pos)
            fc.mark_flying()
            target = (fc.shaper.pos[0], fc.shaper.pos[1], alt)
            if pos[2] >= alt - 0.3:
                self._next(fc)
        elif it.cmd == MissionCmd.NAV_LAND:
            if self.land_phase == "approach":
                target = (self.land_xy[0], self.land_xy[1], fc.shaper.pos[2])
                if math.hypot(pos[0] - self.land_xy[0], pos[1] - self.land_xy[1]) < 0.5:
                    self.land_phase = "descend"
            else:
                return fc.descend(self.land_xy, self.yaw, dt)
        else:  # NAV_WAYPOINT, NAV_LOITER_TIME
            target = it.pos_nwu_m
            radius = it.param2 if it.cmd == MissionCmd.NAV_WAYPOINT and it.param2 > 0 \
                else fc.p("WP_RADIUS_M")
            d = math.dist(pos, target)
            if self.hold_until is None and d <= radius:
                self.hold_until = fc.t_s + max(0.0, it.param1)
            if self.hold_until is not None and fc.t_s >= self.hold_until:
                self._next(fc)
        if fc.landed and it.cmd != MissionCmd.NAV_TAKEOFF:
            return self.idle(fc, est)
        fc.shaper.step(target, dt, fc.speed_xy, fc.p("WP_SPD_UP"), fc.p("WP_SPD_DN"),
                       fc.p("WP_ACC"))
        return fc.shaper.reference(self.yaw)


class ScriptMode(Mode):
    """Not a MAVLink mode: a reference given as a function of time, for the step
    scenarios and tests that exercise a controller directly."""

    name = "SCRIPT"
    number = 99
    allows_arming = True

    def __init__(self, reference: Callable[[float], Reference]) -> None:
        self.reference = reference

    def run(self, fc: FlightController, est: StateEstimate, dt: float) -> Reference:
        fc.mark_flying()
        return self.reference(fc.t_s)


MODES: dict[str, type[Mode]] = {
    m.name: m
    for m in (StabilizeMode, AcroMode, AltHoldMode, AutoMode, GuidedMode, LoiterMode,
              RtlMode, LandMode, BrakeMode)
}
MODE_BY_NUMBER: dict[int, type[Mode]] = {m.number: m for m in MODES.values()}


def pilot_yaw(fc: FlightController, dt: float) -> float:
    """The pilot's yaw target advanced by the yaw stick. The stick is pilot convention
    (right = clockwise, as MANUAL_CONTROL.r and RC yaw), ψ is counter-clockwise: hence −."""
    return _wrap(fc.pilot_yaw_rad - fc.sticks.yaw * fc.pilot_y_rate_rads * dt)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
