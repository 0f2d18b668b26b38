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
limit was hit is reported, so controllers and telemetry can see it. The arithmetic is
``mavquad.flightcore.laws.mixer.mix``, a plain function the batch engine shares; :class:`Mixer`
keeps the vehicle's coefficients and turns its limit flags into a :class:`MixerOutput`.
"""

from __future__ import annotations

from mavquad.flightcore.compiled import have_numba, kernels_or_none, use_compiled
from mavquad.flightcore.laws.mixer import LIMIT_LOWER, LIMIT_RP, LIMIT_UPPER, LIMIT_YAW
from mavquad.flightcore.laws.mixer import mix as _mix
from mavquad.flightcore.types import ControlEffort, MixerOutput

# (roll factor on U2/(2b), pitch factor on U3/(2b), yaw factor on U4/(4d)) for M1..M4
MOTOR_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.0, -1.0, -1.0),  # M1 front
    (-1.0, 0.0, 1.0),  # M2 right
    (0.0, 1.0, -1.0),  # M3 rear
    (1.0, 0.0, 1.0),  # M4 left
)


class Mixer:
    """U = (U1, U2, U3, U4) → rotor speed commands Ω1..Ω4 [rad/s]."""

    def __init__(self, b: float, d: float, omega_min_rads: float, omega_max_rads: float,
                 compiled: bool | None = None):
        self.b = float(b)
        self.d = float(d)
        self.w2_min = float(omega_min_rads * omega_min_rads)
        self.w2_max = float(omega_max_rads * omega_max_rads)
        want = use_compiled() if compiled is None else compiled and have_numba()
        k = kernels_or_none() if want else None
        self.compiled = k is not None
        """Call ``mavquad.flightcore.compiled``'s njit of ``mix`` (else the plain function)."""
        self._mix = k.mix if k is not None else _mix

    def mix(self, u: ControlEffort) -> MixerOutput:
        """The rotor speed commands for ``u`` and the limits hit
        (``mavquad.flightcore.laws.mixer.mix`` does the arithmetic: the one mixer of
        the single vehicle and of the batch)."""
        w1, w2, w3, w4, flags = self._mix(float(u.u1_n), float(u.u2_n), float(u.u3_n),
                                          float(u.u4_nm), self.b, self.d, self.w2_min,
                                          self.w2_max)
        if not flags:  # (the common case, without a call)
            return MixerOutput((w1, w2, w3, w4))
        return mixer_output((w1, w2, w3, w4), flags)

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


def mixer_output(omega_rads: tuple[float, float, float, float], flags: int) -> MixerOutput:
    """The mixer's result as the flight controller keeps it: rotor speed commands [rad/s]
    and the limits ``laws.mixer.mix``'s ``flags`` say were hit (the single vehicle's
    mixer and the vehicle core's hand-back, ``flightcore/coast.py``)."""
    if not flags:
        return MixerOutput(omega_rads)
    return MixerOutput(omega_rads, True, bool(flags & LIMIT_YAW), bool(flags & LIMIT_UPPER),
                       bool(flags & LIMIT_LOWER), bool(flags & LIMIT_RP))
