"""The body-rate loop: desired body rates (p, q, r) → body torques → U2, U3, U4.

What flies GUIDED body-rate targets (SET_ATTITUDE_TARGET with the attitude ignored) and
ACRO (the sticks as rates). It is the innermost loop of a real autopilot (ArduPilot's
``AC_AttitudeControl`` rate PIDs ``ATC_RAT_*``, PX4's ``rate_control.cpp``), here on its own:
the attitude and position laws of the thesis (PID, backstepping, sliding mode) stay as they
are and are not cascaded onto it. Per body axis (FLU: p about forward, q about left, r about
up; errors e = desired − measured)::

    I ← clamp(I + ki·e·dt, −IMAX, IMAX)        (held while the mixer saturates)
    τ = kp·e + I                              [N m]

and the mixer gets U2 = τx/l, U3 = τy/l (forces at the arm, as eq. 2.52) and U4 = τz.
The integrator holds the torque itself (ArduPilot keeps its I term as output, too), so a gain
change does not make the output jump, and IMAX is a torque.

The law is a pure function, :func:`rate_law`: gains, measured and desired rates and the
law-state (the three I terms) go in, the torques and the new law-state come out; nothing is
kept inside. Written with arithmetic and :func:`clip` only, it runs unchanged on floats (one
vehicle, the flight loop) and on numpy arrays of N vehicles (``tests/test_rate_control.py``
checks both give the same numbers). :class:`RateLoop` is the thin owner the flight
controller uses: it reads the gains from the parameter store and keeps one vehicle's
law-state between ticks.

Tuning ("tuned", the defaults; thesis has no rate loop, so no "thesis" preset): the loop
linearised at hover is kp·(s + ki/kp)/s × 1/(τs + 1) (20 ms rotor lag) × a one-sample delay ×
1/(J s), J the axis inertia. Roll/pitch: crossover ω_c = 25 rad/s → kp = Ixx·ω_c ≈ 0.19,
integrator corner ki/kp = 1 rad/s; yaw: ω_c = 8 rad/s (the rotor drag torque is small:
a faster yaw loop only saturates) → kp = Izz·ω_c ≈ 0.10, corner 0.5 rad/s. Margins
(``mavquad.step.rate_loop_margins``; ``tests/test_tuning.py`` checks PM ≥ 30°, GM ≥ 6 dB and
ω_c ≈ kp/J): roll/pitch phase
margin 59°, gain margin 24 dB, crossover 23 rad/s; yaw 76°, 34 dB, 7.6 rad/s. Linear step
response: roll/pitch rise 0.05 s, overshoot 10 %, within 5 % after 0.19 s. On the full
plant in GUIDED (0.8 rad/s and 1 rad/s steps, perfect sensing or the estimator): p, q rise
(10-90 %) 0.06 s, overshoot 7-8 %, within 10 % after 0.08 s; r rise 0.23 s, overshoot
2-3 %, within 10 % after 0.26 s (``tests/test_rate_control.py``).
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

from mavquad.flightcore.params import ParamDef, ParamStore

RATE_AXES = ("RLL", "PIT", "YAW")

# tuned: see the module docstring (Ixx = Iyy = 7.5e-3, Izz = 1.3e-2 kg m^2)
RATE_TUNED: dict[str, float] = {
    "RATE_RLL_P": 0.19, "RATE_RLL_I": 0.19, "RATE_RLL_IMAX": 0.3,
    "RATE_PIT_P": 0.19, "RATE_PIT_I": 0.19, "RATE_PIT_IMAX": 0.3,
    "RATE_YAW_P": 0.10, "RATE_YAW_I": 0.05, "RATE_YAW_IMAX": 0.1,
}

_WHAT = {"RLL": "roll rate p", "PIT": "pitch rate q", "YAW": "yaw rate r"}


def rate_param_defs() -> list[ParamDef]:
    """RATE_{RLL,PIT,YAW}_{P,I,IMAX}: the body-rate loop's gains (the emulator's own
    parameters, SI units)."""
    defs = []
    for axis in RATE_AXES:
        w = _WHAT[axis]
        defs += [
            ParamDef(f"RATE_{axis}_P", RATE_TUNED[f"RATE_{axis}_P"], 0.0, 5.0, "N m s/rad",
                     f"Rate loop {w} proportional gain (torque per rad/s of error)"),
            ParamDef(f"RATE_{axis}_I", RATE_TUNED[f"RATE_{axis}_I"], 0.0, 20.0, "N m/rad",
                     f"Rate loop {w} integral gain (torque per rad of integrated error)"),
            ParamDef(f"RATE_{axis}_IMAX", RATE_TUNED[f"RATE_{axis}_IMAX"], 0.0, 2.0, "N m",
                     f"Rate loop {w} integrator limit (anti-windup)"),
        ]
    return defs


class RateGains(NamedTuple):
    """The rate loop's gains per axis (roll, pitch, yaw), each a float or an (N,) array."""

    kp: tuple[Any, Any, Any]
    """[N m s/rad]"""
    ki: tuple[Any, Any, Any]
    """[N m/rad]"""
    imax: tuple[Any, Any, Any]
    """[N m]"""


