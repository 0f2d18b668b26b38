"""The setpoint-step shaping stage between the flight mode and the controller.

A mode that holds a position or an attitude and then jumps to a new one (a scripted step,
a SET_ATTITUDE_TARGET or stick jump in an attitude mode) asks the controller for a true
step, which no vehicle can follow: the laws saturate, and how fast they settle is set by
their gains alone. This stage sees the jump and replaces it by the time-optimal
rest-to-rest trajectory of :mod:`mavquad.flightcore.laws.shaping` within the ``SHP_*`` limits (a
fraction below the physical ones), with its velocity and acceleration (for attitude: rate
and angular acceleration) as the laws' feed-forward. The laws then track a reachable
trajectory and settle close to the time-optimal bound (``tools/bounds.py``).

What it acts on, per channel (horizontal position, z, roll, pitch, yaw):

- a jump of the raw setpoint from one tick to the next by more than ``POS_JUMP_M`` /
  ``ANG_JUMP_RAD``, in the same control mode (x/y POSITION for position, ATTITUDE for
  roll/pitch, any but RATE for yaw, z POSITION for z), while the raw setpoint is at rest
  before and after (no velocity, acceleration or yaw-rate feed-forward): references that
  already move smoothly (waypoints, GUIDED targets through the mode's own shaper, velocity
  commands, pilot yaw rates) are never touched;
- a move is planned once, rest to rest, from the old setpoint to the new; while it runs,
  a change of the raw target or of the control mode, or disarming, ends it and the raw
  setpoint passes through unchanged (today's behaviour, without shaping);
- the planned acceleration is the laws' acceleration feed-forward (the command), and the
  position and velocity reference is what that command gives through the lag between a
  commanded and a reached acceleration (``SHP_TAU``: the 20 ms rotor lag; ``SHP_XY_TAU``
  for x/y: the time the attitude loop takes to tilt), so that the vehicle can follow the
  reference exactly; the move ends ``LAG_SPAN`` lags after the plan, when that reference
  has converged onto the target.

Off (``SHP_ENABLE`` = 0, the thesis preset) it is one attribute test per tick. The
``thesis`` preset keeps it off so that the thesis's figures stay the thesis's.
"""

from __future__ import annotations

import math
from typing import ClassVar

from mavquad.flightcore.laws.common import wrap_pi
from mavquad.flightcore.laws.shaping import lag_step, plan, sample, z_limits
from mavquad.flightcore.params import ParamDef, ParamStore
from mavquad.flightcore.types import Reference, XyMode, ZMode

POS_JUMP_M = 0.05
"""A position setpoint that jumps by more than this in one tick [m] is shaped."""
ANG_JUMP_RAD = 0.02
"""An attitude setpoint that jumps by more than this in one tick [rad] is shaped."""
LAG_SPAN = 10.0
"""A move ends this many lags (τ) after its plan: its reference is then e^(−10) (5e-5) of
the lag's deficit from the target."""
SUP_RATE_SHARE = 0.75
"""An attitude move never plans an angular rate above this share of SUP_RATE_MAX (the
supervisor stops the motors beyond it): its acceleration limit is lowered to
(share·SUP_RATE_MAX)²/|step| where that is less, which bounds the peak rate of any
rest-to-rest move (v² ≤ a·|step|). At the default SUP_RATE_MAX (20 rad/s) no tuned step
is touched (their peaks are under 7 rad/s); at its floor (6 rad/s) a full-stick reversal
is planned at 4.5 rad/s."""
_TARGET_TOL = 1e-9
"""How far [m or rad] the raw target may move while a move runs (else: passed through)."""

_POSITION, _ATTITUDE, _RATE = XyMode.POSITION, XyMode.ATTITUDE, XyMode.RATE
_ZPOS = ZMode.POSITION

