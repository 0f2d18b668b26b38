"""Integral backstepping (thesis §4.1, eq. 4.19, 4.32, 4.44, 4.56, 4.69, 4.81; Table 4.1).

For each subsystem ẋ1 = x2, ẋ2 = f(x) + g·u the thesis defines ε_a = x1 − x1d,
ε_b = x2 − ẋ1d + κa·ε_a and chooses (eq. 4.56 for roll)::

    U2 = (1/b1)·(−κ8·ε8 − ε7 − a1·ψ̇ϑ̇ − a2·Ω̄·ϑ̇ + Kφ·|φ̇|·φ̇ + φ̈d − κ7·(φ̇ − φ̇d))

giving V̇ = −κa·ε_a² − κb·ε_b², i.e. the error dynamics
ε̈ + (κa + κb)·ε̇ + (1 + κa·κb)·ε = 0. The thesis's laws have no integral term despite
the name (SPEC §7.6); Bouabdallah's integral backstepping adds λ·∫ε_a to the stabilising
function, α = ẋ1d − κa·ε_a − λ·χ with χ = ∫ε_a, which adds −λ·ε_a to the law. λ = 0 (the
default of both presets) reproduces the thesis exactly. Drag appears as K·|v|·v
(SPEC §7.4); the desired-attitude derivatives φ̇d, φ̈d of a position-derived setpoint are
taken as zero (the setpoint is treated as piecewise constant), as is common practice.
Section 4.1.2's κ1 in eq. 4.37 is read as κ5, eq. 4.81's "U3" as U4 (SPEC §7.7).
"""

from __future__ import annotations

from typing import ClassVar

from mavquad.flightcore.controllers.base import LawController, register
from mavquad.flightcore.laws import backstepping as backstepping_law
from mavquad.flightcore.params import ParamDef

_AXES = (("X", "K1", "K2"), ("Y", "K3", "K4"), ("Z", "K5", "K6"),
         ("RLL", "K7", "K8"), ("PIT", "K9", "K10"), ("YAW", "K11", "K12"))

_THESIS = {
    "BS_X_K1": 11.235, "BS_X_K2": 3.025, "BS_Y_K3": 8.953, "BS_Y_K4": 4.356,
    "BS_Z_K5": 9.025, "BS_Z_K6": 4.0254, "BS_RLL_K7": 3.565, "BS_RLL_K8": 3.582,
    "BS_PIT_K9": 3.258, "BS_PIT_K10": 3.612, "BS_YAW_K11": 4.265, "BS_YAW_K12": 3.254,
}
# tuned: the laws make each axis ε̈ + S·ε̇ + P·ε = 0 with S = κa + κb, P = 1 + κa·κb; with
# the 20 ms rotor lag the loop is τs³ + s² + S·s + P. Real κa, κb need S² ≥ 4(P − 1), so
# backstepping is at least critically damped; κa = κb = κ is the fastest for a given
# damping. Roll/pitch κ = 10 (poles −7.4, −21 ± 15j with the lag); yaw κ = 3.5 (the yaw
# torque limit: (1 + κ²)·1 rad ≈ the 11.7 rad/s² the rotors give); z (κ5, κ6) = (0.35, 2)
# (ω ≈ 1.3 rad/s, ζ ≈ 0.9: a 10 m step saturates the rotors < 0.35 s); x/y (0.7, 1.7)
# (ω ≈ 1.5 rad/s, 5× under the attitude loop, unlike the thesis's x gains). λ = 0: no
# constant disturbance needs it on this plant, and it would wind up in the 10 m steps.
# Linearised-loop margins (lag and a one-sample delay; tests/test_tuning.py): roll/pitch
# PM 51°, GM 25 dB, crossover 19 rad/s; yaw PM 66°, GM 34 dB; z PM 70°, GM 44 dB;
# x/y PM 42°, GM 16 dB.
_TUNED = {
    "BS_X_K1": 0.7, "BS_X_K2": 1.7, "BS_Y_K3": 0.7, "BS_Y_K4": 1.7,
    "BS_Z_K5": 0.35, "BS_Z_K6": 2.0, "BS_RLL_K7": 10.0, "BS_RLL_K8": 10.0,
    "BS_PIT_K9": 10.0, "BS_PIT_K10": 10.0, "BS_YAW_K11": 3.5, "BS_YAW_K12": 3.5,
}
_LAMBDA_TUNED = {"X": 0.0, "Y": 0.0, "Z": 0.0, "RLL": 0.0, "PIT": 0.0, "YAW": 0.0}


def _presets() -> dict[str, dict[str, float]]:
    thesis = dict(_THESIS)
    tuned = dict(_TUNED)
    for axis, _, _ in _AXES:
        thesis[f"BS_{axis}_LAM"] = 0.0
        tuned[f"BS_{axis}_LAM"] = _LAMBDA_TUNED[axis]
    return {"thesis": thesis, "tuned": tuned}


@register
class BacksteppingController(LawController):
    """The law is ``mavquad.flightcore.laws.backstepping.update`` (gains κa, κb, λ per axis,
    ``records.BS_PARAMS``; the integrators χ in ``s``); this class keeps the parameters and
    presets (base.LawController does the rest)."""

    name = "backstepping"
    law_name = "backstepping"
    law = backstepping_law
    number = 1
    PRESETS: ClassVar[dict[str, dict[str, float]]] = _presets()

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        tuned = cls.PRESETS["tuned"]
        defs = []
        for axis, ka, kb in _AXES:
            for k, what in ((ka, "first"), (kb, "second")):
                n = f"BS_{axis}_{k}"
                text = f"Backstepping {axis.lower()} {what} gain κ{k[1:]} (Table 4.1)"
                defs.append(ParamDef(n, tuned[n], 0.0, 100.0, "1/s", text))
            n = f"BS_{axis}_LAM"
            defs.append(ParamDef(n, tuned[n], 0.0, 50.0, "1/s^2",
                                 f"Backstepping {axis.lower()} integral gain λ (0 = thesis law)"))
        return defs
