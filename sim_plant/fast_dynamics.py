"""The plant's hot path: ``numba.njit`` of ``mavquad.sim_plant.dynamics``'s own functions.

There is no second copy of the equations here: ``rk4_step_fast`` is
``njit(dynamics.rk4_step_arrays)`` and ``_deriv`` is ``njit(dynamics.derivative_into)``
(``.py_func`` runs the original code object), compiled together with the functions they
call (``derivative``, ``rotor_inputs``, ...) by :func:`mavquad.flightcore.jitcache.njit_functions`.
The plain functions are the tested reference: ``tests/test_plant.py`` checks plain =
compiled bit for bit (``fastmath`` stays off) and both against scipy's ``solve_ivp``.

Why compile: the plain function costs about 13× the compiled call (on Python lists; on
numpy arrays, whose element reads box floats, ~50×), more than half of the tick budget for
100× real time; compiled, a call costs ~1 µs on a quiet machine, most of it numba's argument
dispatch (the arithmetic alone, called from compiled code, ~0.8 µs).

Cache: compiled code is cached on disk, so a warm start costs only the load (~0.3 s, done by
:func:`warm_up` before the first HEARTBEAT). numba would key the cache on
``dynamics.py``'s mtime alone (the file that defines the functions), missing edits to this
file's jit options; the index is stamped instead with a SHA-256 of the contents of
``dynamics.py``, this file and the options (``mavquad.flightcore.jitcache``), so editing either
recompiles on the next start. A compiled kernel in another file that calls these (the
batch engine) is cached under *its* file's key: it should list ``SOURCES`` in its own
``deps``, or it keeps the old plant after an edit. Without numba the plant falls back to
the plain functions.
"""

from __future__ import annotations

import numpy as np

from mavquad.flightcore.jitcache import HAVE_NUMBA, njit_functions
from mavquad.sim_plant import dynamics
from mavquad.sim_plant.dynamics import (
    C_A1,
    C_A2,
    C_A3,
    C_A4,
    C_A5,
    C_B,
    C_B1,
    C_B2,
    C_B3,
    C_D,
    C_G,
    C_IXX,
    C_IYY,
    C_IZZ,
    C_KPHI,
    C_KPSI,
    C_KTH,
    C_KX,
    C_KY,
    C_KZ,
    C_M,
    N_COEFFS,
    pack_coefficients,
)

__all__ = ["HAVE_NUMBA", "N_COEFFS", "SOURCES", "KERNELS", "pack_coefficients",
           "rk4_step_fast", "rk4_advance_fast", "rk4_advance_lag_fast",
           "rotor_lag_factor_fast", "body_rates_fast", "derivative_fast", "_deriv", "warm_up"]

# the coefficient layout under its former names
_M, _G, _B, _D, _KX, _KY, _KZ, _KPHI, _KTH, _KPSI = (C_M, C_G, C_B, C_D, C_KX, C_KY, C_KZ,
                                                     C_KPHI, C_KTH, C_KPSI)
_A1, _A2, _A3, _A4, _A5, _B1, _B2, _B3, _IXX, _IYY, _IZZ = (C_A1, C_A2, C_A3, C_A4, C_A5, C_B1,
                                                            C_B2, C_B3, C_IXX, C_IYY, C_IZZ)

SOURCES = (dynamics.__file__, __file__)
"""The files the compiled plant depends on (for the ``deps`` of a kernel calling it)."""

KERNELS = (dynamics.rotor_inputs, dynamics.external_accels, dynamics.angle_trig,
           dynamics.sin_cos_add, dynamics.stage_trig, dynamics.derivative_u,
           dynamics.derivative, dynamics.derivative_into, dynamics._stage,
           dynamics.body_rates, dynamics.earth_to_body_cs, dynamics.rotor_lag_factor,
           dynamics.rk4_advance_lag, dynamics.rk4_advance, dynamics.rk4_step_arrays)
"""The plain functions compiled here (everything ``rk4_step_arrays`` calls)."""

INLINED = ("rotor_inputs", "external_accels", "angle_trig", "sin_cos_add", "stage_trig",
           "derivative_u", "_stage")
"""Pasted into their callers by numba (``inline="always"``): RK4's four stages then form
one function that LLVM schedules as a whole (the same arithmetic: ``tests/test_plant.py``
checks the bits)."""

JIT_OPTIONS = {"fastmath": False, "_nrt": False}
"""``_nrt=False``: the plant allocates nothing, so it needs none of numba's reference
counting, whose atomic increments on the caller's arrays cost ~20 % of an RK4 step (and
more where two threads' vehicles share an array's reference count, as in the batch)."""

_compiled = njit_functions(KERNELS, deps=SOURCES, cache=True, inline=INLINED, **JIT_OPTIONS)

rk4_step_fast = _compiled["rk4_step_arrays"]
"""``rk4_step_fast(c, s, omega, cmd, tau, h, eff, ext, accel_out)``: in place, see
``dynamics.rk4_step_arrays``."""
rk4_advance_fast = _compiled["rk4_advance"]
"""``rk4_advance_fast(c, s, omega, cmd, tau, h, eff, ext)``: the RK4 step alone, in place
(``dynamics.rk4_advance``)."""
rk4_advance_lag_fast = _compiled["rk4_advance_lag"]
"""``rk4_advance_lag_fast(c, s, omega, cmd, kh, h, eff, ext)``: the same given the rotor
lag's factor (``dynamics.rk4_advance_lag``; what the batch engine's kernel calls)."""
rotor_lag_factor_fast = _compiled["rotor_lag_factor"]
"""``dynamics.rotor_lag_factor`` compiled: the rotor lag's half-step factor e^(−h/(2τ))."""
body_rates_fast = _compiled["body_rates"]
"""``dynamics.body_rates`` compiled: (p, q, r) FLU [rad/s] from the Euler rates."""
derivative_fast = _compiled["derivative"]
"""``dynamics.derivative`` compiled: returns dX/dt as a 12-tuple."""
_deriv = _compiled["derivative_into"]
"""``_deriv(c, s, w1, w2, w3, w4, eff, ext, out)``: ``dynamics.derivative_into`` compiled."""


def warm_up() -> None:
    """Call the kernel once on scratch arrays: loading (or compiling) it takes ~0.3 s, which
    must happen before a real-time loop starts, not in its first tick."""
    s = np.zeros(12)
    s[4] = 1.0
    rk4_step_fast(np.ones(N_COEFFS), s, np.zeros(4), np.zeros(4), 0.02, 0.0025, np.ones(4),
                  np.zeros(6), np.zeros(9))