# tuned: the limits at 85-92 % of what the default airframe gives (tools/bounds.py:
# roll/pitch 97.8 rad/s², yaw 11.75 rad/s², climb 9.91 / brake 9.81 m/s², horizontal
# g·tan 35° = 6.87 m/s² at the default ATC_ANGLE_MAX), the rest left to the feedback (a
# roll/pitch move touches the rotor limits for < 0.06 s). The jerks set how fast the
# acceleration command ramps: roll/pitch in 6 ms, yaw in 70 ms, z in 0.17 s, x/y in 31 ms
# (the 0.2 s tilt lag SHP_XY_TAU smooths that one); the slower the ramp, the smaller the
# tick-to-tick rotor change ("chatter" of ``mavquad step``) and the longer the move
# (about one ramp). SHP_TAU is the rotor lag; SHP_XY_TAU the attitude loop's tilt lag as
# a first-order lag, fitted on the x/y steps (0.15 s leaves 3-4 % overshoot on x/y for
# backstepping and SMC, 0.25 s slows them by 10 %).
SHAPING_TUNED = {
    "SHP_ENABLE": 1.0,
    "SHP_XY_ACC": 6.2, "SHP_XY_JERK": 200.0, "SHP_XY_TAU": 0.2,
    "SHP_Z_ACC_UP": 8.5, "SHP_Z_ACC_DN": 8.5, "SHP_Z_JERK": 50.0,
    "SHP_RP_ACC": 90.0, "SHP_RP_JERK": 15000.0, "SHP_Y_ACC": 10.5, "SHP_Y_JERK": 150.0,
    "SHP_TAU": 0.02,
}
SHAPING_THESIS = {"SHP_ENABLE": 0.0}
"""The thesis's references are unshaped steps: shaping off, the limits left as they are."""


def shaping_param_defs() -> list[ParamDef]:
    """SHP_*: the step shaper's switch and limits (the emulator's own names, SI units)."""
    t = SHAPING_TUNED
    return [
        ParamDef("SHP_ENABLE", t["SHP_ENABLE"], 0, 1, "",
                 "Shape position/attitude setpoint steps into time-optimal trajectories: "
                 "0 off (thesis preset), 1 on", is_int=True),
        ParamDef("SHP_XY_ACC", t["SHP_XY_ACC"], 0.1, 50.0, "m/s^2",
                 "Step shaping: horizontal acceleration limit"),
        ParamDef("SHP_XY_JERK", t["SHP_XY_JERK"], 0.1, 10000.0, "m/s^3",
                 "Step shaping: horizontal jerk limit"),
        ParamDef("SHP_XY_TAU", t["SHP_XY_TAU"], 0.0, 1.0, "s",
                 "Step shaping: lag of the horizontal acceleration behind its command"),
        ParamDef("SHP_Z_ACC_UP", t["SHP_Z_ACC_UP"], 0.1, 50.0, "m/s^2",
                 "Step shaping: upward acceleration limit (climb start, descent end)"),
        ParamDef("SHP_Z_ACC_DN", t["SHP_Z_ACC_DN"], 0.1, 50.0, "m/s^2",
                 "Step shaping: downward acceleration limit (climb end, descent start)"),
        ParamDef("SHP_Z_JERK", t["SHP_Z_JERK"], 0.1, 10000.0, "m/s^3",
                 "Step shaping: vertical jerk limit"),
        ParamDef("SHP_RP_ACC", t["SHP_RP_ACC"], 0.1, 1000.0, "rad/s^2",
                 "Step shaping: roll/pitch angular acceleration limit"),
        ParamDef("SHP_RP_JERK", t["SHP_RP_JERK"], 1.0, 100000.0, "rad/s^3",
                 "Step shaping: roll/pitch angular jerk limit"),
        ParamDef("SHP_Y_ACC", t["SHP_Y_ACC"], 0.1, 1000.0, "rad/s^2",
                 "Step shaping: yaw angular acceleration limit"),
        ParamDef("SHP_Y_JERK", t["SHP_Y_JERK"], 1.0, 100000.0, "rad/s^3",
                 "Step shaping: yaw angular jerk limit"),
        ParamDef("SHP_TAU", t["SHP_TAU"], 0.0, 1.0, "s",
                 "Step shaping: lag of the vertical and angular accelerations behind their "
                 "commands (the rotor lag)"),
    ]


