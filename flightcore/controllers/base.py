"""The one interface every controller implements, the registry, and shared helpers.

The built-in controllers (PID, backstepping, sliding mode) are each a :class:`LawController`:
thin classes over the plain functions of ``mavquad.flightcore.laws``, the one implementation of
each law that the batch engine runs too.

Writing your own controller (a plug-in, see ``mavquad.flightcore.controllers.plugins``): subclass
:class:`Controller` (or :class:`ModelInversionController` with one :class:`AxisLaw` per
axis, e.g. :class:`PDLaw`), give it a ``name`` and a CTRL_TYPE ``number``, declare its
gains in ``param_defs`` (:func:`pd_param_defs` does it for PD gains), read them in
``configure`` and decorate the class with :func:`register`. ``examples/pd_controller.py``
is a complete one. A plug-in stays ordinary Python (it is never compiled); the helpers
below (``clamp``, ``sat``, ``wrap_pi``, ``tilt_from_virtual``, ``virtual_from_accel``,
``hover_thrust``) are ``mavquad.flightcore.laws.common``'s, re-exported here.

A controller maps (state estimate, reference and its derivatives) → (U1, U2, U3, U4)
(SPEC §4). It is pure: it imports nothing from ``sim_plant`` or ``mavlink_bridge``, keeps
only its own integrator state, and reads its gains from the parameter store when told
they changed (at the top of a tick).

Horizontal position control yields the thesis's virtual inputs ux, uy (ẍ = ux·U1/m,
ÿ = uy·U1/m, eq. 2.56), turned into attitude setpoints by :func:`tilt_from_virtual`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, ClassVar, Protocol

from mavquad.flightcore.compiled import have_numba, kernels_or_none, use_compiled
from mavquad.flightcore.laws import records
from mavquad.flightcore.laws.common import (  # noqa: F401  (re-exported: the helpers' one definition)
    clamp,
    hover_thrust,
    pitch_from_demand,
    roll_from_demand,
    sat,
    thrust_from_demand,
    tilt_from_virtual,
    virtual_from_accel,
    wrap_pi,
    yaw_from_demand,
)
from mavquad.flightcore.laws.records import (
    IPHI,
    IPHID,
    IPSI,
    IPSID,
    ITH,
    ITHD,
    IX,
    IXD,
    IY,
    IYD,
    IZ,
    IZD,
    fill_reference,
)
from mavquad.flightcore.params import ParamDef, ParamStore
from mavquad.flightcore.types import ControlEffort, Reference, StateEstimate, XyMode, ZMode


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

    # eq. 2.56 coefficients and the thrust limits, computed once (read every tick); the
    # gyroscopic a2 = −Ir/Ixx, a4 = +Ir/Iyy are the physical −ω×h signs, not the thesis's
    # (see sim_plant/dynamics.py and SPEC §3)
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
            "a2": -self.ir / self.ixx,
            "a3": (self.izz - self.ixx) / self.iyy,
            "a4": self.ir / self.iyy,
            "a5": (self.ixx - self.iyy) / self.izz,
            "b1": self.l / self.ixx,
            "b2": self.l / self.iyy,
            "b3": 1.0 / self.izz,
            "hover_thrust_n": self.m * self.g,
            "max_thrust_n": 4.0 * self.b * self.omega_max_rads**2,
        }
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    def __getitem__(self, name: str) -> float:
        """``model["m"]``: a field by name, as the laws read their ``mdl`` argument (so a
        ``PlantModel`` can be passed where a law helper takes ``mdl``, e.g.
        ``hover_thrust(model, φ, ϑ)``; the controllers pass ``records.model_dict(model)``,
        a dict, which is faster)."""
        return getattr(self, name)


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
    """Base of the PID, backstepping and sliding-mode controllers (and of plug-ins)."""

    name: ClassVar[str]
    """Registry key, e.g. "pid": what ``--controller`` takes."""
    number: ClassVar[int]
    """Value of the CTRL_TYPE parameter that selects it (0 … MAX_CTRL_TYPE)."""
    title: ClassVar[str] = ""
    """Words for CTRL_TYPE's description (default: ``name``)."""
    PRESETS: ClassVar[dict[str, dict[str, float]]] = {}
    """Gain presets by name: "tuned" (ours; default: the ``param_defs`` defaults) and
    "thesis" (the thesis tables verbatim; a plug-in may leave it out: CTRL_PRESET=thesis
    then leaves its gains alone)."""

    def __init__(self, model: PlantModel, params: ParamStore) -> None:
        self.model = model
        self.mdl: dict[str, float] = records.model_dict(model)
        """The nominal model as the laws read it (field name → float)."""
        self.params = params
        self.configure()
        self.reset()

    @classmethod
    @abstractmethod
    def param_defs(cls) -> list[ParamDef]:
        """This controller's gains and tunables (defaults: the "tuned" preset)."""

    @classmethod
    def preset(cls, preset: str) -> dict[str, float] | None:
        """The gains of ``preset`` ("tuned" or "thesis"), or None if it has none:
        ``PRESETS[preset]``, and for "tuned" without one the declared defaults."""
        if preset in cls.PRESETS:
            return dict(cls.PRESETS[preset])
        if preset == "tuned":
            return {d.name: d.default for d in cls.param_defs()}
        return None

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


