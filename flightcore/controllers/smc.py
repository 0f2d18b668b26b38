"""Sliding mode control (thesis §4.3, eq. 4.97, 4.103, 4.108, 4.113, 4.118, 4.123;
Table 4.2).

Each subsystem has the surface s = ε̇ + η·ε (eq. 4.93) and the law "continuous part that
makes ṡ = 0, plus switching part −ζ_odd·sign(s) − ζ_even·s" (eq. 4.95). For roll
(eq. 4.113)::

    U2 = (1/b1)·(−ζ7·sign(s4) − ζ8·s4 − a1·ψ̇ϑ̇ − a2·Ω̄·ϑ̇ + Kφ·|φ̇|·φ̇ + φ̈d − η4·ε̇φ)

On the surface the error decays as e^(−η·t); the linear term ζ_even pulls onto it at rate
ζ_even. The thesis gives no η (chosen below, parameters SMC_*_ETA). sign() chatters in a
discrete loop with sensor noise; sign is replaced by sat(s/Φ) with boundary layer Φ
(SMC_*_PHI; Φ = 0 is the thesis's pure sign()).
"""

from __future__ import annotations

from typing import ClassVar

from mavquad.flightcore.controllers.base import LawController, register
from mavquad.flightcore.laws import smc as smc_law
from mavquad.flightcore.params import ParamDef

_AXES = (("X", "ZETA1", "ZETA2"), ("Y", "ZETA3", "ZETA4"), ("Z", "ZETA5", "ZETA6"),
         ("RLL", "ZETA7", "ZETA8"), ("PIT", "ZETA9", "ZETA10"), ("YAW", "ZETA11", "ZETA12"))

_THESIS = {
    "SMC_X_ZETA1": 2.658, "SMC_X_ZETA2": 6.356, "SMC_Y_ZETA3": 1.365, "SMC_Y_ZETA4": 6.324,
    "SMC_Z_ZETA5": 1.321, "SMC_Z_ZETA6": 4.125, "SMC_RLL_ZETA7": 0.698,
    "SMC_RLL_ZETA8": 7.005, "SMC_PIT_ZETA9": 0.365, "SMC_PIT_ZETA10": 11.023,
    "SMC_YAW_ZETA11": 0.025, "SMC_YAW_ZETA12": 12.025,
}
# η for the thesis preset (the thesis gives none): the surface slopes that make the
# sliding-phase rise time 2.2/η match Table 4.3's rise times where that is physically
# possible (roll 1 s, pitch 0.62 s, yaw 0.82 s), 2 for z and 1 for x/y; Φ = 0 (pure sign).
_THESIS_ETA = {"X": 1.0, "Y": 1.0, "Z": 2.0, "RLL": 2.2, "PIT": 3.5, "YAW": 2.7}
_THESIS_PHI = {"X": 0.0, "Y": 0.0, "Z": 0.0, "RLL": 0.0, "PIT": 0.0, "YAW": 0.0}
# tuned: inside the boundary layer the law is linear, ε̈ + (K + η)·ε̇ + K·η·ε = 0 with
# K = ζ_even + ζ_odd/Φ: error poles at −K and −η; with the 20 ms rotor lag the loop is
# τs³ + s² + (K + η)s + Kη. Roll/pitch η = 8, K = 14 (poles −7.0, −21 ± 18j with the lag);
# yaw η = 3.5, K = 4 (under the yaw torque limit for a 1 rad step); z η = 1.5, K = 1.7 (a
# 10 m step saturates the rotors < 0.35 s); x/y η = 1.2, K = 2 (5× under the attitude
# loop). The switching gains ζ_odd are small beside ζ_even, and Φ = 0.5 is wide enough
# that sensor noise never flips sign(): no chattering. Linearised-loop margins (lag and a
# one-sample delay; tests/test_tuning.py): roll/pitch PM 50°, GM 24 dB, crossover
# 21 rad/s; yaw PM 66°, GM 34 dB; z PM 72°, GM 41 dB; x/y PM 43°, GM 14 dB.
_TUNED = {
    "SMC_X_ZETA1": 0.2, "SMC_X_ZETA2": 1.6, "SMC_Y_ZETA3": 0.2, "SMC_Y_ZETA4": 1.6,
    "SMC_Z_ZETA5": 0.25, "SMC_Z_ZETA6": 1.2, "SMC_RLL_ZETA7": 1.0,
    "SMC_RLL_ZETA8": 12.0, "SMC_PIT_ZETA9": 1.0, "SMC_PIT_ZETA10": 12.0,
    "SMC_YAW_ZETA11": 0.5, "SMC_YAW_ZETA12": 3.0,
}
_TUNED_ETA = {"X": 1.2, "Y": 1.2, "Z": 1.5, "RLL": 8.0, "PIT": 8.0, "YAW": 3.5}
_TUNED_PHI = {"X": 0.5, "Y": 0.5, "Z": 0.5, "RLL": 0.5, "PIT": 0.5, "YAW": 0.5}


def _presets() -> dict[str, dict[str, float]]:
    thesis, tuned = dict(_THESIS), dict(_TUNED)
    for axis, _, _ in _AXES:
        thesis[f"SMC_{axis}_ETA"] = _THESIS_ETA[axis]
        thesis[f"SMC_{axis}_PHI"] = _THESIS_PHI[axis]
        tuned[f"SMC_{axis}_ETA"] = _TUNED_ETA[axis]
        tuned[f"SMC_{axis}_PHI"] = _TUNED_PHI[axis]
    return {"thesis": thesis, "tuned": tuned}


@register
class SlidingModeController(LawController):
    """The law is ``mavquad.flightcore.laws.smc.update`` (gains ζsw, ζlin, η, Φ per axis,
    ``records.SMC_PARAMS``; no memory); this class keeps the parameters and presets
    (base.LawController does the rest)."""

    name = "smc"
    law_name = "smc"
    law = smc_law
    number = 2
    title = "sliding mode"
    PRESETS: ClassVar[dict[str, dict[str, float]]] = _presets()

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        tuned = cls.PRESETS["tuned"]
        defs = []
        for axis, zsw, zlin in _AXES:
            a = axis.lower()
            # s = ε̇ + η·ε is a rate [m/s or rad/s]; ζ_odd·sat(s/Φ) an acceleration
            x = "m" if axis in ("X", "Y", "Z") else "rad"
            defs.append(ParamDef(f"SMC_{axis}_{zsw}", tuned[f"SMC_{axis}_{zsw}"], 0.0, 100.0,
                                 f"{x}/s^2", f"SMC {a} switching gain ζ{zsw[4:]} (Table 4.2)"))
            defs.append(ParamDef(f"SMC_{axis}_{zlin}", tuned[f"SMC_{axis}_{zlin}"], 0.0, 200.0,
                                 "1/s", f"SMC {a} linear reaching gain ζ{zlin[4:]} (Table 4.2)"))
            defs.append(ParamDef(f"SMC_{axis}_ETA", tuned[f"SMC_{axis}_ETA"], 0.01, 100.0,
                                 "1/s", f"SMC {a} sliding surface slope η (s = ė + η·e)"))
            defs.append(ParamDef(f"SMC_{axis}_PHI", tuned[f"SMC_{axis}_PHI"], 0.0, 100.0,
                                 f"{x}/s", f"SMC {a} boundary layer Φ (0 = pure sign)"))
        return defs
