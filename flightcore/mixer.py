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

        rp = [fr * k_roll + fp * k_pitch for fr, fp, _ in MOTOR_TABLE]
        limit_rp = False
        rp_span = max(rp) - min(rp)
        if rp_span > span:
            scale = span / rp_span
            rp = [v * scale for v in rp]
            rp_span = span
            limit_rp = True

        yaw = [fy * k_yaw for _, _, fy in MOTOR_TABLE]
        limit_yaw = False
        both = [r + y for r, y in zip(rp, yaw, strict=True)]
        if max(both) - min(both) > span:
            # largest yaw share that still fits beside roll/pitch (bisection on the scale:
            # the spread is piecewise linear in it, 20 halvings give 1e-6 of the range)
            a, z = 0.0, 1.0
            for _ in range(20):
                mid = 0.5 * (a + z)
                trial = [r + mid * y for r, y in zip(rp, yaw, strict=True)]
                if max(trial) - min(trial) <= span:
                    a = mid
                else:
                    z = mid
            both = [r + a * y for r, y in zip(rp, yaw, strict=True)]
            limit_yaw = True

        c_min = lo - min(both)
        c_max = hi - max(both)
        limit_upper = limit_lower = False
        if collective > c_max:
            collective = c_max
            limit_upper = True
        if collective < c_min:
            collective = c_min
            limit_lower = True

        w = [math.sqrt(max(lo, min(hi, collective + v))) for v in both]
        return MixerOutput(
            omega_cmd_rads=(w[0], w[1], w[2], w[3]),
            saturated=limit_rp or limit_yaw or limit_upper or limit_lower,
            limit_yaw=limit_yaw,
            limit_thrust_upper=limit_upper,
            limit_thrust_lower=limit_lower,
            limit_rp=limit_rp,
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