class LawController(Controller):
    """A controller whose law is one of ``mavquad.flightcore.laws``' plain functions (the built-in
    PID, backstepping and sliding mode): the law is written once there and serves this
    vehicle and the batch engine alike; the class keeps what does not fly.

    - :meth:`configure` fills the gains dict ``g`` (``records.gains_dict``) from the
      parameter store, once per change, not per tick;
    - the law-state ``s`` (integrators, ``records.*_STATE`` fields) and the nominal model
      ``mdl`` are dicts of floats made once; :meth:`reset` zeroes ``s`` in place;
    - :meth:`update` copies the estimate and the reference into the preallocated lists
      ``x`` (12 floats, ``records``' estimate layout) and ``r`` (21 floats, its reference
      layout) and calls the law: no per-tick allocation but the returned effort.

    ``compiled`` (default ``mavquad.flightcore.compiled.use_compiled()``: on with numba, off with
    ``MAVQUAD_COMPILED=0``) calls numba's compilation of the same law, the gains, state and
    model then in (1,) structured arrays (``s`` a record view into its array) and ``x``,
    ``r`` in float64 arrays; the numbers are the same bit for bit
    (``tests/test_laws_integration.py``). ``compiled=False``: the plain function, dicts and
    lists.

    Subclasses set ``law_name`` ("pid", "backstepping" or "smc": ``records.LAW_PARAMS``'
    key) and ``law`` (the module with ``update`` and ``reset``)."""

    law_name: ClassVar[str]
    law: ClassVar[ModuleType]

    def __init__(self, model: PlantModel, params: ParamStore,
                 compiled: bool | None = None) -> None:
        want = use_compiled() if compiled is None else compiled and have_numba()
        k = kernels_or_none() if want else None
        self.compiled = k is not None
        """Call ``mavquad.flightcore.compiled``'s njit of the law (else the plain function)."""
        self.g: dict[str, float] = {}
        """The law's gains by field name (``records.*_PARAMS`` maps them to parameters)."""
        if k is not None:
            import numpy as np

            self._g_rec = np.zeros(1, records.LAW_GAINS[self.law_name])
            self._s_rec = np.zeros(1, records.LAW_STATE[self.law_name])
            self._m_rec = records.to_record(records.model_dict(model), records.MODEL_DTYPE)
            self.s: Any = self._s_rec[0]  # a view: the kernel writes through it
            self.x: Any = np.zeros(records.N_X)
            self.r: Any = np.zeros(records.N_R)
            self._kernel = getattr(k, f"{self.law_name}_update")
        else:
            self.s = records.state_dict(self.law_name)
            """The law-state: its integrators [m s or rad s] by field name (a dict, or the
            record the compiled law writes)."""
            self.x = [0.0] * records.N_X
            """The estimate as the law reads it (filled each tick)."""
            self.r = [0.0] * records.N_R
            """The reference as the law reads it (filled each tick)."""
        self._law_update = self.law.update
        super().__init__(model, params)

    def configure(self) -> None:
        self.g = records.gains_dict(self.law_name, self.params)
        if self.compiled:
            records.fill(self._g_rec[0], self.g)

    def reset(self) -> None:
        self.law.reset(self.s)

    def update(self, est: StateEstimate, ref: Reference, inp: ControllerInputs) -> ControlEffort:
        x = self.x
        x[IX], x[IY], x[IZ] = est.pos_nwu_m
        x[IXD], x[IYD], x[IZD] = est.vel_nwu_ms
        x[IPHI], x[ITH], x[IPSI] = est.euler_rad
        x[IPHID], x[ITHD], x[IPSID] = est.euler_rate_rads
        r = self.r
        fill_reference(r, ref)
        if self.compiled:  # the same law, njit-compiled (mavquad.flightcore.compiled); the scalars
            # converted so that the call always matches the one cached signature
            u1, u2, u3, u4, phi_d, theta_d = self._kernel(
                self._g_rec, self._s_rec, self._m_rec, x, r, float(inp.dt_s),
                float(inp.omega_bar_rads), float(inp.max_tilt_rad), bool(inp.limited))
        else:
            u1, u2, u3, u4, phi_d, theta_d = self._law_update(
                self.g, self.s, self.mdl, x, r, inp.dt_s, inp.omega_bar_rads,
                inp.max_tilt_rad, inp.limited)
        return ControlEffort(u1, u2, u3, u4, phi_d, theta_d, ref.yaw_rad)


