"""PID control (thesis ch. 3, eq. 3.2–3.5, Table 3.2).

Each loop is U = κp·ξ + κi·∫ξ + κd·ξ̇ with ξ = desired − actual (eq. 3.2–3.5). What a real
loop needs and the thesis leaves out (SPEC §4), as implemented here:

- the derivative acts on the error rate built from the measured rate and the reference
  rate (ξ̇ = ẋd − ẋ), never on a differentiated noisy angle: no derivative kick;
- integrators are clamped to ±IMAX and frozen while the mixer saturates (anti-windup);
- U1 carries the hover feed-forward m·g/(cosφ·cosϑ) and the z PID adds to it (eq. 3.5
  alone would need its integrator to build up the whole weight);
- x, y (not in the thesis) use a PID on position giving an acceleration demand
  a = κp·ξ + κi·∫ξ + κd·ξ̇ + ẍd, turned into ux, uy (ẍ = ux·U1/m) and then φd, ϑd.
"""

from __future__ import annotations

from typing import ClassVar

from mavquad.flightcore.controllers.base import LawController, register
from mavquad.flightcore.laws import pid as pid_law
from mavquad.flightcore.params import ParamDef

_LOOPS = ("RLL", "PIT", "YAW", "Z", "XY")

# tuned: pole placement on each linearised loop with the 20 ms rotor lag: the closed-loop
# polynomial τs⁴ + s³ + b·κd·s² + b·κp·s + b·κi (b = l/Ixx, 1/Izz or 1/m) set equal to
# τ(s + r)(s + p)(s² + 2ζωs + ω²), r the lag's pole: roll/pitch ω = 12 rad/s, ζ = 0.9;
# yaw ω = 4, ζ = 1; z ω = 1.4, ζ = 1 (yaw and z as fast as the rotor limits allow for the
# 1 rad and 10 m steps: < 0.35 s of saturation). The integrator poles p = 0.05, 0.0125,
# 0.02 rad/s are slow on purpose: the error zero an integrator brings leaves a tail under
# the 2 % band, and little windup in the long steps (they are trims). x/y (not in the
# thesis): PD ω ≈ 1.6 rad/s, ζ ≈ 0.8 over the closed attitude loop, a small trim integrator.
# Linearised-loop margins (lag and a one-sample delay; tests/test_tuning.py): roll/pitch
# PM 51°, GM 27 dB up / 48 dB down, crossover 15 rad/s; yaw PM 66°, GM 34 dB; z PM 72°,
# GM 43 dB; x/y PM 42°, GM 12 dB.
_TUNED = {
    "PID_RLL_P": 2.69, "PID_RLL_I": 0.13, "PID_RLL_D": 0.49,
    "PID_PIT_P": 2.69, "PID_PIT_I": 0.13, "PID_PIT_D": 0.49,
    "PID_YAW_P": 0.176, "PID_YAW_I": 0.0022, "PID_YAW_D": 0.092,
    "PID_Z_P": 1.24, "PID_Z_I": 0.024, "PID_Z_D": 1.76,
    "PID_XY_P": 2.5, "PID_XY_I": 0.1, "PID_XY_D": 2.6,
}
# thesis: Table 3.2 verbatim; x/y are not in the thesis and keep the tuned values
_THESIS = {
    "PID_RLL_P": 52.0, "PID_RLL_I": 9.0, "PID_RLL_D": 3.0,
    "PID_PIT_P": 148.0, "PID_PIT_I": 22.0, "PID_PIT_D": 3.0,
    "PID_YAW_P": 152.0, "PID_YAW_I": 17.0, "PID_YAW_D": 1.0,
    "PID_Z_P": 102.0, "PID_Z_I": 21.0, "PID_Z_D": 2.0,
    "PID_XY_P": 2.5, "PID_XY_I": 0.1, "PID_XY_D": 2.6,
}
# units of (P, I, D): P multiplies the error ξ, I its integral ∫ξ dt, D its rate ξ̇; U1, U2,
# U3 are forces [N] (U2 = b·(Ω4² − Ω2²), the arm l is in b1 = l/Ixx), U4 a torque [N m],
# the x/y output an acceleration [m/s^2]
_UNITS = {
    "RLL": ("N/rad", "N/(rad s)", "N s/rad"),
    "PIT": ("N/rad", "N/(rad s)", "N s/rad"),
    "YAW": ("N m/rad", "N m/(rad s)", "N m s/rad"),
    "Z": ("N/m", "N/(m s)", "N s/m"),
    "XY": ("1/s^2", "1/s^3", "1/s"),
}
_WHAT = {"RLL": "roll→U2", "PIT": "pitch→U3", "YAW": "yaw→U4", "Z": "z→U1", "XY": "x,y→accel"}


@register
class PidController(LawController):
    """The law is ``mavquad.flightcore.laws.pid.update`` (gains ``records.PID_PARAMS``, the six
    integrators in ``s``); this class keeps the parameters and presets (base.LawController
    does the rest)."""

    name = "pid"
    number = 0
    title = "PID"
    law_name = "pid"
    law = pid_law
    PRESETS: ClassVar[dict[str, dict[str, float]]] = {"tuned": _TUNED, "thesis": _THESIS}

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        defs = []
        for loop in _LOOPS:
            for j, (term, hi, word) in enumerate((("P", 1000.0, "proportional"),
                                                  ("I", 500.0, "integral"),
                                                  ("D", 200.0, "derivative"))):
                n = f"PID_{loop}_{term}"
                text = f"PID {_WHAT[loop]} {word} gain κ{term.lower()} (eq. 3.2-3.5)"
                defs.append(ParamDef(n, _TUNED[n], 0.0, hi, _UNITS[loop][j], text))
        defs += [
            ParamDef("PID_ATT_IMAX", 0.3, 0.0, 10.0, "rad s",
                     "PID attitude integrator limit (anti-windup)"),
            ParamDef("PID_Z_IMAX", 2.0, 0.0, 20.0, "m s", "PID z integrator limit"),
            ParamDef("PID_XY_IMAX", 2.0, 0.0, 20.0, "m s", "PID x/y integrator limit"),
        ]
        return defs
