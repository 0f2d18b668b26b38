"""Sliding mode law (thesis §4.3; ``flightcore/controllers/smc.py`` explains the design):
a plain function, no memory (``records.SMC_STATE`` is a placeholder), the gains ζsw, ζlin,
η, Φ per axis in ``g`` (``records.SMC_GAINS``)."""

from __future__ import annotations

from typing import Any

from mavquad.flightcore.laws.common import (
    clamp,
    jitable,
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
def demand(zsw: float, zlin: float, eta: float, phi: float, e: float, e_dot: float,
           acc_ref: float) -> float:
    """One axis: v = −ζsw·sat(s/Φ) − ζlin·s + ẍd − η·ε̇ with s = ε̇ + η·ε (eq. 4.93, 4.95)."""
    s = e_dot + eta * e
    return -zsw * sat(s, phi) - zlin * s + acc_ref - eta * e_dot


@jitable
def reset(s: Any) -> None:
    """Sliding mode keeps no memory."""
    s["unused"] = 0.0


@jitable
def update(g: Any, s: Any, mdl: Any, x: Any, r: Any, dt: float, wbar: float,
           max_tilt: float, hold: bool) -> tuple[float, float, float, float, float, float]:
    """One sliding-mode step: (U1 [N], U2 [N], U3 [N], U4 [N m], φd [rad], ϑd [rad]);
    ``wbar`` Ω̄ [rad/s], ``max_tilt`` [rad]; ``s``, ``dt`` and ``hold`` unused."""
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
        v = demand(g["z_zsw"], g["z_zlin"], g["z_eta"], g["z_phi"], x[IZ] - r[R_Z],
                   vz - r[R_VZ], r[R_AZ])
        u1 = thrust_from_demand(mdl, v, phi, theta, vz)
    else:
        u1 = r[R_THRUST]
    u1 = clamp(u1, 0.0, mdl["max_thrust_n"])

    if r[R_XYPOS] > 0.5:
        ax = demand(g["x_zsw"], g["x_zlin"], g["x_eta"], g["x_phi"], x[IX] - r[R_X],
                    vx - r[R_VX], r[R_AX]) + mdl["kx"] * abs(vx) * vx
        ay = demand(g["y_zsw"], g["y_zlin"], g["y_eta"], g["y_phi"], x[IY] - r[R_Y],
                    vy - r[R_VY], r[R_AY]) + mdl["ky"] * abs(vy) * vy
        ux, uy = virtual_from_accel(mdl["m"], ax, ay, u1)
        phi_d, theta_d = tilt_from_virtual(ux, uy, psi, max_tilt)
    else:
        phi_d = clamp(r[R_ROLL], -max_tilt, max_tilt)
        theta_d = clamp(r[R_PITCH], -max_tilt, max_tilt)

    v = demand(g["roll_zsw"], g["roll_zlin"], g["roll_eta"], g["roll_phi"], phi - phi_d,
               phid - r[R_ROLL_RATE], r[R_ROLL_ACC])
    u2 = roll_from_demand(mdl, v, phid, thetad, psid, wbar)
    v = demand(g["pitch_zsw"], g["pitch_zlin"], g["pitch_eta"], g["pitch_phi"],
               theta - theta_d, thetad - r[R_PITCH_RATE], r[R_PITCH_ACC])
    u3 = pitch_from_demand(mdl, v, phid, thetad, psid, wbar)
    v = demand(g["yaw_zsw"], g["yaw_zlin"], g["yaw_eta"], g["yaw_phi"],
               wrap_pi(psi - r[R_YAW]), psid - r[R_YAW_RATE], r[R_YAW_ACC])
    u4 = yaw_from_demand(mdl, v, phid, thetad, psid)
    return u1, u2, u3, u4, phi_d, theta_d
