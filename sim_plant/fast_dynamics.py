"""A compiled copy of ``dynamics.rk4_step``: the plant's hot path.

Why it exists: measured with ``mavquad bench``, the scalar-Python RK4 of ``dynamics``
costs ~15 µs per 400 Hz step — more than half of the whole tick budget for 100× real
time. This numba kernel does the same arithmetic in ~1 µs. ``dynamics`` stays the
readable reference; ``tests/test_plant.py`` checks that the two agree to 1e-12 and both
against scipy's ``solve_ivp``. Compiled code is cached on disk (``cache=True``), so a
warm start costs only the load. Without numba the plant falls back to ``dynamics``.
"""

from __future__ import annotations

import math

import numpy as np

try:  # pragma: no cover - exercised by whichever is installed
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def njit(*_args, **_kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap


# layout of the coefficient vector (see pack_coefficients)
_M, _G, _B, _D, _KX, _KY, _KZ, _KPHI, _KTH, _KPSI = range(10)
_A1, _A2, _A3, _A4, _A5, _B1, _B2, _B3, _IXX, _IYY, _IZZ = range(10, 21)
N_COEFFS = 21


def pack_coefficients(c) -> np.ndarray:
    """ModelCoefficients → the float64 vector the kernel reads."""
    return np.array(
        [c.m, c.g, c.b, c.d, c.kx, c.ky, c.kz, c.kphi, c.ktheta, c.kpsi, c.a1, c.a2, c.a3,
         c.a4, c.a5, c.b1, c.b2, c.b3, c.ixx, c.iyy, c.izz],
        dtype=np.float64,
    )


@njit(cache=True, fastmath=False)
def _deriv(c, s, w1, w2, w3, w4, eff, ext, out):
    f1 = eff[0] * w1 * w1
    f2 = eff[1] * w2 * w2
    f3 = eff[2] * w3 * w3
    f4 = eff[3] * w4 * w4
    b = c[_B]
    u1 = b * (f1 + f2 + f3 + f4)
    u2 = b * (f4 - f2)
    u3 = b * (f3 - f1)
    u4 = c[_D] * (-f1 + f2 - f3 + f4)
    wbar = w1 + w3 - w2 - w4
    xd = s[1]
    yd = s[3]
    zd = s[5]
    phi = s[6]
    phid = s[7]
    th = s[8]
    thd = s[9]
    psi = s[10]
    psid = s[11]
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cps = math.cos(psi)
    sps = math.sin(psi)
    m = c[_M]
    a_t = u1 / m
    out[0] = xd
    out[1] = (cps * sth * cph + sps * sph) * a_t - c[_KX] * abs(xd) * xd + ext[0] / m
    out[2] = yd
    out[3] = (sps * sth * cph - cps * sph) * a_t - c[_KY] * abs(yd) * yd + ext[1] / m
    out[4] = zd
    out[5] = (cth * cph) * a_t - c[_G] - c[_KZ] * abs(zd) * zd + ext[2] / m
    out[6] = phid
    out[7] = (c[_A1] * thd * psid + c[_A2] * wbar * thd - c[_KPHI] * abs(phid) * phid
              + c[_B1] * u2 + ext[3] / c[_IXX])
    out[8] = thd
    out[9] = (c[_A3] * phid * psid + c[_A4] * wbar * phid - c[_KTH] * abs(thd) * thd
              + c[_B2] * u3 + ext[4] / c[_IYY])
    out[10] = psid
    out[11] = c[_A5] * phid * thd - c[_KPSI] * abs(psid) * psid + c[_B3] * u4 + ext[5] / c[_IZZ]


@njit(cache=True, fastmath=False)
def rk4_step_fast(c, s, omega, cmd, tau, h, eff, ext, accel_out):
    """In place: advance state ``s`` (12) and rotor speeds ``omega`` (4) by ``h``; ``ext``
    is (Fx, Fy, Fz, τx, τy, τz). Writes into ``accel_out`` (9): the end-of-step kinematic
    acceleration NWU [m/s²], body rates FLU [rad/s] and specific force FLU [m/s²]."""
    if tau > 0.0:
        kh = math.exp(-0.5 * h / tau)
    else:
        kh = 0.0
    kf = kh * kh
    wh = np.empty(4)
    wf = np.empty(4)
    for i in range(4):
        wh[i] = cmd[i] + (omega[i] - cmd[i]) * kh
        wf[i] = cmd[i] + (omega[i] - cmd[i]) * kf
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    tmp = np.empty(12)
    _deriv(c, s, omega[0], omega[1], omega[2], omega[3], eff, ext, k1)
    for i in range(12):
        tmp[i] = s[i] + 0.5 * h * k1[i]
    _deriv(c, tmp, wh[0], wh[1], wh[2], wh[3], eff, ext, k2)
    for i in range(12):
        tmp[i] = s[i] + 0.5 * h * k2[i]
    _deriv(c, tmp, wh[0], wh[1], wh[2], wh[3], eff, ext, k3)
    for i in range(12):
        tmp[i] = s[i] + h * k3[i]
    _deriv(c, tmp, wf[0], wf[1], wf[2], wf[3], eff, ext, k4)
    h6 = h / 6.0
    for i in range(12):
        s[i] = s[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    for i in range(4):
        omega[i] = wf[i]
    _deriv(c, s, wf[0], wf[1], wf[2], wf[3], eff, ext, tmp)
    accel_out[0] = tmp[1]
    accel_out[1] = tmp[3]
    accel_out[2] = tmp[5]
    # what the IMU model reads, at the end of the step: body rates from the Euler rates
    # (ZYX kinematics) and the specific force Cᵀ·(a − g_vec) in FLU (plant.py has the same
    # in Python, for reference and for the ground cases)
    phi = s[6]
    th = s[8]
    psi = s[10]
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cps = math.cos(psi)
    sps = math.sin(psi)
    accel_out[3] = s[7] - sth * s[11]
    accel_out[4] = cph * s[9] + sph * cth * s[11]
    accel_out[5] = -sph * s[9] + cph * cth * s[11]
    ax = tmp[1]
    ay = tmp[3]
    az = tmp[5] + c[_G]
    accel_out[6] = cth * cps * ax + cth * sps * ay - sth * az
    accel_out[7] = ((sph * sth * cps - cph * sps) * ax + (sph * sth * sps + cph * cps) * ay
                    + sph * cth * az)
    accel_out[8] = ((cph * sth * cps + sph * sps) * ax + (cph * sth * sps - sph * cps) * ay
                    + cph * cth * az)


def warm_up() -> None:
    """Call the kernel once on scratch arrays: loading (or compiling) it takes ~0.3 s, which
    must happen before a real-time loop starts, not in its first tick."""
    s = np.zeros(12)
    s[4] = 1.0
    rk4_step_fast(np.ones(N_COEFFS), s, np.zeros(4), np.zeros(4), 0.02, 0.0025, np.ones(4),
                  np.zeros(6), np.zeros(9))