class _Move:
    """One channel's running move: the plan, its start time [s], start and target."""

    __slots__ = ("plan", "t0", "start", "target", "ux", "uy", "tau", "end", "p", "v", "a",
                 "t_next", "v_next")

    def __init__(self, pl: tuple[float, ...], t0: float, start: tuple[float, ...],
                 target: tuple[float, ...], tau: float, ux: float = 1.0,
                 uy: float = 0.0) -> None:
        self.plan = pl
        self.t0 = t0
        self.start = start
        self.target = target
        self.ux, self.uy = ux, uy
        self.tau = tau
        self.end = t0 + pl[6] + LAG_SPAN * tau
        self.p = self.v = self.a = 0.0
        """The lagged trajectory along the move, from its start [m or rad, /s, /s²]."""
        self.t_next = self.v_next = math.nan
        """The plan's velocity at the end of the last tick (the next tick's start)."""

    def next(self, t: float, dt: float) -> tuple[float, float, float]:
        """(position, velocity) of the reference at ``t`` [s] along the move and the
        acceleration command over the next ``dt`` [s]; advances the lagged state."""
        # the plan's mean acceleration over the tick: the lagged velocity then matches
        # the plan's at every tick and ends at rest exactly (a sample at the tick's start
        # would be off by up to a·dt at each of the plan's acceleration switches)
        tau = t - self.t0
        v0 = self.v_next if tau == self.t_next else sample(self.plan, tau)[1]
        self.t_next = tau + dt
        self.v_next = sample(self.plan, self.t_next)[1]
        u = (self.v_next - v0) / dt
        p, v = self.p, self.v
        self.p, self.v, self.a = lag_step(p, v, self.a, u, dt, self.tau)
        return p, v, u


