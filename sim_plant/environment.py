"""Disturbances acting on the plant: wind, scheduled force/torque impulses, motor faults.

Wind is a force on the airframe in the NWU frame [N]: a constant part plus gusts, each
gust a (1 − cos) pulse as in MIL-F-8785C's discrete gust, at seeded random times. The
thesis's "after adding disturbance" runs (Fig. 4.5, 4.10) are torque/force impulses at a
given time; motor faults scale one rotor's thrust and torque by an efficiency in [0, 1]
from a given time on (0 = failed).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from mavquad.flightcore.types import Vec3, Vec4


@dataclass(frozen=True, slots=True)
class Impulse:
    """A rectangular force/torque pulse from ``t_s`` for ``duration_s``."""

    t_s: float
    duration_s: float
    force_nwu_n: Vec3 = (0.0, 0.0, 0.0)
    torque_n: Vec3 = (0.0, 0.0, 0.0)
    """Torque about the thesis body axes (φ, ϑ, ψ) [N m]."""


@dataclass(frozen=True, slots=True)
class MotorFault:
    t_s: float
    motor: int
    """1..4 (front, right, rear, left)."""
    efficiency: float
    """Remaining share of thrust and torque, 0 = motor failed."""


@dataclass(frozen=True, slots=True)
class Disturbance:
    force_nwu_n: Vec3
    torque_n: Vec3
    motor_eff: Vec4


NO_DISTURBANCE = Disturbance((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0))

WIND_TURB_TC_S = 5.0
"""Correlation time of the wind turbulence [s] (ArduPilot's SIM_WIND_TC default)."""
WIND_DRAG_COEFF = 0.012
"""Default ½·ρ·Cd·A of the airframe in wind [N s²/m²]: Cd·A ≈ 0.02 m² at ρ = 1.225 kg/m³
(5 m/s of wind: 0.3 N, a 2.7° lean to hold position)."""


@dataclass(slots=True)
class Environment:
    """Everything outside the vehicle. Deterministic for a seed."""

    wind_force_nwu_n: Vec3 = (0.0, 0.0, 0.0)
    gust_peak_n: float = 0.0
    """Peak gust force magnitude [N] (0 = no gusts)."""
    gust_period_s: float = 5.0
    """Mean time between gust starts [s]."""
    gust_duration_s: float = 1.0
    impulses: list[Impulse] = field(default_factory=list)
    motor_faults: list[MotorFault] = field(default_factory=list)
    seed: int = 0
    wind_speed_ms: float = 0.0
    wind_dir_deg: float = 180.0
    """Direction the wind comes from, true, clockwise from north [deg]."""
    wind_turb_ms: float = 0.0
    wind_drag_coeff: float = WIND_DRAG_COEFF
    motor_mul: Vec4 = (1.0, 1.0, 1.0, 1.0)
    _turb: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0], init=False)
    """Turbulence state (x, y [m/s]) and the time it was last advanced [s]."""
    _turb_rng: random.Random = field(init=False)
    _gusts: list[tuple[float, Vec3]] = field(default_factory=list, init=False)
    _gust_horizon_s: float = field(default=0.0, init=False)
    _rng: random.Random = field(init=False)
    _mean_wind: list[float] = field(default_factory=lambda: [math.nan, math.nan, 0.0, 0.0],
                                    init=False)
    """(wind_speed_ms, wind_dir_deg) and the mean wind NWU (x, y) [m/s] computed from them:
    recomputed only when either changes (the same arithmetic, so the same bits)."""
    _turb_coef: dict[float, tuple[float, float]] = field(default_factory=dict, init=False)
    """The turbulence step's coefficients (a, s) per step length dt, for σ =
    ``_turb_sigma`` (the same arithmetic as computing them afresh, so the same bits; a
    plant clock of step count × h gives a handful of distinct dt values, and the table is
    cleared past 64)."""
    _turb_sigma: float = field(default=math.nan, init=False)
    _last_eff: Vec4 = field(default=(math.nan,) * 4, init=False)
    """The motor efficiencies ``at`` gave last with motor faults (the same tuple object
    while they stay the same: the plant copies them only when the object changes)."""

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed ^ 0x5EED)
        self._turb_rng = random.Random(self.seed ^ 0x7B2B)

    @property
    def is_calm(self) -> bool:
        return (
            self.wind_force_nwu_n == (0.0, 0.0, 0.0)
            and self.gust_peak_n == 0.0
            and not self.impulses
            and not self.motor_faults
            and self.wind_speed_ms == 0.0
            and self.wind_turb_ms == 0.0
            and self.motor_mul == (1.0, 1.0, 1.0, 1.0)
        )

    def _extend_gusts(self, t_s: float) -> None:
        while self._gust_horizon_s <= t_s + self.gust_duration_s:
            self._gust_horizon_s += self._rng.expovariate(1.0 / self.gust_period_s)
            az = self._rng.uniform(-math.pi, math.pi)
            mag = self.gust_peak_n * self._rng.uniform(0.3, 1.0)
            self._gusts.append(
                (self._gust_horizon_s, (mag * math.cos(az), mag * math.sin(az), 0.0))
            )
        # forget gusts long past, so nothing grows over a long flight
        while self._gusts and self._gusts[0][0] + self.gust_duration_s < t_s:
            self._gusts.pop(0)

    def at(self, t_s: float) -> Disturbance:
        """The disturbance in force at time ``t_s``."""
        if self.is_calm:
            return NO_DISTURBANCE
        fx, fy, fz = self.wind_force_nwu_n
        tx = ty = tz = 0.0
        if self.gust_peak_n > 0.0:
            gusts = self._gusts
            dur = self.gust_duration_s
            if self._gust_horizon_s <= t_s + dur or (gusts and gusts[0][0] + dur < t_s):
                self._extend_gusts(t_s)  # (it has nothing to do otherwise)
            for t0, (gx, gy, gz) in gusts:
                if t0 <= t_s < t0 + self.gust_duration_s:
                    k = 0.5 * (1.0 - math.cos(2.0 * math.pi * (t_s - t0) / self.gust_duration_s))
                    fx += k * gx
                    fy += k * gy
                    fz += k * gz
        for imp in self.impulses:
            if imp.t_s <= t_s < imp.t_s + imp.duration_s:
                fx += imp.force_nwu_n[0]
                fy += imp.force_nwu_n[1]
                fz += imp.force_nwu_n[2]
                tx += imp.torque_n[0]
                ty += imp.torque_n[1]
                tz += imp.torque_n[2]
        if self.wind_speed_ms != 0.0 or self.wind_turb_ms != 0.0:
            wx, wy = self._wind_nwu(t_s)
            k = self.wind_drag_coeff * math.hypot(wx, wy)
            fx += k * wx
            fy += k * wy
        mul = self.motor_mul
        if not self.motor_faults:
            # the same tuple object every step: the plant copies the efficiencies only
            # when the object changes
            return Disturbance((fx, fy, fz), (tx, ty, tz), mul)
        eff = list(mul)
        for fault in self.motor_faults:
            if t_s >= fault.t_s:
                eff[fault.motor - 1] = fault.efficiency * mul[fault.motor - 1]
        e = (eff[0], eff[1], eff[2], eff[3])
        if e == self._last_eff and 0.0 not in e:
            # the previous tuple again (equal non-zero floats have equal bits; a zero's
            # sign would not be seen by ==, so zeros always give a new tuple)
            e = self._last_eff
        else:
            self._last_eff = e
        return Disturbance((fx, fy, fz), (tx, ty, tz), e)

    def _wind_nwu(self, t_s: float) -> tuple[float, float]:
        """Air velocity at ``t_s``, NWU [m/s]: the mean wind plus the turbulence."""
        mean = self._mean_wind
        if self.wind_speed_ms != mean[0] or self.wind_dir_deg != mean[1]:
            d = math.radians(self.wind_dir_deg)
            # it blows toward dir + 180°: north −cos d, east −sin d → NWU y = +sin d
            mean[:] = (self.wind_speed_ms, self.wind_dir_deg,
                       -self.wind_speed_ms * math.cos(d), self.wind_speed_ms * math.sin(d))
        wx = mean[2]
        wy = mean[3]
        turb = self._turb
        sigma = self.wind_turb_ms
        if sigma > 0.0:
            dt = t_s - turb[2] if turb[2] >= 0.0 else 0.0
            turb[2] = t_s
            if dt > 0.0:
                coef = self._turb_coef
                if sigma != self._turb_sigma:
                    coef.clear()
                    self._turb_sigma = sigma
                c = coef.get(dt)
                if c is None:
                    if len(coef) >= 64:
                        coef.clear()
                    a = math.exp(-dt / WIND_TURB_TC_S)
                    c = coef[dt] = (a, sigma * math.sqrt(1.0 - a * a))
                a, s = c
                g = self._turb_rng.gauss
                turb[0] = a * turb[0] + s * g(0.0, 1.0)
                turb[1] = a * turb[1] + s * g(0.0, 1.0)
            wx += turb[0]
            wy += turb[1]
        return wx, wy