class AxisLaw(Protocol):
    """One subsystem's law: the acceleration ``v`` it asks of ẍ1 = f(x) + g·u."""

    def demand(self, e: float, e_dot: float, acc_ref: float, dt: float, hold: bool) -> float:
        ...


class ModelInversionController(Controller):
    """The shape backstepping and sliding mode share (thesis §4.1, §4.3): each axis's law
    gives the acceleration ``v`` its error dynamics ask for, and the known plant terms of
    eq. 2.56 are cancelled to turn it into U::

        U1 = m/(cϑcφ)·(v_z + g + Kz|ż|ż)                       (eq. 4.44 / 4.108)
        ux = m/U1·(v_x + Kx|ẋ|ẋ),  uy likewise                 (eq. 4.19, 4.32 / 4.97, 4.103)
        U2 = (v_φ − a1·ψ̇ϑ̇ − a2·Ω̄·ϑ̇ + Kφ|φ̇|φ̇)/b1               (eq. 4.56 / 4.113)
        U3 = (v_ϑ − a3·ψ̇φ̇ − a4·Ω̄·φ̇ + Kϑ|ϑ̇|ϑ̇)/b2               (eq. 4.69 / 4.118)
        U4 = (v_ψ − a5·ϑ̇φ̇ + Kψ|ψ̇|ψ̇)/b3                        (eq. 4.81 / 4.123)

    with errors ε = actual − desired. Subclasses set the six laws ``law_x`` … ``law_yaw``
    in ``configure``.
    """

    law_x: AxisLaw
    law_y: AxisLaw
    law_z: AxisLaw
    law_roll: AxisLaw
    law_pitch: AxisLaw
    law_yaw: AxisLaw

    def reset(self) -> None:
        """Call ``reset()`` on every law that has one (stateless laws need nothing)."""
        for law in (self.law_x, self.law_y, self.law_z, self.law_roll, self.law_pitch,
                    self.law_yaw):
            clear = getattr(law, "reset", None)
            if clear is not None:
                clear()

    def update(self, est: StateEstimate, ref: Reference, inp: ControllerInputs) -> ControlEffort:
        mdl = self.mdl
        dt, hold = inp.dt_s, inp.limited
        phi, theta, psi = est.euler_rad
        phid, thetad, psid = est.euler_rate_rads
        vx, vy, vz = est.vel_nwu_ms
        pos, pos_d, vel_d, acc_d = est.pos_nwu_m, ref.pos_nwu_m, ref.vel_nwu_ms, ref.acc_nwu_mss

        if ref.z_mode == ZMode.POSITION:
            v = self.law_z.demand(pos[2] - pos_d[2], vz - vel_d[2], acc_d[2], dt, hold)
            u1 = thrust_from_demand(mdl, v, phi, theta, vz)
        else:
            u1 = ref.thrust_n
        u1 = clamp(u1, 0.0, mdl["max_thrust_n"])

        if ref.xy_mode == XyMode.POSITION:
            ax = self.law_x.demand(pos[0] - pos_d[0], vx - vel_d[0], acc_d[0], dt, hold) \
                + mdl["kx"] * abs(vx) * vx
            ay = self.law_y.demand(pos[1] - pos_d[1], vy - vel_d[1], acc_d[1], dt, hold) \
                + mdl["ky"] * abs(vy) * vy
            ux, uy = virtual_from_accel(mdl["m"], ax, ay, u1)
            phi_d, theta_d = tilt_from_virtual(ux, uy, psi, inp.max_tilt_rad)
        else:
            phi_d = clamp(ref.roll_rad, -inp.max_tilt_rad, inp.max_tilt_rad)
            theta_d = clamp(ref.pitch_rad, -inp.max_tilt_rad, inp.max_tilt_rad)

        wbar = inp.omega_bar_rads
        # (the rate/acceleration feed-forward is 0 unless a shaped setpoint sets it)
        v = self.law_roll.demand(phi - phi_d, phid - ref.roll_rate_rads, ref.roll_acc_rads2,
                                 dt, hold)
        u2 = roll_from_demand(mdl, v, phid, thetad, psid, wbar)
        v = self.law_pitch.demand(theta - theta_d, thetad - ref.pitch_rate_rads,
                                  ref.pitch_acc_rads2, dt, hold)
        u3 = pitch_from_demand(mdl, v, phid, thetad, psid, wbar)
        v = self.law_yaw.demand(wrap_pi(psi - ref.yaw_rad), psid - ref.yaw_rate_rads,
                                ref.yaw_acc_rads2, dt, hold)
        u4 = yaw_from_demand(mdl, v, phid, thetad, psid)
        return ControlEffort(u1, u2, u3, u4, phi_d, theta_d, ref.yaw_rad)