class RateState(NamedTuple):
    """The law-state: the integral term of each axis [N m] (floats or (N,) arrays)."""

    i_roll: Any = 0.0
    i_pitch: Any = 0.0
    i_yaw: Any = 0.0


class RateOutput(NamedTuple):
    """Torques about the body axes FLU [N m] and the law-state for the next tick."""

    tau_x: Any
    tau_y: Any
    tau_z: Any
    state: RateState


def clip(v: Any, lo: Any, hi: Any) -> Any:
    """``v`` clamped to [lo, hi]: plain comparisons for floats (the flight loop), numpy's
    ``clip`` for arrays (N vehicles)."""
    if isinstance(v, float):
        return lo if v < lo else hi if v > hi else v
    import numpy as np

    return np.clip(v, lo, hi)


def rate_law(rate_flu_rads: tuple[Any, Any, Any], rate_sp_flu_rads: tuple[Any, Any, Any],
             gains: RateGains, state: RateState, dt_s: float, hold: Any) -> RateOutput:
    """One step of the body-rate PI law (module docstring) on every axis.

    ``rate_flu_rads``: measured body rates (p, q, r) [rad/s]; ``rate_sp_flu_rads``: the
    desired ones; ``hold``: the mixer saturated last tick (True/1 holds the integrators;
    a float, bool or an array of them). Pure: returns the torques [N m] and the new state."""
    run = 1.0 - hold  # (True → 0.0; an array of bools → an array of floats)
    kp, ki, imax = gains
    e0 = rate_sp_flu_rads[0] - rate_flu_rads[0]
    e1 = rate_sp_flu_rads[1] - rate_flu_rads[1]
    e2 = rate_sp_flu_rads[2] - rate_flu_rads[2]
    i0 = clip(state.i_roll + run * ki[0] * e0 * dt_s, -imax[0], imax[0])
    i1 = clip(state.i_pitch + run * ki[1] * e1 * dt_s, -imax[1], imax[1])
    i2 = clip(state.i_yaw + run * ki[2] * e2 * dt_s, -imax[2], imax[2])
    return RateOutput(kp[0] * e0 + i0, kp[1] * e1 + i1, kp[2] * e2 + i2,
                      RateState(i0, i1, i2))


class RateLoop:
    """The flight controller's body-rate loop: gains from the parameter store, one
    vehicle's law-state between ticks, torques turned into U2..U4 for the mixer."""

    PRESETS: ClassVar[dict[str, dict[str, float]]] = {"tuned": RATE_TUNED}
    name = "rate"

    def __init__(self, arm_length_m: float, params: ParamStore) -> None:
        self.inv_l = 1.0 / arm_length_m
        self.params = params
        self.state = RateState()
        self.configure()

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        return rate_param_defs()

    @classmethod
    def preset(cls, preset: str) -> dict[str, float] | None:
        """The gains of ``preset``; None for "thesis" (the thesis has no rate loop)."""
        values = cls.PRESETS.get(preset)
        return None if values is None else dict(values)

    def configure(self) -> None:
        """Read the gains (at start and after any of them changes)."""
        p = self.params
        self.gains = RateGains(
            tuple(p[f"RATE_{a}_P"] for a in RATE_AXES),  # type: ignore[arg-type]
            tuple(p[f"RATE_{a}_I"] for a in RATE_AXES),  # type: ignore[arg-type]
            tuple(p[f"RATE_{a}_IMAX"] for a in RATE_AXES),  # type: ignore[arg-type]
        )

    def reset(self) -> None:
        """Clear the integrators (on arming, on the ground, on entering rate control)."""
        self.state = RateState()

    def update(self, rate_flu_rads: tuple[float, float, float],
               rate_sp_flu_rads: tuple[float, float, float], dt_s: float,
               hold: bool) -> tuple[float, float, float]:
        """One tick: (U2 [N], U3 [N], U4 [N m]) for the mixer."""
        out = rate_law(rate_flu_rads, rate_sp_flu_rads, self.gains, self.state, dt_s, hold)
        self.state = out.state
        return out.tau_x * self.inv_l, out.tau_y * self.inv_l, out.tau_z
