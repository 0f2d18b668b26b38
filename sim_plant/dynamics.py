"""The thesis rigid body (eq. 2.50, 2.52, 2.56) and its fixed-step RK4 integration.

State (eq. 2.53), NWU earth frame / thesis Euler angles::

    X = (x, ẋ, y, ẏ, z, ż, φ, φ̇, ϑ, ϑ̇, ψ, ψ̇)

Translational (eq. 2.50, drag sign made physical, SPEC §7.4)::

    ẍ = (cψ sϑ cφ + sψ sφ)·U1/m − Kx·|ẋ|·ẋ + Fx/m
    ÿ = (sψ sϑ cφ − cψ sφ)·U1/m − Ky·|ẏ|·ẏ + Fy/m
    z̈ = (cϑ cφ)·U1/m − g − Kz·|ż|·ż + Fz/m

Rotational (eq. 2.56)::

    φ̈ = a1·ϑ̇ψ̇ + a2·Ω̄·ϑ̇ − Kφ·|φ̇|·φ̇ + b1·U2 + τx/Ixx
    ϑ̈ = a3·φ̇ψ̇ + a4·Ω̄·φ̇ − Kϑ·|ϑ̇|·ϑ̇ + b2·U3 + τy/Iyy
    ψ̈ = a5·φ̇ϑ̇ − Kψ·|ψ̇|·ψ̇ + b3·U4 + τz/Izz

    a1 = (Iyy − Izz)/Ixx, a2 = −Ir/Ixx, a3 = (Izz − Ixx)/Iyy, a4 = +Ir/Iyy,
    a5 = (Ixx − Iyy)/Izz

The gyroscopic signs are not the thesis's (SPEC §3): the rotors' angular momentum is
h = Ir·Ω̄ along body z (M1/M3 spin counter-clockwise seen from above, which eq. 2.52d's
yaw sign implies), and the body feels the torque −ω×h, so φ̈ gets −(Ir/Ixx)·ϑ̇·Ω̄ and
ϑ̈ gets +(Ir/Iyy)·φ̇·Ω̄. The thesis's a2 = +Ir/Ixx, a4 = −Ir/Iyy belong to §2.2.5's
opposite spin directions. ``tests/test_plant.py`` pins the sign with a precession.

Inputs from rotor speeds (eq. 2.52 with U3's sign fixed, SPEC §7.1)::

    U1 = b(Ω1² + Ω2² + Ω3² + Ω4²), U2 = b(Ω4² − Ω2²), U3 = b(Ω3² − Ω1²),
    U4 = d(−Ω1² + Ω2² − Ω3² + Ω4²),   Ω̄ = Ω1 + Ω3 − Ω2 − Ω4

(F, τ) are external disturbances (wind force in NWU [N], torque impulses [N m]).

The rotor speeds follow a first-order lag toward their (held) command, integrated exactly
(Ω(t) = Ωc + (Ω0 − Ωc)·e^(−t/τ)) and sampled at the RK4 stage times, so the rotor model
costs nothing in accuracy.

RK4's four stages share what does not depend on the stage state, computed once a step:
the inputs U at each rotor-speed sample, the external accelerations F/m and τ/I, and the
sines and cosines of the step's starting angles, from which each stage's own follow by the
angle-addition formulas (:func:`sin_cos_add`: within 2.3e-16 of the C library's, and 9
library calls a step fewer).

One source for one vehicle and for many: the functions below are the plant, written once
as plain Python over floats (``math`` only; no numpy calls, classes, closures or globals
but module constants). They read their arguments by index, so the same function takes
Python lists or tuples (the plain path) or numpy float64 arrays (the compiled path), and
``mavquad.sim_plant.fast_dynamics`` compiles these very functions with ``numba.njit`` (no second
copy; ``tests/test_plant.py`` checks plain = compiled bit for bit). Intermediate stage
states and derivatives are tuples, not arrays: numba keeps them in registers, Python builds
them cheaply. Scalar Python rather than numpy for the plain path: on 12-element vectors
numpy's per-call overhead is ~10× the arithmetic.

Arguments of the kernels (all indexable, float):

- ``c``: the coefficient vector of :func:`pack_coefficients` (``C_*`` indices, N_COEFFS),
- ``s``: the state X (12), ``omega``: rotor speeds Ω1..Ω4 [rad/s], ``cmd``: their commands,
- ``eff``: per-motor efficiencies e_i ∈ [0, 1] (1 healthy, 0 failed; scales thrust and
  torque), ``ext``: (Fx, Fy, Fz) NWU [N] and (τx, τy, τz) [N m],
- ``tau``: the rotor time constant [s] (0 = no lag), ``h``: the step [s].

Any edit to this file recompiles the kernel at the next start (several seconds, once): its disk
cache is keyed on a hash of this file's contents (see ``mavquad.sim_plant.fast_dynamics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavquad.sim_plant.vehicle import Airframe

N_STATES = 12
IX, IXD, IY, IYD, IZ, IZD, IPHI, IPHID, ITH, ITHD, IPSI, IPSID = range(N_STATES)

# layout of the coefficient vector (see pack_coefficients)
C_M, C_G, C_B, C_D, C_KX, C_KY, C_KZ, C_KPHI, C_KTH, C_KPSI = range(10)
C_A1, C_A2, C_A3, C_A4, C_A5, C_B1, C_B2, C_B3, C_IXX, C_IYY, C_IZZ = range(10, 21)
N_COEFFS = 21
N_OUTPUTS = 9
"""Length of ``accel_out`` of :func:`rk4_step_arrays`."""


@dataclass(frozen=True, slots=True)
class ModelCoefficients:
    """The constant coefficients of eq. 2.56, from Table 2.1."""

    m: float
    g: float
    b: float
    d: float
    kx: float
    ky: float
    kz: float
    kphi: float
    ktheta: float
    kpsi: float
    a1: float
    a2: float
    a3: float
    a4: float
    a5: float
    b1: float
    b2: float
    b3: float
    ixx: float
    iyy: float
    izz: float

    @classmethod
    def from_airframe(cls, a: Airframe) -> ModelCoefficients:
        return cls(
            m=a.mass_kg,
            g=a.gravity_mss,
            b=a.thrust_coeff_b,
            d=a.drag_coeff_d,
            kx=a.kx,
            ky=a.ky,
            kz=a.kz,
            kphi=a.kphi,
            ktheta=a.ktheta,
            kpsi=a.kpsi,
            a1=(a.iyy_kgm2 - a.izz_kgm2) / a.ixx_kgm2,
            a2=-a.rotor_inertia_kgm2 / a.ixx_kgm2,
            a3=(a.izz_kgm2 - a.ixx_kgm2) / a.iyy_kgm2,
            a4=a.rotor_inertia_kgm2 / a.iyy_kgm2,
            a5=(a.ixx_kgm2 - a.iyy_kgm2) / a.izz_kgm2,
            b1=a.arm_length_m / a.ixx_kgm2,
            b2=a.arm_length_m / a.iyy_kgm2,
            b3=1.0 / a.izz_kgm2,
            ixx=a.ixx_kgm2,
            iyy=a.iyy_kgm2,
            izz=a.izz_kgm2,
        )


def pack_coefficients(c: ModelCoefficients) -> np.ndarray:
    """ModelCoefficients → the float64 vector the kernels read (``C_*`` order)."""
    return np.array(
        [c.m, c.g, c.b, c.d, c.kx, c.ky, c.kz, c.kphi, c.ktheta, c.kpsi, c.a1, c.a2, c.a3,
         c.a4, c.a5, c.b1, c.b2, c.b3, c.ixx, c.iyy, c.izz],
        dtype=np.float64,
    )


# ----------------------------------------------------------------------------- kernels
# Plain Python over floats, compiled unchanged by mavquad.sim_plant.fast_dynamics: keep to math,
# indexing, tuples and module constants (see the module docstring).


def rotor_inputs(c, w1: float, w2: float, w3: float, w4: float,
                 eff) -> tuple[float, float, float, float, float]:
    """(U1, U2, U3, U4, Ω̄) of eq. 2.52 from rotor speeds [rad/s] and the per-motor
    efficiencies ``eff`` (U1..U3 [N], U4 [N m], Ω̄ [rad/s])."""
    f1 = eff[0] * w1 * w1
    f2 = eff[1] * w2 * w2
    f3 = eff[2] * w3 * w3
    f4 = eff[3] * w4 * w4
    b = c[C_B]
    return (
        b * (f1 + f2 + f3 + f4),
        b * (f4 - f2),
        b * (f3 - f1),
        c[C_D] * (-f1 + f2 - f3 + f4),
        w1 + w3 - w2 - w4,
    )


def external_accels(c, ext) -> tuple[float, float, float, float, float, float]:
    """The external force and torque ``ext`` as accelerations: (Fx/m, Fy/m, Fz/m [m/s²],
    τx/Ixx, τy/Iyy, τz/Izz [rad/s²])."""
    m = c[C_M]
    return (ext[0] / m, ext[1] / m, ext[2] / m, ext[3] / c[C_IXX], ext[4] / c[C_IYY],
            ext[5] / c[C_IZZ])


def angle_trig(s) -> tuple[float, float, float, float, float, float]:
    """(sin φ, cos φ, sin ϑ, cos ϑ, sin ψ, cos ψ) of state ``s``."""
    return (math.sin(s[6]), math.cos(s[6]), math.sin(s[8]), math.cos(s[8]),
            math.sin(s[10]), math.cos(s[10]))


SMALL_ANGLE_RAD = 0.02
"""Largest angle increment :func:`sin_cos_add` takes by its series (below)."""


def sin_cos_add(s0: float, c0: float, d: float, angle: float) -> tuple[float, float]:
    """(sin, cos) of ``angle`` = a0 + ``d`` from s0 = sin a0, c0 = cos a0.

    For |d| <= SMALL_ANGLE_RAD by the angle-addition formulas, with sin d and cos d from
    their Taylor series to d⁷ and d⁸ (the first term left out is below 1e-20, far under
    the last bit of either); else (a fast spin, a non-finite d) the C library's sine and
    cosine of ``angle``. Why: RK4's last three stages move the angles by h/2·rate or
    h·rate, under 0.02 rad below 8 rad/s at 400 Hz, and this costs a few multiplications
    where a library call costs a call and the spilling of every register around it (the
    RK4 step 20 % faster compiled, measured side by side). The results are within 2.3e-16
    of the library's sine and cosine of the unrounded a0 + ``d`` (``tests/test_plant.py``,
    |a0| up to 40 rad); against those of the rounded ``angle``, the sum's own rounding (half
    a unit in its last place) adds to that. The plain and compiled paths compute the same
    bits."""
    if abs(d) <= SMALL_ANGLE_RAD:
        d2 = d * d
        sd = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))))
        cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)
                                                           * (1.0 - d2 * (1.0 / 56.0))))
        return s0 * cd + c0 * sd, c0 * cd - s0 * sd
    return math.sin(angle), math.cos(angle)


def stage_trig(t0, a: float, k, st) -> tuple[float, float, float, float, float, float]:
    """:func:`angle_trig` of the RK4 stage state ``st`` = s + a·k, from that of s
    (``t0``) by :func:`sin_cos_add`."""
    sph, cph = sin_cos_add(t0[0], t0[1], a * k[6], st[6])
    sth, cth = sin_cos_add(t0[2], t0[3], a * k[8], st[8])
    sps, cps = sin_cos_add(t0[4], t0[5], a * k[10], st[10])
    return sph, cph, sth, cth, sps, cps


def derivative_u(c, s, trig, u, fa) -> tuple:
    """dX/dt of eq. 2.50 / 2.56 (12 floats, thesis order) for state ``s`` with its angles'
    ``trig`` (:func:`angle_trig`), inputs ``u`` = (U1, U2, U3, U4, Ω̄) of
    :func:`rotor_inputs` and external accelerations ``fa`` of :func:`external_accels`
    (what RK4's stages share, computed once a step)."""
    u1, u2, u3, u4, wbar = u
    sph, cph, sth, cth, sps, cps = trig
    xd = s[1]
    yd = s[3]
    zd = s[5]
    phid = s[7]
    thd = s[9]
    psid = s[11]
    a_t = u1 / c[C_M]
    return (
        xd,
        (cps * sth * cph + sps * sph) * a_t - c[C_KX] * abs(xd) * xd + fa[0],
        yd,
        (sps * sth * cph - cps * sph) * a_t - c[C_KY] * abs(yd) * yd + fa[1],
        zd,
        (cth * cph) * a_t - c[C_G] - c[C_KZ] * abs(zd) * zd + fa[2],
        phid,
        (c[C_A1] * thd * psid + c[C_A2] * wbar * thd - c[C_KPHI] * abs(phid) * phid
         + c[C_B1] * u2 + fa[3]),
        thd,
        (c[C_A3] * phid * psid + c[C_A4] * wbar * phid - c[C_KTH] * abs(thd) * thd
         + c[C_B2] * u3 + fa[4]),
        psid,
        c[C_A5] * phid * thd - c[C_KPSI] * abs(psid) * psid + c[C_B3] * u4 + fa[5],
    )


def derivative(c, s, w1: float, w2: float, w3: float, w4: float, eff, ext) -> tuple:
    """dX/dt of eq. 2.50 / 2.56 (12 floats, thesis order) for state ``s`` with rotor
    speeds Ω1..Ω4 [rad/s], efficiencies ``eff`` and external force/torque ``ext``."""
    return derivative_u(c, s, angle_trig(s), rotor_inputs(c, w1, w2, w3, w4, eff),
                        external_accels(c, ext))


def derivative_into(c, s, w1: float, w2: float, w3: float, w4: float, eff, ext,
                    out) -> None:
    """:func:`derivative` written into ``out`` (12)."""
    d = derivative(c, s, w1, w2, w3, w4, eff, ext)
    for i in range(12):
        out[i] = d[i]


def _stage(s, a: float, k) -> tuple:
    """The RK4 stage state s + a·k (12 floats)."""
    return (
        s[0] + a * k[0], s[1] + a * k[1], s[2] + a * k[2], s[3] + a * k[3],
        s[4] + a * k[4], s[5] + a * k[5], s[6] + a * k[6], s[7] + a * k[7],
        s[8] + a * k[8], s[9] + a * k[9], s[10] + a * k[10], s[11] + a * k[11],
    )


def body_rates(cph: float, sph: float, cth: float, sth: float, phid: float, thd: float,
               psid: float) -> tuple[float, float, float]:
    """Body angular rate (p, q, r) FLU [rad/s] from the Euler rates (ZYX kinematics),
    given cos/sin of φ and ϑ."""
    return (
        phid - sth * psid,
        cph * thd + sph * cth * psid,
        -sph * thd + cph * cth * psid,
    )


def earth_to_body_cs(cph: float, sph: float, cth: float, sth: float, cps: float, sps: float,
                     x: float, y: float, z: float) -> tuple[float, float, float]:
    """Cᵀ·v with C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4), given cos/sin of φ, ϑ, ψ: an NWU
    vector in body FLU."""
    # rows of Cᵀ are the columns of C
    return (
        cth * cps * x + cth * sps * y - sth * z,
        (sph * sth * cps - cph * sps) * x + (sph * sth * sps + cph * cps) * y + sph * cth * z,
        (cph * sth * cps + sph * sps) * x + (cph * sth * sps - sph * cps) * y + cph * cth * z,
    )


def earth_to_body(phi: float, th: float, psi: float, v) -> tuple[float, float, float]:
    """Cᵀ·v with C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4): an NWU vector in body FLU."""
    return earth_to_body_cs(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                            math.cos(psi), math.sin(psi), v[0], v[1], v[2])


def rotor_lag_factor(tau: float, h: float) -> float:
    """e^(−h/(2τ)): the share of a rotor's speed error left after half a step ``h`` [s] of
    the first-order lag with time constant ``tau`` [s] (0 = no lag: nothing left)."""
    if tau > 0.0:
        return math.exp(-0.5 * h / tau)
    return 0.0


def rk4_advance(c, s, omega, cmd, tau: float, h: float, eff, ext) -> None:
    """In place: advance state ``s`` (12) and rotor speeds ``omega`` (4) by ``h`` seconds
    (classic RK4), the rotor command ``cmd`` held over the step, the rotor speed the exact
    solution of the first-order lag with time constant ``tau`` (0 = no lag)."""
    rk4_advance_lag(c, s, omega, cmd, rotor_lag_factor(tau, h), h, eff, ext)


def rk4_advance_lag(c, s, omega, cmd, kh: float, h: float, eff, ext) -> None:
    """:func:`rk4_advance` given the rotor lag's half-step factor ``kh``
    (:func:`rotor_lag_factor`): what the batch engine's kernel calls (compiled), ``kh``
    computed once a flight; it reads no IMU outputs."""
    kf = kh * kh
    wh1 = cmd[0] + (omega[0] - cmd[0]) * kh
    wh2 = cmd[1] + (omega[1] - cmd[1]) * kh
    wh3 = cmd[2] + (omega[2] - cmd[2]) * kh
    wh4 = cmd[3] + (omega[3] - cmd[3]) * kh
    wf1 = cmd[0] + (omega[0] - cmd[0]) * kf
    wf2 = cmd[1] + (omega[1] - cmd[1]) * kf
    wf3 = cmd[2] + (omega[2] - cmd[2]) * kf
    wf4 = cmd[3] + (omega[3] - cmd[3]) * kf
    fa = external_accels(c, ext)
    uh = rotor_inputs(c, wh1, wh2, wh3, wh4, eff)
    hh = 0.5 * h
    t1 = angle_trig(s)
    k1 = derivative_u(c, s, t1, rotor_inputs(c, omega[0], omega[1], omega[2], omega[3], eff),
                      fa)
    s2 = _stage(s, hh, k1)
    k2 = derivative_u(c, s2, stage_trig(t1, hh, k1, s2), uh, fa)
    s3 = _stage(s, hh, k2)
    k3 = derivative_u(c, s3, stage_trig(t1, hh, k2, s3), uh, fa)
    s4 = _stage(s, h, k3)
    k4 = derivative_u(c, s4, stage_trig(t1, h, k3, s4), rotor_inputs(c, wf1, wf2, wf3, wf4, eff),
                      fa)
    h6 = h / 6.0
    for i in range(12):
        s[i] = s[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    omega[0] = wf1
    omega[1] = wf2
    omega[2] = wf3
    omega[3] = wf4


def rk4_step_arrays(c, s, omega, cmd, tau: float, h: float, eff, ext, accel_out) -> None:
    """:func:`rk4_advance`, then write into ``accel_out`` (9) what the IMU model reads at
    the end of the step: the kinematic acceleration NWU [m/s²], the body rates FLU
    [rad/s] and the specific force Cᵀ·(a − g_vec) FLU [m/s²]."""
    rk4_advance(c, s, omega, cmd, tau, h, eff, ext)
    trig = angle_trig(s)  # (once: the derivative and the body-frame outputs share it)
    d = derivative_u(c, s, trig, rotor_inputs(c, omega[0], omega[1], omega[2], omega[3], eff),
                     external_accels(c, ext))
    ax = d[1]
    ay = d[3]
    az = d[5]
    accel_out[0] = ax
    accel_out[1] = ay
    accel_out[2] = az
    sph, cph, sth, cth, sps, cps = trig
    p, q, r = body_rates(cph, sph, cth, sth, s[7], s[9], s[11])
    accel_out[3] = p
    accel_out[4] = q
    accel_out[5] = r
    fx, fy, fz = earth_to_body_cs(cph, sph, cth, sth, cps, sps, ax, ay, az + c[C_G])
    accel_out[6] = fx
    accel_out[7] = fy
    accel_out[8] = fz


# ----------------------------------------------------------------------------- reference


def continuous_rhs(
    c: ModelCoefficients,
    omega_cmd: tuple[float, float, float, float],
    tau_s: float,
    eff: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
    force_nwu_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
    torque_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
):
    """The same model as a 16-state ODE right-hand side (12 body states + 4 rotor
    speeds) for scipy's ``solve_ivp``: the reference the integrator is checked against."""
    cv = pack_coefficients(c).tolist()
    ext = tuple(force_nwu_n) + tuple(torque_n)

    def rhs(_t: float, y) -> list[float]:
        y = list(y)
        w = y[N_STATES:]
        ds = derivative(cv, y, w[0], w[1], w[2], w[3], eff, ext)
        if tau_s > 0.0:
            dw = [(wc - wi) / tau_s for wi, wc in zip(w, omega_cmd, strict=True)]
        else:
            dw = [0.0, 0.0, 0.0, 0.0]
        return list(ds) + dw

    return rhs
