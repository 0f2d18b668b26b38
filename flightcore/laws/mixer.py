"""The '+' frame mixer of eq. 2.72 with saturation (``flightcore/mixer.py`` explains the
priorities: roll/pitch first, then yaw, then collective thrust), as a plain function."""

from __future__ import annotations

import math

from mavquad.flightcore.laws.common import jitable

LIMIT_ANY = 1
LIMIT_YAW = 2
LIMIT_UPPER = 4
LIMIT_LOWER = 8
LIMIT_RP = 16
"""Bits of :func:`mix`'s ``flags``: any limit, yaw scaled, upper (collective cut), lower
(collective raised), roll/pitch scaled."""


@jitable
def mix(u1: float, u2: float, u3: float, u4: float, b: float, d: float, w2_min: float,
        w2_max: float) -> tuple[float, float, float, float, int]:
    """U1 [N], U2, U3 [N], U4 [N m] → rotor speed commands Ω1..Ω4 [rad/s] and the limit
    ``flags``; ``b`` thrust and ``d`` drag coefficients, ``w2_min``/``w2_max`` the squared
    speed limits [rad²/s²]."""
    lo = w2_min
    hi = w2_max
    span = hi - lo
    collective = u1 / (4.0 * b)
    k_roll = u2 / (2.0 * b)
    k_pitch = u3 / (2.0 * b)
    k_yaw = u4 / (4.0 * d)
    r1 = -k_pitch
    r2 = -k_roll
    r3 = k_pitch
    r4 = k_roll
    flags = 0
    rp_span = max(r1, r2, r3, r4) - min(r1, r2, r3, r4)
    if rp_span > span:
        scale = span / rp_span
        r1 = r1 * scale
        r2 = r2 * scale
        r3 = r3 * scale
        r4 = r4 * scale
        flags |= LIMIT_RP
    y1 = -k_yaw
    y2 = k_yaw
    y3 = -k_yaw
    y4 = k_yaw
    m1 = r1 + y1
    m2 = r2 + y2
    m3 = r3 + y3
    m4 = r4 + y4
    if max(m1, m2, m3, m4) - min(m1, m2, m3, m4) > span:
        # largest yaw share that still fits beside roll/pitch (bisection on the scale:
        # the spread is piecewise linear in it; 20 halvings give 1e-6 of the range)
        a = 0.0
        z = 1.0
        for _ in range(20):
            mid = 0.5 * (a + z)
            t1 = r1 + mid * y1
            t2 = r2 + mid * y2
            t3 = r3 + mid * y3
            t4 = r4 + mid * y4
            if max(t1, t2, t3, t4) - min(t1, t2, t3, t4) <= span:
                a = mid
            else:
                z = mid
        m1 = r1 + a * y1
        m2 = r2 + a * y2
        m3 = r3 + a * y3
        m4 = r4 + a * y4
        flags |= LIMIT_YAW

    c_min = lo - min(m1, m2, m3, m4)
    c_max = hi - max(m1, m2, m3, m4)
    # (>=: controllers clamp U1 to the thrust limit themselves, so a demand for more than
    # full thrust arrives exactly at the limit and must still count as saturated)
    if collective >= c_max:
        collective = c_max
        flags |= LIMIT_UPPER
    if collective <= c_min:
        collective = c_min
        flags |= LIMIT_LOWER
    if flags:
        flags |= LIMIT_ANY
    return (math.sqrt(max(0.0, collective + m1)), math.sqrt(max(0.0, collective + m2)),
            math.sqrt(max(0.0, collective + m3)), math.sqrt(max(0.0, collective + m4)), flags)
