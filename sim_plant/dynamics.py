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
costs nothing in accuracy. This module is hand-written scalar Python rather than numpy:
on 12-element vectors numpy's per-call overhead is ~10× the arithmetic (measured by
``mavquad bench``'s per-stage figures).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_plant.vehicle import Airframe

N_STATES = 12
IX, IXD, IY, IYD, IZ, IZD, IPHI, IPHID, ITH, ITHD, IPSI, IPSID = range(N_STATES)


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


def rotor_inputs(
    c: ModelCoefficients, w1: float, w2: float, w3: float, w4: float,
    e1: float = 1.0, e2: float = 1.0, e3: float = 1.0, e4: float = 1.0,
) -> tuple[float, float, float, float, float]:
    """(U1, U2, U3, U4, Ω̄) of eq. 2.52 from rotor speeds [rad/s] and per-motor
    efficiencies e_i ∈ [0, 1] (1 healthy, 0 failed; scales thrust and torque)."""
    f1 = e1 * w1 * w1
    f2 = e2 * w2 * w2
    f3 = e3 * w3 * w3
    f4 = e4 * w4 * w4
    b = c.b
    return (
        b * (f1 + f2 + f3 + f4),
        b * (f4 - f2),
        b * (f3 - f1),
        c.d * (-f1 + f2 - f3 + f4),
        w1 + w3 - w2 - w4,
    )


def derivative(
    c: ModelCoefficients,
    s: list[float],
    u1: float, u2: float, u3: float, u4: float, wbar: float,
    fx: float, fy: float, fz: float, tx: float, ty: float, tz: float,
) -> list[float]:
    """dX/dt of eq. 2.50 / 2.56 for state ``s`` (thesis order), inputs U and Ω̄,
    external force (fx, fy, fz) NWU [N] and torque (tx, ty, tz) [N m]."""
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
    m = c.m
    a_t = u1 / m
    return [
        xd,
        (cps * sth * cph + sps * sph) * a_t - c.kx * abs(xd) * xd + fx / m,
        yd,
        (sps * sth * cph - cps * sph) * a_t - c.ky * abs(yd) * yd + fy / m,
        zd,
        (cth * cph) * a_t - c.g - c.kz * abs(zd) * zd + fz / m,
        phid,
        c.a1 * thd * psid + c.a2 * wbar * thd - c.kphi * abs(phid) * phid + c.b1 * u2
        + tx / c.ixx,
        thd,
        c.a3 * phid * psid + c.a4 * wbar * phid - c.ktheta * abs(thd) * thd + c.b2 * u3
        + ty / c.iyy,
        psid,
        c.a5 * phid * thd - c.kpsi * abs(psid) * psid + c.b3 * u4 + tz / c.izz,
    ]


def rk4_step(
    c: ModelCoefficients,
    s: list[float],
    omega: list[float],
    omega_cmd: tuple[float, float, float, float],
    tau_s: float,
    h: float,
    eff: tuple[float, float, float, float],
    force_nwu_n: tuple[float, float, float],
    torque_n: tuple[float, float, float],
) -> tuple[list[float], list[float]]:
    """Advance state ``s`` and rotor speeds ``omega`` by ``h`` seconds (classic RK4).

    The rotor command is held over the step; the rotor speed is the exact solution of the
    first-order lag with time constant ``tau_s`` (0 = no lag). Returns (new state, new Ω).
    """
    if tau_s > 0.0:
        k_half = math.exp(-0.5 * h / tau_s)
        k_full = k_half * k_half
    else:
        k_half = k_full = 0.0
    w_half = [wc + (w0 - wc) * k_half for w0, wc in zip(omega, omega_cmd, strict=True)]
    w_full = [wc + (w0 - wc) * k_full for w0, wc in zip(omega, omega_cmd, strict=True)]
    e1, e2, e3, e4 = eff
    fx, fy, fz = force_nwu_n
    tx, ty, tz = torque_n

    u0 = rotor_inputs(c, omega[0], omega[1], omega[2], omega[3], e1, e2, e3, e4)
    uh = rotor_inputs(c, w_half[0], w_half[1], w_half[2], w_half[3], e1, e2, e3, e4)
    uf = rotor_inputs(c, w_full[0], w_full[1], w_full[2], w_full[3], e1, e2, e3, e4)

    k1 = derivative(c, s, *u0, fx, fy, fz, tx, ty, tz)
    hh = 0.5 * h
    s2 = [a + hh * k for a, k in zip(s, k1, strict=True)]
    k2 = derivative(c, s2, *uh, fx, fy, fz, tx, ty, tz)
    s3 = [a + hh * k for a, k in zip(s, k2, strict=True)]
    k3 = derivative(c, s3, *uh, fx, fy, fz, tx, ty, tz)
    s4 = [a + h * k for a, k in zip(s, k3, strict=True)]
    k4 = derivative(c, s4, *uf, fx, fy, fz, tx, ty, tz)
    h6 = h / 6.0
    new = [
        a + h6 * (q1 + 2.0 * q2 + 2.0 * q3 + q4)
        for a, q1, q2, q3, q4 in zip(s, k1, k2, k3, k4, strict=True)
    ]
    return new, w_full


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

    def rhs(_t: float, y: list[float]) -> list[float]:
        s = list(y[:N_STATES])
        w = y[N_STATES:]
        u = rotor_inputs(c, w[0], w[1], w[2], w[3], *eff)
        ds = derivative(c, s, *u, *force_nwu_n, *torque_n)
        if tau_s > 0.0:
            dw = [(wc - wi) / tau_s for wi, wc in zip(w, omega_cmd, strict=True)]
        else:
            dw = [0.0, 0.0, 0.0, 0.0]
        return ds + dw

    return rhs