class StepShaper:
    """The stage (module docstring); ``shape`` once per tick, between mode and controller.
    Gains-like: ``param_defs``, ``preset``, ``configure`` as the controllers'."""

    name = "step shaping"
    PRESETS: ClassVar[dict[str, dict[str, float]]] = {"tuned": SHAPING_TUNED,
                                                      "thesis": SHAPING_THESIS}

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.configure()

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        return shaping_param_defs()

    @classmethod
    def preset(cls, preset: str) -> dict[str, float] | None:
        values = cls.PRESETS.get(preset)
        return None if values is None else dict(values)

    def configure(self) -> None:
        """Read the SHP_* parameters (at start and after any of them changes)."""
        p = self.params
        self.enabled = p["SHP_ENABLE"] != 0
        self.xy = (p["SHP_XY_ACC"], p["SHP_XY_JERK"], p["SHP_XY_TAU"])
        self.z = (p["SHP_Z_ACC_UP"], p["SHP_Z_ACC_DN"], p["SHP_Z_JERK"])
        self.rp = (p["SHP_RP_ACC"], p["SHP_RP_JERK"])
        self.yaw = (p["SHP_Y_ACC"], p["SHP_Y_JERK"])
        self.tau = p["SHP_TAU"]
        self.reset()  # (a move under the old limits, or a stale setpoint, is not kept)

    def reset(self) -> None:
        """Forget the last setpoint and end every move."""
        self.prev = Reference()
        """The raw setpoint of the last tick (its fields copied in place)."""
        self.spare = Reference()
        self.out = Reference()
        """The shaped reference handed on while a move runs (rewritten every tick)."""
        """(swapped with ``prev`` every tick: no allocation)"""
        self.seen = False
        self.h = self.v = self.roll = self.pitch = self.yw = None  # type: _Move | None
        self.active = False

    # ------------------------------------------------------------------ per tick
    def shape(self, ref: Reference, t_s: float, dt_s: float, armed: bool) -> Reference:
        """The reference the controller gets this tick [SI] at time ``t_s`` (the loop
        period ``dt_s``): ``ref`` itself unless a move runs (then a shaped copy; ``ref`` is
        never changed)."""
        prev, keep = self.prev, self.spare
        if not self.active and ref.pos_nwu_m == prev.pos_nwu_m \
                and ref.roll_rad == prev.roll_rad and ref.pitch_rad == prev.pitch_rad \
                and ref.yaw_rad == prev.yaw_rad and ref.xy_mode is prev.xy_mode \
                and ref.z_mode is prev.z_mode and self.seen:
            # the hold of a setpoint (most ticks): nothing jumped, nothing to remember
            # but the feed-forward fields the detection also reads
            prev.vel_nwu_ms, prev.acc_nwu_mss = ref.vel_nwu_ms, ref.acc_nwu_mss
            prev.yaw_rate_rads = ref.yaw_rate_rads
            return ref
        remember(keep, ref)  # (the raw fields, kept in place: modes may reuse one object)
        self.prev, self.spare = keep, prev
        first = not self.seen
        self.seen = True
        if not armed or first:
            if self.active:
                self.h = self.v = self.roll = self.pitch = self.yw = None
                self.active = False
            return ref
        self._detect(prev, ref, t_s)
        if not self.active:
            return ref
        return self._apply(ref, t_s, dt_s)

    def _detect(self, prev: Reference, ref: Reference, t: float) -> None:
        """Start a move where a channel's raw setpoint jumped (module docstring)."""
        p, q = prev.pos_nwu_m, ref.pos_nwu_m
        if abs(q[0] - p[0]) + abs(q[1] - p[1]) <= POS_JUMP_M \
                and abs(q[2] - p[2]) <= POS_JUMP_M \
                and abs(ref.roll_rad - prev.roll_rad) <= ANG_JUMP_RAD \
                and abs(ref.pitch_rad - prev.pitch_rad) <= ANG_JUMP_RAD \
                and abs(ref.yaw_rad - prev.yaw_rad) <= ANG_JUMP_RAD:
            return  # (a smoothly moving setpoint: no jump anywhere; |·|1 ≥ |·|2)
        xy, zm = ref.xy_mode, ref.z_mode
        if xy == _POSITION and prev.xy_mode == _POSITION and self.h is None:
            dx, dy = q[0] - p[0], q[1] - p[1]
            d = math.hypot(dx, dy)
            if d > POS_JUMP_M and _still2(prev) and _still2(ref):
                acc, jerk, tau = self.xy
                self.h = _Move(plan(d, acc, acc, jerk), t, (p[0], p[1]), (q[0], q[1]), tau,
                               dx / d, dy / d)
        if zm == _ZPOS and prev.z_mode == _ZPOS and self.v is None:
            dz = q[2] - p[2]
            if abs(dz) > POS_JUMP_M and _still_z(prev) and _still_z(ref):
                up, dn, jerk = self.z
                a_acc, a_brk = z_limits(dz, up, dn)
                self.v = _Move(plan(dz, a_acc, a_brk, jerk), t, (p[2],), (q[2],), self.tau)
        if xy == _ATTITUDE and prev.xy_mode == _ATTITUDE:
            acc, jerk = self.rp
            d = ref.roll_rad - prev.roll_rad
            if self.roll is None and abs(d) > ANG_JUMP_RAD:
                a = self._rate_capped(acc, d)
                self.roll = _Move(plan(d, a, a, jerk), t, (prev.roll_rad,), (ref.roll_rad,),
                                  self.tau)
            d = ref.pitch_rad - prev.pitch_rad
            if self.pitch is None and abs(d) > ANG_JUMP_RAD:
                a = self._rate_capped(acc, d)
                self.pitch = _Move(plan(d, a, a, jerk), t, (prev.pitch_rad,),
                                   (ref.pitch_rad,), self.tau)
        if xy != _RATE and prev.xy_mode != _RATE and self.yw is None \
                and ref.yaw_rate_rads == 0.0 and prev.yaw_rate_rads == 0.0:
            dpsi = wrap_pi(ref.yaw_rad - prev.yaw_rad)
            if abs(dpsi) > ANG_JUMP_RAD:
                acc, jerk = self.yaw
                a = self._rate_capped(acc, dpsi)
                self.yw = _Move(plan(dpsi, a, a, jerk), t, (prev.yaw_rad,),
                                (ref.yaw_rad,), self.tau)
        self.active = not (self.h is None and self.v is None and self.roll is None
                           and self.pitch is None and self.yw is None)

    def _rate_capped(self, acc: float, step: float) -> float:
        """The angular acceleration limit [rad/s²] for an attitude move over ``step``
        [rad]: ``acc``, lowered so the move's peak rate stays under SUP_RATE_SHARE of
        SUP_RATE_MAX (read now: it is not a shaping parameter)."""
        v_max = SUP_RATE_SHARE * self.params["SUP_RATE_MAX"]
        return min(acc, v_max * v_max / abs(step))

    def _apply(self, ref: Reference, t: float, dt: float) -> Reference:
        """The shaped copy of ``ref``; ends the moves that are over or overtaken."""
        out = self.out
        _copy(out, ref)
        pos, vel, acc = list(ref.pos_nwu_m), list(ref.vel_nwu_ms), list(ref.acc_nwu_mss)
        m = self.h
        if m is not None:
            q = ref.pos_nwu_m
            if ref.xy_mode != _POSITION or abs(q[0] - m.target[0]) > _TARGET_TOL \
                    or abs(q[1] - m.target[1]) > _TARGET_TOL or t >= m.end:
                self.h = None
            else:
                s, sv, sa = m.next(t, dt)
                pos[0], pos[1] = m.start[0] + m.ux * s, m.start[1] + m.uy * s
                vel[0], vel[1] = m.ux * sv, m.uy * sv
                acc[0], acc[1] = m.ux * sa, m.uy * sa
        m = self.v
        if m is not None:
            if ref.z_mode != _ZPOS or abs(ref.pos_nwu_m[2] - m.target[0]) > _TARGET_TOL \
                    or t >= m.end:
                self.v = None
            else:
                s, vel[2], acc[2] = m.next(t, dt)
                pos[2] = m.start[0] + s
        out.pos_nwu_m, out.vel_nwu_ms, out.acc_nwu_mss = (
            (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]))
        m = self.roll
        if m is not None:
            if ref.xy_mode != _ATTITUDE or abs(ref.roll_rad - m.target[0]) > _TARGET_TOL \
                    or t >= m.end:
                self.roll = None
            else:
                s, out.roll_rate_rads, out.roll_acc_rads2 = m.next(t, dt)
                out.roll_rad = m.start[0] + s
        m = self.pitch
        if m is not None:
            if ref.xy_mode != _ATTITUDE or abs(ref.pitch_rad - m.target[0]) > _TARGET_TOL \
                    or t >= m.end:
                self.pitch = None
            else:
                s, out.pitch_rate_rads, out.pitch_acc_rads2 = m.next(t, dt)
                out.pitch_rad = m.start[0] + s
        m = self.yw
        if m is not None:
            if ref.xy_mode == _RATE or ref.yaw_rate_rads != 0.0 \
                    or abs(wrap_pi(ref.yaw_rad - m.target[0])) > _TARGET_TOL or t >= m.end:
                self.yw = None
            else:
                s, out.yaw_rate_rads, out.yaw_acc_rads2 = m.next(t, dt)
                out.yaw_rad = wrap_pi(m.start[0] + s)
        self.active = not (self.h is None and self.v is None and self.roll is None
                           and self.pitch is None and self.yw is None)
        return out if self.active else ref  # (every move over or overtaken: the raw one)


