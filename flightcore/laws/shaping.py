"""Reference shaping: a setpoint step turned into a near-time-optimal trajectory.

When a position or attitude setpoint jumps, the vehicle cannot follow a true step: its
acceleration is bounded (rotor speeds, tilt limit) and so is its jerk (rotor lag, the time
to tilt). The fastest rest-to-rest move over a distance D with the acceleration bounded by
``a_acc`` while accelerating and ``a_brk`` while braking, and the jerk bounded by ``jerk``,
is the jerk-limited bang-bang ("S-curve" without a cruise phase)::

    jerk:  +j  0  −j | −j  0  +j
           tj1 ta1 tj1 | tj2 ta2 tj2

reaching the peak speed V at the switch. :func:`plan` computes it once, when the step
arrives; :func:`sample` evaluates position, velocity and acceleration at any time since
the start (exactly, piece by piece), which the control laws track with their existing
feed-forward inputs (ẋd, ẍd). With the limits a fraction below the physical ones, the
laws keep authority to correct and the move takes 1/√fraction of the bang-bang bound of
``tools/bounds.py`` plus about one jerk ramp.

ArduCopter shapes its setpoints with acceleration and jerk limits too (AC_PosControl's
``input_pos_vel_accel_xy``/``_z`` and AC_AttitudeControl's ``input_euler_angle_*``, over
``shape_pos_vel_accel`` and ``sqrt_controller`` of libraries/AP_Math/control.cpp); it
shapes on line, every tick, from any state. Here the move is planned once, rest to rest,
which is exactly time-optimal for the given limits and costs nothing per tick but an
evaluation of a few polynomials.

Plain functions over floats using ``math`` only (``numba.njit`` compiles them as they
are); a plan is a tuple of floats, kept by the caller.
"""

from __future__ import annotations

import math

PLAN_SIZE = 8
"""A plan: (sign, tj1, ta1, tj2, ta2, jerk, duration_s, distance)."""

_BISECT_STEPS = 60


def _phase(v: float, a_max: float, jerk: float) -> tuple[float, float]:
    """(tj, ta) [s] of the half-move that changes the speed by ``v`` [unit/s] from or to
    rest with |acceleration| ≤ ``a_max`` [unit/s²] and |jerk| ≤ ``jerk`` [unit/s³]: a
    trapezoid of acceleration (ramp tj, hold ta, ramp tj), a triangle if too short."""
    tj = a_max / jerk
    if v >= a_max * tj:
        return tj, v / a_max - tj
    return math.sqrt(v / jerk), 0.0


def _distance(v: float, a_acc: float, a_brk: float, jerk: float) -> float:
    """Distance [unit] of the rest-to-rest move whose peak speed is ``v``: each half's
    speed curve is point-symmetric about its middle, so it covers v·(its duration)/2."""
    tj1, ta1 = _phase(v, a_acc, jerk)
    tj2, ta2 = _phase(v, a_brk, jerk)
    return 0.5 * v * (2.0 * tj1 + ta1 + 2.0 * tj2 + ta2)


def plan(step: float, a_acc: float, a_brk: float,
         jerk: float) -> tuple[float, float, float, float, float, float, float, float]:
    """The time-optimal rest-to-rest move over ``step`` [m or rad, signed] with the
    acceleration bounded by ``a_acc`` while speeding up and ``a_brk`` while braking
    [unit/s², both > 0] and the jerk by ``jerk`` [unit/s³, > 0]; returns the plan tuple
    (``PLAN_SIZE`` floats: sign, tj1, ta1, tj2, ta2, jerk, duration [s], |step|).

    The peak speed solves distance(V) = |step| (monotonic in V) by bisection: 60 halvings,
    once per step, not per tick."""
    d = abs(step)
    sign = 1.0 if step >= 0.0 else -1.0
    if d <= 0.0:
        return (sign, 0.0, 0.0, 0.0, 0.0, jerk, 0.0, 0.0)
    lo, hi = 0.0, math.sqrt(d * min(a_acc, a_brk))
    while _distance(hi, a_acc, a_brk, jerk) < d:
        hi *= 2.0
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if _distance(mid, a_acc, a_brk, jerk) < d:
            lo = mid
        else:
            hi = mid
    v = hi
    tj1, ta1 = _phase(v, a_acc, jerk)
    tj2, ta2 = _phase(v, a_brk, jerk)
    return (sign, tj1, ta1, tj2, ta2, jerk, 2.0 * tj1 + ta1 + 2.0 * tj2 + ta2, d)


def _advance(p: float, v: float, a: float, j: float,
             t: float) -> tuple[float, float, float]:
    """State (p, v, a) after ``t`` [s] of constant jerk ``j``."""
    return (p + t * (v + t * (0.5 * a + t * j / 6.0)), v + t * (a + 0.5 * t * j), a + t * j)


def sample(pl: tuple[float, float, float, float, float, float, float, float],
           t: float) -> tuple[float, float, float]:
    """(position, velocity, acceleration) of plan ``pl`` at ``t`` [s] since its start,
    relative to the start position (signed: the step's direction); (step, 0, 0) from the
    end on, (0, 0, 0) before the start."""
    sign, tj1, ta1, tj2, ta2, j, duration, d = pl
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return sign * d, 0.0, 0.0
    p = v = a = 0.0
    for k in range(6):
        if k == 0 or k == 5:
            seg, jk = (tj1, j) if k == 0 else (tj2, j)
        elif k == 1:
            seg, jk = ta1, 0.0
        elif k == 2:
            seg, jk = tj1, -j
        elif k == 3:
            seg, jk = tj2, -j
        else:
            seg, jk = ta2, 0.0
        if t <= seg:
            p, v, a = _advance(p, v, a, jk, t)
            return sign * p, sign * v, sign * a
        p, v, a = _advance(p, v, a, jk, seg)
        t -= seg
    return sign * d, 0.0, 0.0


def z_limits(step: float, acc_up: float, acc_down: float) -> tuple[float, float]:
    """(a_acc, a_brk) of a vertical move of ``step`` [m, + up]: a climb speeds up with the
    climb limit ``acc_up`` and brakes with ``acc_down`` [m/s²], a descent the other way."""
    return (acc_up, acc_down) if step >= 0.0 else (acc_down, acc_up)


def lag_step(p: float, v: float, a: float, u: float, dt: float,
             tau: float) -> tuple[float, float, float]:
    """Advance by ``dt`` [s] the trajectory (p, v, a) whose acceleration follows the
    command ``u`` (held over the step) through a first-order lag of time constant ``tau``
    [s] (ȧ = (u − a)/τ; τ = 0: a = u), integrated exactly.

    This is how the vehicle answers an acceleration command (the rotor speeds lag theirs
    by τ): a reference built this way from the planned acceleration is one the vehicle
    can follow exactly with that acceleration as feed-forward, and since the lag is
    linear it ends where the plan ends, at rest, converging as e^(−t/τ)."""
    if tau <= 0.0:
        return p + dt * (v + 0.5 * dt * u), v + dt * u, u
    e = math.exp(-dt / tau)
    da = a - u
    g1 = tau * (1.0 - e)            # ∫0^dt e^(−s/τ) ds
    g2 = tau * (dt - g1)            # ∫0^dt ∫0^s e^(−r/τ) dr ds
    return p + dt * (v + 0.5 * dt * u) + da * g2, v + dt * u + da * g1, u + da * e