class PDLaw:
    """The plainest :class:`AxisLaw`: v = ẍd − kp·ε − kd·ε̇, so that (with the plant terms
    cancelled) the error obeys ε̈ + kd·ε̇ + kp·ε = 0: ω = √kp, ζ = kd/(2√kp). Stateless.

    ``kp`` [1/s²] and ``kd`` [1/s] (rad/s² per rad, m/s² per m: the same numbers)."""

    __slots__ = ("kp", "kd")

    def __init__(self, kp: float, kd: float) -> None:
        self.kp = kp
        self.kd = kd

    @classmethod
    def from_params(cls, params: ParamStore, prefix: str, axis: str) -> PDLaw:
        """The law of gains ``{prefix}_{axis}_P`` and ``{prefix}_{axis}_D``
        (as declared by :func:`pd_param_defs`)."""
        return cls(params[f"{prefix}_{axis}_P"], params[f"{prefix}_{axis}_D"])

    def demand(self, e: float, e_dot: float, acc_ref: float, dt: float, hold: bool) -> float:
        return acc_ref - self.kp * e - self.kd * e_dot


def pd_param_defs(prefix: str, gains: dict[str, tuple[float, float]],
                  kp_max: float = 1000.0, kd_max: float = 200.0) -> list[ParamDef]:
    """Parameters ``{prefix}_{axis}_P`` [1/s²] and ``{prefix}_{axis}_D`` [1/s] for each
    ``axis: (kp, kd)`` of ``gains`` (the defaults), ranges [0, kp_max] and [0, kd_max]."""
    defs = []
    for axis, (kp, kd) in gains.items():
        defs.append(ParamDef(f"{prefix}_{axis}_P", kp, 0.0, kp_max, "1/s^2",
                             f"{prefix} {axis.lower()} proportional gain kp "
                             f"(v = -kp e - kd de/dt)"))
        defs.append(ParamDef(f"{prefix}_{axis}_D", kd, 0.0, kd_max, "1/s",
                             f"{prefix} {axis.lower()} derivative gain kd"))
    return defs


