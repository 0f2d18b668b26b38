"""PID control law (thesis ch. 3, eq. 3.2–3.5; ``flightcore/controllers/pid.py`` explains
the design): a plain function, its integrators in ``s`` (``records.PID_STATE``), its gains
in ``g`` (``records.PID_GAINS``)."""

from __future__ import annotations

from typing import Any

from mavquad.flightcore.laws.common import (
    clamp,
    hover_thrust,
    jitable,
    tilt_from_virtual,
    virtual_from_accel,
    wrap_pi,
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
def reset(s: Any) -> None:
    """Zero the integrators."""
    s["i_roll"] = 0.0
    s["i_pitch"] = 0.0
    s["i_yaw"] = 0.0
    s["i_z"] = 0.0
    s["i_x"] = 0.0
    s["i_y"] = 0.0


@jitable
def update(g: Any, s: Any, mdl: Any, x: Any, r: Any, dt: float, wbar: float,
           max_tilt: float, hold: bool) -> tuple[float, float, float, float, float, float]:
    """One PID step: (U1 [N], U2 [N], U3 [N], U4 [N m], φd [rad], ϑd [rad]).

    ``dt`` [s]; ``wbar`` Ω̄ [rad/s] (unused by PID); ``max_tilt`` [rad]; ``hold``: the
    mixer saturated last tick, the integrators hold (anti-windup)."""
    phi = x[IPHI]
    theta = x[ITH]
    psi = x[IPSI]
    phid = x[IPHID]
    thetad = x[ITHD]
    psid = x[IPSID]

    # z → U1 (eq. 3.5 + hover feed-forward)
    if r[R_ZPOS] > 0.5:
        ez = r[R_Z] - x[IZ]
        ezd = r[R_VZ] - x[IZD]
        if not hold:
            s["i_z"] = clamp(s["i_z"] + ez * dt, -g["imax_z"], g["imax_z"])
        u1 = hover_thrust(mdl, phi, theta) + (
            g["zp"] * ez + g["zi"] * s["i_z"] + g["zd"] * ezd + mdl["m"] * r[R_AZ]
        )
    else:
        u1 = r[R_THRUST]
    u1 = clamp(u1, 0.0, mdl["max_thrust_n"])

    # x, y → ux, uy → φd, ϑd
    if r[R_XYPOS] > 0.5:
        ex = r[R_X] - x[IX]
        ey = r[R_Y] - x[IY]
        if not hold:
            lim = g["imax_xy"]
            s["i_x"] = clamp(s["i_x"] + ex * dt, -lim, lim)
            s["i_y"] = clamp(s["i_y"] + ey * dt, -lim, lim)
        kp = g["xp"]
        ki = g["xi"]
        kd = g["xd"]
        ax = kp * ex + ki * s["i_x"] + kd * (r[R_VX] - x[IXD]) + r[R_AX]
        ay = kp * ey + ki * s["i_y"] + kd * (r[R_VY] - x[IYD]) + r[R_AY]
        ux, uy = virtual_from_accel(mdl["m"], ax, ay, u1)
        phi_d, theta_d = tilt_from_virtual(ux, uy, psi, max_tilt)
    else:
        phi_d = clamp(r[R_ROLL], -max_tilt, max_tilt)
        theta_d = clamp(r[R_PITCH], -max_tilt, max_tilt)

    # attitude (eq. 3.2-3.4)
    e_r = phi_d - phi
    e_p = theta_d - theta
    e_y = wrap_pi(r[R_YAW] - psi)
    if not hold:
        lim = g["imax_att"]
        s["i_roll"] = clamp(s["i_roll"] + e_r * dt, -lim, lim)
        s["i_pitch"] = clamp(s["i_pitch"] + e_p * dt, -lim, lim)
        s["i_yaw"] = clamp(s["i_yaw"] + e_y * dt, -lim, lim)
    # (rate and acceleration feed-forward: 0 unless a shaped setpoint sets them; the
    # acceleration through the nominal inertia, U = φ̈d/b1)
    u2 = g["rp"] * e_r + g["ri"] * s["i_roll"] + g["rd"] * (r[R_ROLL_RATE] - phid) \
        + r[R_ROLL_ACC] / mdl["b1"]
    u3 = g["pp"] * e_p + g["pi"] * s["i_pitch"] + g["pd"] * (r[R_PITCH_RATE] - thetad) \
        + r[R_PITCH_ACC] / mdl["b2"]
    u4 = g["yp"] * e_y + g["yi"] * s["i_yaw"] + g["yd"] * (r[R_YAW_RATE] - psid) \
        + r[R_YAW_ACC] / mdl["b3"]
    return u1, u2, u3, u4, phi_d, theta_d