def _copy(dst: Reference, src: Reference) -> None:
    """Every field of ``src`` into ``dst`` (no allocation)."""
    dst.xy_mode, dst.z_mode = src.xy_mode, src.z_mode
    dst.pos_nwu_m, dst.vel_nwu_ms, dst.acc_nwu_mss = src.pos_nwu_m, src.vel_nwu_ms, src.acc_nwu_mss
    dst.roll_rad, dst.pitch_rad, dst.yaw_rad = src.roll_rad, src.pitch_rad, src.yaw_rad
    dst.yaw_rate_rads, dst.thrust_n = src.yaw_rate_rads, src.thrust_n
    dst.body_rate_flu_rads = src.body_rate_flu_rads
    dst.roll_rate_rads, dst.pitch_rate_rads = src.roll_rate_rads, src.pitch_rate_rads
    dst.roll_acc_rads2, dst.pitch_acc_rads2 = src.roll_acc_rads2, src.pitch_acc_rads2
    dst.yaw_acc_rads2 = src.yaw_acc_rads2


def remember(dst: Reference, src: Reference) -> None:
    """Copy the fields the detection reads (tuples and floats: shared, not copied)."""
    dst.xy_mode, dst.z_mode = src.xy_mode, src.z_mode
    dst.pos_nwu_m, dst.vel_nwu_ms, dst.acc_nwu_mss = src.pos_nwu_m, src.vel_nwu_ms, src.acc_nwu_mss
    dst.roll_rad, dst.pitch_rad = src.roll_rad, src.pitch_rad
    dst.yaw_rad, dst.yaw_rate_rads = src.yaw_rad, src.yaw_rate_rads


def _still2(r: Reference) -> bool:
    """No horizontal velocity or acceleration feed-forward: a setpoint at rest."""
    v, a = r.vel_nwu_ms, r.acc_nwu_mss
    return v[0] == 0.0 and v[1] == 0.0 and a[0] == 0.0 and a[1] == 0.0


def _still_z(r: Reference) -> bool:
    """No vertical velocity or acceleration feed-forward."""
    return r.vel_nwu_ms[2] == 0.0 and r.acc_nwu_mss[2] == 0.0
