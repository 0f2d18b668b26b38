"""The one interface every controller implements, the registry, and shared helpers.

A controller maps (state estimate, reference and its derivatives) → (U1, U2, U3, U4)
(SPEC §4). It is pure: it imports nothing from ``sim_plant`` or ``mavlink_bridge``, keeps
only its own integrator state, and reads its gains from the parameter store when told
they changed (at the top of a tick).

Horizontal position control yields the thesis's virtual inputs ux, uy (ẍ = ux·U1/m,
ÿ = uy·U1/m, eq. 2.56), turned into attitude setpoints by :func:`tilt_from_virtual`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

from flightcore.params import ParamDef, ParamStore
from flightcore.types import ControlEffort, Reference, StateEstimate


@dataclass(frozen=True, slots=True)
class PlantModel:
    """The flight controller's nominal model of its airframe (Table 2.1 symbols)."""

    m: float
    g: float
    l: float
    b: float
    d: float
    ixx: float
    iyy: float
    izz: float
    ir: float
    kx: float
    ky: float
    kz: float
    kphi: float
    ktheta: float
    kpsi: float
    omega_max_rads: float

    # eq. 2.56 coefficients and the thrust limits, computed once (read every tick)
    a1: float = field(init=False)
    a2: float = field(init=False)
    a3: float = field(init=False)
    a4: float = field(init=False)
    a5: float = field(init=False)
    b1: float = field(init=False)
    b2: float = field(init=False)
    b3: float = field(init=False)
    hover_thrust_n: float = field(init=False)
    max_thrust_n: float = field(init=False)

    def __post_init__(self) -> None:
        derived = {
            "a1": (self.iyy - self.izz) / self.ixx,
            "a2": self.ir / self.ixx,
            "a3": (self.izz - self.ixx) / self.iyy,
            "a4": -self.ir / self.iyy,
            "a5": (self.ixx - self.iyy) / self.izz,
            "b1": self.l / self.ixx,
            "b2": self.l / self.iyy,
            "b3": 1.0 / self.izz,
            "hover_thrust_n": self.m * self.g,
            "max_thrust_n": 4.0 * self.b * self.omega_max_rads**2,
        }
        for name, value in derived.items():
            object.__setattr__(self, name, value)


@dataclass(slots=True)
class ControllerInputs:
    """What a controller gets each tick besides the estimate and the reference."""

    dt_s: float
    omega_bar_rads: float
    """Ω̄ = Ω1 + Ω3 − Ω2 − Ω4 of the last rotor commands (gyroscopic term, eq. 2.56)."""
    max_tilt_rad: float
    limited: bool
    """The mixer saturated last tick: integrators hold (anti-windup)."""


class Controller(ABC):
    """Base of the PID, backstepping and sliding-mode controllers."""

    name: ClassVar[str]
    """Registry key, e.g. "pid"."""
    number: ClassVar[int]
    """Value of the CTRL_TYPE parameter that selects it."""
    PRESETS: ClassVar[dict[str, dict[str, float]]]
    """Gain presets: "thesis" (the thesis tables verbatim) and "tuned" (ours)."""

    def __init__(self, model: PlantModel, params: ParamStore) -> None:
        self.model = model
        self.params = params
        self.configure()
        self.reset()

    @classmethod
    @abstractmethod
    def param_defs(cls) -> list[ParamDef]:
        """This controller's gains and tunables (defaults: the "tuned" preset)."""

    @abstractmethod
    def configure(self) -> None:
        """Read gains from ``self.params`` (called at start and after any change)."""

    @abstractmethod
    def reset(self) -> None:
        """Clear integrators and memory (on arming, and on switching to it)."""

    @abstractmethod
    def update(
        self, est: StateEstimate, ref: Reference, inp: ControllerInputs
    ) -> ControlEffort:
        """One control step: the thesis's laws for U1..U4."""


REGISTRY: dict[str, type[Controller]] = {}


def register(cls: type[Controller]) -> type[Controller]:
    REGISTRY[cls.name] = cls
    return cls


def controller_by_number(number: int) -> type[Controller]:
    for cls in REGISTRY.values():
        if cls.number == number:
            return cls
    raise KeyError(number)


# --------------------------------------------------------------------------- helpers


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def wrap_pi(a: float) -> float:
    """Wrap an angle to (−π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def sat(s: float, boundary: float) -> float:
    """sign(s) for boundary 0 (the thesis's law), else the boundary-layer sat(s/Φ)."""
    if boundary <= 0.0:
        return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    return clamp(s / boundary, -1.0, 1.0)


def tilt_from_virtual(ux: float, uy: float, psi: float, max_tilt_rad: float) -> tuple[float, float]:
    """Attitude setpoints from the virtual inputs (SPEC §4)::

        φd = asin(ux·sinψ − uy·cosψ)
        ϑd = asin((ux·cosψ + uy·sinψ) / cos φd)

    both clamped to ±max_tilt_rad (and the asin arguments to [−1, 1])."""
    sp, cp = math.sin(psi), math.cos(psi)
    s_lim = math.sin(max_tilt_rad)
    phi_d = math.asin(clamp(ux * sp - uy * cp, -s_lim, s_lim))
    th_d = math.asin(clamp((ux * cp + uy * sp) / math.cos(phi_d), -s_lim, s_lim))
    return phi_d, th_d


def virtual_from_accel(m: float, a_x: float, a_y: float, u1: float) -> tuple[float, float]:
    """ux, uy such that ẍ = ux·U1/m equals the demanded acceleration (eq. 2.56)."""
    u1 = max(u1, 1e-3)
    return m * a_x / u1, m * a_y / u1


def hover_thrust(model: PlantModel, phi: float, theta: float) -> float:
    """U1 that holds altitude at this tilt: m·g/(cosφ·cosϑ), the tilt bounded at 60°."""
    c = max(math.cos(phi) * math.cos(theta), 0.5)
    return model.m * model.g / c


ParamsFor = Callable[[str], float]
