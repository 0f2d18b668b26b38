"""Time-optimal lower bounds on the step scenarios' settling times.

For each step of ``mavquad step`` the fastest any controller could possibly move the
vehicle, rest to rest, within the same limits as the flight: rotor speeds in
[Ω_min, Ω_max] and, for the horizontal steps, the preset's tilt limit (``ATC_ANGLE_MAX``).
Each axis is taken alone as a double integrator ÿ = u with |u| bounded (``u_up`` while
accelerating towards the target, ``u_down`` while braking), and the bound is the
bang-bang time

    T = √(2·A·(1/u_up + 1/u_down))          (= 2·√(A/u) when u_up = u_down = u)

for a step of size A. What is left out makes the bound optimistic, never pessimistic:
the rotor lag (τ = 20 ms between a commanded and a reached rotor speed), the time to tilt
the thrust before a horizontal acceleration can start, drag, and the ±2 % band of the
settling time (entering the band for good may begin up to ~15 % before T). A settling
time within 1.2× of T is close to what the limits allow.

The accelerations, from the plant of eq. 2.52–2.56 and the '+' mixer of eq. 2.72:

- **z** (climb of A metres): u_up = 4·b·Ω_max²/m − g, u_down = g − 4·b·Ω_min²/m.
- **x, y**: holding altitude at tilt θ needs thrust m·g/cos θ, so |ẍ| ≤ g·tan θ_max, and
  no more than √((4·b·Ω_max²/m)² − g²) if the rotors cannot hold that tilt.
- **roll, pitch**: with the collective held at hover (z held) the two rotors of the axis
  share 2·Ω_h² between them, so |U2| ≤ b·min(2·Ω_h² − 2·Ω_min², Ω_max² − Ω_min²) and
  |φ̈| ≤ l·U2/Ixx (eq. 2.56 without the gyroscopic and drag terms, which are zero at rest).
- **yaw**: one pair of rotors up, the other down at the same collective:
  |U4| ≤ d·min(4·Ω_h² − 4·Ω_min², 2·Ω_max² − 2·Ω_min²), |ψ̈| ≤ U4/Izz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavquad.sim_plant.vehicle import Vehicle


@dataclass(frozen=True)
class AxisLimits:
    """The largest acceleration of one axis towards the target and back [m/s² or rad/s²]."""

    up: float
    down: float


def bang_bang_time_s(step: float, limits: AxisLimits) -> float:
    """Rest-to-rest time [s] of a double integrator over ``|step|`` [m or rad] with the
    acceleration bounded by ``limits`` (accelerate, then brake, one switch); inf if an
    acceleration is not positive."""
    a = abs(step)
    if a == 0.0:
        return 0.0
    if limits.up <= 0.0 or limits.down <= 0.0:
        return math.inf
    return math.sqrt(2.0 * a * (1.0 / limits.up + 1.0 / limits.down))


def axis_limits(vehicle: Vehicle, axis: str, tilt_max_rad: float) -> AxisLimits:
    """Acceleration limits of ``axis`` (roll, pitch, yaw, z, x, y) for this vehicle with the
    tilt limit ``tilt_max_rad`` [rad] (module docstring for the formulas)."""
    a, mot = vehicle.airframe, vehicle.motors
    m, g, b, d = a.mass_kg, a.gravity_mss, a.thrust_coeff_b, a.drag_coeff_d
    w2_lo, w2_hi = mot.omega_min_rads ** 2, mot.omega_max_rads ** 2
    w2_h = m * g / (4.0 * b)  # hover Ω² of each rotor
    thrust_max_mss = 4.0 * b * w2_hi / m
    if axis == "z":
        return AxisLimits(thrust_max_mss - g, g - 4.0 * b * w2_lo / m)
    if axis in ("x", "y"):
        u = g * math.tan(tilt_max_rad)
        if thrust_max_mss > g:
            u = min(u, math.sqrt(thrust_max_mss ** 2 - g ** 2))
        else:
            u = 0.0
        return AxisLimits(u, u)
    if axis in ("roll", "pitch"):
        inertia = a.ixx_kgm2 if axis == "roll" else a.iyy_kgm2
        u2 = b * min(2.0 * w2_h - 2.0 * w2_lo, w2_hi - w2_lo)
        alpha = a.arm_length_m * u2 / inertia
        return AxisLimits(alpha, alpha)
    if axis == "yaw":
        u4 = d * min(4.0 * w2_h - 4.0 * w2_lo, 2.0 * w2_hi - 2.0 * w2_lo)
        alpha = u4 / a.izz_kgm2
        return AxisLimits(alpha, alpha)
    raise ValueError(f"unknown axis {axis!r}")


def settling_bound_s(vehicle: Vehicle, axis: str, step: float, tilt_max_rad: float) -> float:
    """The time-optimal lower bound [s] on settling a step of ``step`` [m or rad] on
    ``axis`` (module docstring)."""
    return bang_bang_time_s(step, axis_limits(vehicle, axis, tilt_max_rad))
