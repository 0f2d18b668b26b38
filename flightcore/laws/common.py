"""Helpers every law shares (moved from ``flightcore/controllers/base.py``), as plain
scalar functions over floats using ``math`` only.

Each helper is marked :func:`jitable`: it stays an ordinary Python function (the plain
path calls it as it is), and :func:`make_jitable` lets ``numba``-compiled code call the
very same function (``numba.extending.register_jitable``), so that ``numba.njit`` of a law
compiles it and its helpers from one source. numba is imported only by
:func:`make_jitable`: the plain path never needs it.

``mdl`` arguments are the nominal model (``records.MODEL_DTYPE``'s fields) subscripted by
field name: a dict of floats on the plain path, a numpy record in the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

JITABLE: list[Callable[..., Any]] = []
"""Every function a law may call, in definition order (see :func:`make_jitable`)."""
_REGISTERED: set[int] = set()


def jitable(f: F) -> F:
    """Mark ``f`` as callable from compiled laws; returns ``f`` itself, unchanged."""
    JITABLE.append(f)
    return f


def make_jitable() -> None:
    """Register every :func:`jitable` function of the laws with numba so that compiled
    code can call it (idempotent; imports the law modules first so all are known)."""
    from numba.extending import register_jitable

    from mavquad.flightcore.laws import (  # noqa: F401
        backstepping,
        estimation,
        guidance,
        mixer,
        pid,
        smc,
    )

    if not _REGISTERED:
        _overload_fmod()
    for f in JITABLE:
        if id(f) not in _REGISTERED:
            # _nrt=False: no law allocates, so none needs numba's reference counting, whose
            # atomic increments on the arrays it is given would cost more than many a law
            register_jitable(_nrt=False)(f)
            _REGISTERED.add(id(f))


def _overload_fmod() -> None:
    """numba (0.68) has no ``math.fmod``: give it one through ``np.fmod`` (both are the
    exact IEEE remainder, so compiled and plain agree bit for bit; tests/test_laws.py)."""
    import numpy as np
    from numba.core.errors import TypingError
    from numba.extending import overload

    try:
        from numba import njit

        njit(lambda a, b: math.fmod(a, b))(1.0, 1.0)
        return  # this numba has one
    except TypingError:
        pass

    @overload(math.fmod)
    def _fmod(a, b):  # noqa: ANN001 - numba types
        def impl(a, b):  # noqa: ANN001
            return np.fmod(a, b)

        return impl


@jitable
def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


@jitable
def wrap_pi(a: float) -> float:
    """Wrap an angle to (−π, π]."""
    b = a + math.pi
    if 0.0 < b < 2.0 * math.pi:
        # fmod(b, 2π) is b itself here (IEEE fmod is exact): the same bits, without the
        # division loop (this runs twice a tick)
        return b - math.pi
    a = math.fmod(b, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@jitable
def sat(s: float, boundary: float) -> float:
    """sign(s) for boundary 0 (the thesis's law), else the boundary-layer sat(s/Φ)."""
    if boundary <= 0.0:
        return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    return clamp(s / boundary, -1.0, 1.0)


@jitable
def tilt_from_virtual(ux: float, uy: float, psi: float, max_tilt_rad: float) -> tuple[float, float]:
    """Attitude setpoints from the virtual inputs (SPEC §4)::

        φd = asin(ux·sinψ − uy·cosψ)
        ϑd = asin((ux·cosψ + uy·sinψ) / cos φd)

    both clamped to ±max_tilt_rad (and the asin arguments to [−1, 1]). (Clamping the
    angle rather than the asin argument to ±sin(max_tilt_rad) is the same clamp, asin
    being monotonic, to the last bit, and saves a sine a tick.)"""
    sp, cp = math.sin(psi), math.cos(psi)
    phi_d = clamp(math.asin(clamp(ux * sp - uy * cp, -1.0, 1.0)), -max_tilt_rad, max_tilt_rad)
    th_d = clamp(math.asin(clamp((ux * cp + uy * sp) / math.cos(phi_d), -1.0, 1.0)),
                 -max_tilt_rad, max_tilt_rad)
    return phi_d, th_d


@jitable
def virtual_from_accel(m: float, a_x: float, a_y: float, u1: float) -> tuple[float, float]:
    """ux, uy such that ẍ = ux·U1/m equals the demanded acceleration (eq. 2.56)."""
    u1 = max(u1, 1e-3)
    return m * a_x / u1, m * a_y / u1


@jitable
def hover_thrust(mdl: Any, phi: float, theta: float) -> float:
    """U1 [N] that holds altitude at this tilt: m·g/(cosφ·cosϑ), the tilt bounded at 60°."""
    c = max(math.cos(phi) * math.cos(theta), 0.5)
    return mdl["m"] * mdl["g"] / c


# ------------------------------------------------- model inversion (backstepping, SMC)
# The known plant terms of eq. 2.56 cancelled, turning each axis's demanded acceleration
# v into U (flightcore/controllers/base.py ModelInversionController explains the shape).


@jitable
def thrust_from_demand(mdl: Any, v: float, phi: float, theta: float, vz: float) -> float:
    """U1 = m/(cϑcφ)·(v_z + g + Kz|ż|ż) [N] (eq. 4.44 / 4.108), the tilt bounded at 60°."""
    c = max(math.cos(phi) * math.cos(theta), 0.5)
    return mdl["m"] / c * (v + mdl["g"] + mdl["kz"] * abs(vz) * vz)


@jitable
def roll_from_demand(mdl: Any, v: float, phid: float, thetad: float, psid: float,
                     wbar: float) -> float:
    """U2 = (v_φ − a1·ψ̇ϑ̇ − a2·Ω̄·ϑ̇ + Kφ|φ̇|φ̇)/b1 [N] (eq. 4.56 / 4.113)."""
    return (v - mdl["a1"] * psid * thetad - mdl["a2"] * wbar * thetad
            + mdl["kphi"] * abs(phid) * phid) / mdl["b1"]


@jitable
def pitch_from_demand(mdl: Any, v: float, phid: float, thetad: float, psid: float,
                      wbar: float) -> float:
    """U3 = (v_ϑ − a3·ψ̇φ̇ − a4·Ω̄·φ̇ + Kϑ|ϑ̇|ϑ̇)/b2 [N] (eq. 4.69 / 4.118)."""
    return (v - mdl["a3"] * psid * phid - mdl["a4"] * wbar * phid
            + mdl["ktheta"] * abs(thetad) * thetad) / mdl["b2"]


@jitable
def yaw_from_demand(mdl: Any, v: float, phid: float, thetad: float, psid: float) -> float:
    """U4 = (v_ψ − a5·ϑ̇φ̇ + Kψ|ψ̇|ψ̇)/b3 [N m] (eq. 4.81 / 4.123)."""
    return (v - mdl["a5"] * thetad * phid + mdl["kpsi"] * abs(psid) * psid) / mdl["b3"]