# --------------------------------------------------------------------------- the registry


class PluginError(ValueError):
    """A controller that cannot be registered or a plug-in that cannot be loaded; the
    message is one line, meant for the user."""


REGISTRY: dict[str, type[Controller]] = {}
"""Every known controller by name (built-ins first, then plug-ins in loading order)."""

MAX_CTRL_TYPE = 255
"""Largest CTRL_TYPE number a controller may take."""

_RESERVED_PARAMS: set[str] = set()
"""Parameter names of the flight core (see :func:`reserve_param_names`)."""


def reserve_param_names(names: Iterable[str]) -> None:
    """Names no controller may declare (the flight core's own parameters)."""
    _RESERVED_PARAMS.update(names)


def register(cls: type[Controller]) -> type[Controller]:
    """Class decorator: add a controller to :data:`REGISTRY` after checking it (its name
    and CTRL_TYPE number unused, its parameters well formed and clashing with no other
    parameter, its presets naming only its parameters); raises :class:`PluginError`."""
    if REGISTRY.get(getattr(cls, "name", None)) is cls:  # type: ignore[arg-type]
        return cls  # the same class again (a module imported twice): nothing to do
    check_controller(cls)
    REGISTRY[cls.name] = cls
    return cls


def check_controller(cls: type[Controller]) -> None:
    """Raise :class:`PluginError` saying why ``cls`` cannot join :data:`REGISTRY`."""
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise PluginError(f"{cls!r} is not a Controller subclass")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or not name.isprintable() or " " in name:
        raise PluginError(f"controller class {cls.__name__} needs a name (a word, e.g. "
                          f"\"pd\"), not {name!r}")
    what = f"controller {name!r}"
    number = getattr(cls, "number", None)
    if isinstance(number, bool) or not isinstance(number, int) \
            or not 0 <= number <= MAX_CTRL_TYPE:
        raise PluginError(f"{what}: number (its CTRL_TYPE value) must be a whole number in "
                          f"0..{MAX_CTRL_TYPE}, not {number!r}")
    if name in REGISTRY:
        raise PluginError(f"{what}: the name is already taken by "
                          f"{REGISTRY[name].__module__}.{REGISTRY[name].__name__}")
    for other in REGISTRY.values():
        if other.number == number:
            raise PluginError(f"{what}: CTRL_TYPE number {number} is already taken by "
                              f"{other.name!r}")
    if getattr(cls, "__abstractmethods__", None):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise PluginError(f"{what}: methods not implemented: {missing}")
    try:
        defs = cls.param_defs()
    except ValueError as exc:  # a ParamDef refused: name too long, default out of range
        raise PluginError(f"{what}: {exc}") from None
    if not isinstance(defs, list) or not all(isinstance(d, ParamDef) for d in defs):
        raise PluginError(f"{what}: param_defs() must return a list of ParamDef")
    owners = {d.name: o.name for o in REGISTRY.values() for d in o.param_defs()}
    mine: set[str] = set()
    for d in defs:
        if d.name in _RESERVED_PARAMS:
            raise PluginError(f"{what}: parameter {d.name} is a flight-core parameter")
        if d.name in owners:
            raise PluginError(f"{what}: parameter {d.name} is already declared by "
                              f"{owners[d.name]!r}")
        if d.name in mine:
            raise PluginError(f"{what}: parameter {d.name} declared twice")
        mine.add(d.name)
    by_name = {d.name: d for d in defs}
    for preset, values in cls.PRESETS.items():
        for n, v in values.items():
            d = by_name.get(n)
            if d is None:
                raise PluginError(f"{what}: preset {preset!r} sets {n}, not one of its "
                                  f"parameters")
            if not d.min <= v <= d.max:
                raise PluginError(f"{what}: preset {preset!r} sets {n} = {v:g}, outside "
                                  f"[{d.min:g}, {d.max:g}]")


def controller_by_number(number: int) -> type[Controller]:
    for cls in REGISTRY.values():
        if cls.number == number:
            return cls
    raise KeyError(number)
