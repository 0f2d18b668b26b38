"""The '+' frame mixer of eq. 2.72 (with SPEC §7.1's U3 sign), saturation handled.

Inverting eq. 2.52::

    Ω1² = U1/(4b) − U3/(2b) − U4/(4d)      M1 front  (spins with M3)
    Ω2² = U1/(4b) − U2/(2b) + U4/(4d)      M2 right  (spins with M4)
    Ω3² = U1/(4b) + U3/(2b) − U4/(4d)      M3 rear
    Ω4² = U1/(4b) + U2/(2b) + U4/(4d)      M4 left

The geometry is the table ``MOTOR_TABLE`` (roll, pitch, yaw factor per motor), as in
ArduPilot's AP_MotorsMatrix. The thesis takes square roots of whatever comes out; a real
mixer cannot, so the squared speeds are fitted into [Ω_min², Ω_max²] in this priority,
as real mixers do: roll/pitch first (scaled down only if their spread alone does not
fit), then yaw (scaled into the room left), then collective thrust (shifted). Which
limit was hit is reported, so controllers and telemetry can see it.
"""

from __future__ import annotations

import math

from flightcore.types import ControlEffort, MixerOutput

# (roll factor on U2/(2b), pitch factor on U3/(2b), yaw factor on U4/(4d)) for M1..M4
MOTOR_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.0, -1.0, -1.0),  # M1 front
    (-1.0, 0.0, 1.0),  # M2 right
    (0.0, 1.0, -1.0),  # M3 rear
    (1.0, 0.0, 1.0),  # M4 left
)


class Mixer:
    """U = (U1, U2, U3, U4) → rotor speed commands Ω1..Ω4 [rad/s]."""

    def __init__(self, b: float, d: float, omega_min_rads: float, omega_max_rads: float):
        self.b = b
        self.d = d
        self.w2_min = omega_min_rads * omega_min_rads
        self.w2_max = omega_max_rads * omega_max_rads

    def mix(self, u: ControlEffort) -> MixerOutput:
        b, d = self.b, self.d
        lo, hi = self.w2_min, self.w2_max
        span = hi - lo
        collective = u.u1_n / (4.0 * b)
        k_roll = u.u2_n / (2.0 * b)
        k_pitch = u.u3_n / (2.0 * b)
        k_yaw = u.u4_nm / (4.0 * d)
        # straight-line form of MOTOR_TABLE (this runs every tick: no loops, no lists)
        r1, r2, r3, r4 = -k_pitch, -k_roll, k_pitch, k_roll
        limit_rp = False
        rp_span = max(r1, r2, r3, r4) - min(r1, r2, r3, r4)
        if rp_span > span:
            scale = span / rp_span
            r1, r2, r3, r4 = r1 * scale, r2 * scale, r3 * scale, r4 * scale
            limit_rp = True
        y1, y2, y3, y4 = -k_yaw, k_yaw, -k_yaw, k_yaw
        m1, m2, m3, m4 = r1 + y1, r2 + y2, r3 + y3, r4 + y4
        limit_yaw = False
        if max(m1, m2, m3, m4) - min(m1, m2, m3, m4) > span:
            # largest yaw share that still fits beside roll/pitch (bisection on the scale:
            # the spread is piecewise linear in it; 20 halvings give 1e-6 of the range)
            a, z = 0.0, 1.0
            for _ in range(20):
                mid = 0.5 * (a + z)
                t1, t2, t3, t4 = r1 + mid * y1, r2 + mid * y2, r3 + mid * y3, r4 + mid * y4
                if max(t1, t2, t3, t4) - min(t1, t2, t3, t4) <= span:
                    a = mid
                else:
                    z = mid
            m1, m2, m3, m4 = r1 + a * y1, r2 + a * y2, r3 + a * y3, r4 + a * y4
            limit_yaw = True

        c_min = lo - min(m1, m2, m3, m4)
        c_max = hi - max(m1, m2, m3, m4)
        limit_upper = limit_lower = False
        # (>=: controllers clamp U1 to the thrust limit themselves, so a demand for more
        # than full thrust arrives exactly at the limit and must still count as saturated)
        if collective >= c_max:
            collective = c_max
            limit_upper = True
        if collective <= c_min:
            collective = c_min
            limit_lower = True
        # collective now keeps every square inside [lo, hi] (to rounding: the max() only
        # keeps a −1e-13 away from the square root)
        sq = math.sqrt
        w = (
            sq(max(0.0, collective + m1)),
            sq(max(0.0, collective + m2)),
            sq(max(0.0, collective + m3)),
            sq(max(0.0, collective + m4)),
        )
        return MixerOutput(
            w,
            limit_rp or limit_yaw or limit_upper or limit_lower,
            limit_yaw,
            limit_upper,
            limit_lower,
            limit_rp,
        )

    def effort_of(self, omega_rads: tuple[float, float, float, float]) -> ControlEffort:
        """Eq. 2.52: the U that rotor speeds produce (the mixer's inverse)."""
        w1, w2, w3, w4 = (w * w for w in omega_rads)
        b, d = self.b, self.d
        return ControlEffort(
            u1_n=b * (w1 + w2 + w3 + w4),
            u2_n=b * (w4 - w2),
            u3_n=b * (w3 - w1),
            u4_nm=d * (-w1 + w2 - w3 + w4),
        )
