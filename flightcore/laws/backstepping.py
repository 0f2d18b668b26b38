"""Integral backstepping law (thesis §4.1; ``flightcore/controllers/backstepping.py``
explains the design): a plain function, the integrators χ in ``s``
(``records.BS_STATE``), the gains κa, κb, λ per axis in ``g`` (``records.BS_GAINS``)."""

from __future__ import annotations

from typing import Any

from mavquad.flightcore.laws.common import (
    clamp,
    jitable,
    pitch_from_demand,
    roll_from_demand,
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
    R_AX,
    R_AY,
    R_AZ,
    R_PITCH,
    R_PITCH_ACC,
    R_PITCH_RATE,
    R_ROLL,
    R_ROLL_ACC,
    R_ROLL_RATE,
    R_THRUST,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_XYPOS,
    R_Y,
    R_YAW,
    R_YAW_ACC,
    R_YAW_RATE,
    R_Z,
    R_ZPOS,
)


@jitable
def demand(ka: float, kb: float, lam: float, chi: float, e: float, e_dot: float,
           acc_ref: float, dt: float, hold: bool) -> tuple[float, float]:
    """One axis: (v, new χ). v = −κb·ε_b − ε_a + ẍ1d − κa·ε̇_a − λ·ε_a with
    ε_b = ε̇_a + κa·ε_a + λ·χ; χ = ∫ε_a dt, clamped to ±5, held while ``hold``."""
    if lam and not hold:
        chi = clamp(chi + e * dt, -5.0, 5.0)
    eb = e_dot + ka * e + lam * chi
    return -kb * eb - e + acc_ref - ka * e_dot - lam * e, chi


@jitable
def reset(s: Any) -> None:
    """Zero the integrators."""
    s["x_chi"] = 0.0
    s["y_chi"] = 0.0
    s["z_chi"] = 0.0
    s["roll_chi"] = 0.0
    s["pitch_chi"] = 0.0
    s["yaw_chi"] = 0.0


@jitable
def update(g: Any, s: Any, mdl: Any, x: Any, r: Any, dt: float, wbar: float,
           max_tilt: float, hold: bool) -> tuple[float, float, float, float, float, float]:
    """One backstepping step: (U1 [N], U2 [N], U3 [N], U4 [N m], φd [rad], ϑd [rad]);
    ``dt`` [s], ``wbar`` Ω̄ [rad/s], ``max_tilt`` [rad], ``hold``: integrators hold."""
    phi = x[IPHI]
    theta = x[ITH]
    psi = x[IPSI]
    phid = x[IPHID]
    thetad = x[ITHD]
    psid = x[IPSID]
    vx = x[IXD]
    vy = x[IYD]
    vz = x[IZD]

    if r[R_ZPOS] > 0.5:
        v, chi = demand(g["z_ka"], g["z_kb"], g["z_lam"], s["z_chi"], x[IZ] - r[R_Z],
                        vz - r[R_VZ], r[R_AZ], dt, hold)
        s["z_chi"] = chi
        u1 = thrust_from_demand(mdl, v, phi, theta, vz)
    else:
        u1 = r[R_THRUST]
    u1 = clamp(u1, 0.0, mdl["max_thrust_n"])

    if r[R_XYPOS] > 0.5:
        v, chi = demand(g["x_ka"], g["x_kb"], g["x_lam"], s["x_chi"], x[IX] - r[R_X],
                        vx - r[R_VX], r[R_AX], dt, hold)
        s["x_chi"] = chi
        ax = v + mdl["kx"] * abs(vx) * vx
        v, chi = demand(g["y_ka"], g["y_kb"], g["y_lam"], s["y_chi"], x[IY] - r[R_Y],
                        vy - r[R_VY], r[R_AY], dt, hold)
        s["y_chi"] = chi
        ay = v + mdl["ky"] * abs(vy) * vy
        ux, uy = virtual_from_accel(mdl["m"], ax, ay, u1)
        phi_d, theta_d = tilt_from_virtual(ux, uy, psi, max_tilt)
    else:
        phi_d = clamp(r[R_ROLL], -max_tilt, max_tilt)
        theta_d = clamp(r[R_PITCH], -max_tilt, max_tilt)

    v, chi = demand(g["roll_ka"], g["roll_kb"], g["roll_lam"], s["roll_chi"], phi - phi_d,
                    phid - r[R_ROLL_RATE], r[R_ROLL_ACC], dt, hold)
    s["roll_chi"] = chi
    u2 = roll_from_demand(mdl, v, phid, thetad, psid, wbar)
    v, chi = demand(g["pitch_ka"], g["pitch_kb"], g["pitch_lam"], s["pitch_chi"],
                    theta - theta_d, thetad - r[R_PITCH_RATE], r[R_PITCH_ACC], dt, hold)
    s["pitch_chi"] = chi
    u3 = pitch_from_demand(mdl, v, phid, thetad, psid, wbar)
    v, chi = demand(g["yaw_ka"], g["yaw_kb"], g["yaw_lam"], s["yaw_chi"],
                    wrap_pi(psi - r[R_YAW]), psid - r[R_YAW_RATE], r[R_YAW_ACC], dt,
                    hold)
    s["yaw_chi"] = chi
    u4 = yaw_from_demand(mdl, v, phid, thetad, psid)
    return u1, u2, u3, u4, phi_d, theta_d
