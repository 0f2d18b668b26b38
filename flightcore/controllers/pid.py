"""PID control (thesis ch. 3, eq. 3.2–3.5, Table 3.2).

Each loop is U = κp·ξ + κi·∫ξ + κd·ξ̇ with ξ = desired − actual (eq. 3.2–3.5). What a real
loop needs and the thesis leaves out (SPEC §4), as implemented here:

- the derivative acts on the error rate built from the measured rate and the reference
  rate (ξ̇ = ẋd − ẋ), never on a differentiated noisy angle: no derivative kick;
- integrators are clamped to ±IMAX and frozen while the mixer saturates (anti-windup);
- U1 carries the hover feed-forward m·g/(cosφ·cosϑ) and the z PID adds to it (eq. 3.5
  alone would need its integrator to build up the whole weight);
- x, y (not in the thesis) use a PID on position giving an acceleration demand
  a = κp·ξ + κi·∫ξ + κd·ξ̇ + ẍd, turned into ux, uy (ẍ = ux·U1/m) and then φd, ϑd.
"""

from __future__ import annotations

from typing import ClassVar

from flightcore.controllers.base import (
    Controller,
    ControllerInputs,
    clamp,
    hover_thrust,
    register,
    tilt_from_virtual,
    virtual_from_accel,
    wrap_pi,
)
from flightcore.params import ParamDef
from flightcore.types import ControlEffort, Reference, StateEstimate, XyMode, ZMode

_LOOPS = ("RLL", "PIT", "YAW", "Z", "XY")

# tuned: pole placement on each linearised loop with the 20 ms rotor lag: the closed-loop
# polynomial τs⁴ + s³ + b·κd·s² + b·κp·s + b·κi (b = l/Ixx, 1/Izz or 1/m) set equal to
# τ(s + r)(s + p)(s² + 2ζωs + ω²), r the lag's pole: roll/pitch ω = 12 rad/s, ζ = 0.9;
# yaw ω = 4, ζ = 1; z ω = 1.4, ζ = 1 (yaw and z as fast as the rotor limits allow for the
# 1 rad and 10 m steps: < 0.35 s of saturation). The integrator poles p = 0.05, 0.0125,
# 0.02 rad/s are slow on purpose: the error zero an integrator brings leaves a tail under
# the 2 % band, and little windup in the long steps (they are trims). x/y (not in the
# thesis): PD ω ≈ 1.6 rad/s, ζ ≈ 0.8 over the closed attitude loop, a small trim integrator.
# Linearised-loop margins (lag and a one-sample delay; tests/test_tuning.py): roll/pitch
# PM 51°, GM 27 dB up / 48 dB down, crossover 15 rad/s; yaw PM 66°, GM 34 dB; z PM 72°,
# GM 43 dB; x/y PM 42°, GM 12 dB.
_TUNED = {
    "PID_RLL_P": 2.69, "PID_RLL_I": 0.13, "PID_RLL_D": 0.49,
    "PID_PIT_P": 2.69, "PID_PIT_I": 0.13, "PID_PIT_D": 0.49,
    "PID_YAW_P": 0.176, "PID_YAW_I": 0.0022, "PID_YAW_D": 0.092,
    "PID_Z_P": 1.24, "PID_Z_I": 0.024, "PID_Z_D": 1.76,
    "PID_XY_P": 2.5, "PID_XY_I": 0.1, "PID_XY_D": 2.6,
}
# thesis: Table 3.2 verbatim; x/y are not in the thesis and keep the tuned values
_THESIS = {
    "PID_RLL_P": 52.0, "PID_RLL_I": 9.0, "PID_RLL_D": 3.0,
    "PID_PIT_P": 148.0, "PID_PIT_I": 22.0, "PID_PIT_D": 3.0,
    "PID_YAW_P": 152.0, "PID_YAW_I": 17.0, "PID_YAW_D": 1.0,
    "PID_Z_P": 102.0, "PID_Z_I": 21.0, "PID_Z_D": 2.0,
    "PID_XY_P": 2.5, "PID_XY_I": 0.1, "PID_XY_D": 2.6,
}
# units of (P, I, D): P multiplies the error ξ, I its integral ∫ξ dt, D its rate ξ̇; U1, U2,
# U3 are forces [N] (U2 = b·(Ω4² − Ω2²), the arm l is in b1 = l/Ixx), U4 a torque [N m],
# the x/y output an acceleration [m/s^2]
_UNITS = {
    "RLL": ("N/rad", "N/(rad s)", "N s/rad"),
    "PIT": ("N/rad", "N/(rad s)", "N s/rad"),
    "YAW": ("N m/rad", "N m/(rad s)", "N m s/rad"),
    "Z": ("N/m", "N/(m s)", "N s/m"),
    "XY": ("1/s^2", "1/s^3", "1/s"),
}
_WHAT = {"RLL": "roll→U2", "PIT": "pitch→U3", "YAW": "yaw→U4", "Z": "z→U1", "XY": "x,y→accel"}


@register
class PidController(Controller):
    name = "pid"
    number = 0
    title = "PID"
    PRESETS: ClassVar[dict[str, dict[str, float]]] = {"tuned": _TUNED, "thesis": _THESIS}

    @classmethod
    def param_defs(cls) -> list[ParamDef]:
        defs = []
        for loop in _LOOPS:
            for j, (term, hi, word) in enumerate((("P", 1000.0, "proportional"),
                                                  ("I", 500.0, "integral"),
                                                  ("D", 200.0, "derivative"))):
                n = f"PID_{loop}_{term}"
                text = f"PID {_WHAT[loop]} {word} gain κ{term.lower()} (eq. 3.2-3.5)"
                defs.append(ParamDef(n, _TUNED[n], 0.0, hi, _UNITS[loop][j], text))
        defs += [
            ParamDef("PID_ATT_IMAX", 0.3, 0.0, 10.0, "rad s",
                     "PID attitude integrator limit (anti-windup)"),
            ParamDef("PID_Z_IMAX", 2.0, 0.0, 20.0, "m s", "PID z integrator limit"),
            ParamDef("PID_XY_IMAX", 2.0, 0.0, 20.0, "m s", "PID x/y integrator limit"),
        ]
        return defs

    def configure(self) -> None:
        p = self.params
        self.k = {n: p[n] for n in _TUNED}
        # the gains as attributes: the update below runs every tick
        (self.rp, self.ri, self.rd, self.pp, self.pi, self.pd, self.yp, self.yi, self.yd,
         self.zp, self.zi, self.zd, self.xp, self.xi, self.xd) = (self.k[n] for n in _TUNED)
        self.imax_att = p["PID_ATT_IMAX"]
        self.imax_z = p["PID_Z_IMAX"]
        self.imax_xy = p["PID_XY_IMAX"]

    def reset(self) -> None:
        self.i_roll = self.i_pitch = self.i_yaw = self.i_z = self.i_x = self.i_y = 0.0

    def update(self, est: StateEstimate, ref: Reference, inp: ControllerInputs) -> ControlEffort:
        dt = inp.dt_s
        hold = inp.limited
        phi, theta, psi = est.euler_rad
        phid, thetad, psid = est.euler_rate_rads
        m = self.model

        # z → U1 (eq. 3.5 + hover feed-forward)
        if ref.z_mode == ZMode.POSITION:
            ez = ref.pos_nwu_m[2] - est.pos_nwu_m[2]
            ezd = ref.vel_nwu_ms[2] - est.vel_nwu_ms[2]
            if not hold:
                self.i_z = clamp(self.i_z + ez * dt, -self.imax_z, self.imax_z)
            u1 = hover_thrust(m, phi, theta) + (
                self.zp * ez + self.zi * self.i_z + self.zd * ezd + m.m * ref.acc_nwu_mss[2]
            )
        else:
            u1 = ref.thrust_n
        u1 = clamp(u1, 0.0, m.max_thrust_n)

        # x, y → ux, uy → φd, ϑd
        if ref.xy_mode == XyMode.POSITION:
            ex = ref.pos_nwu_m[0] - est.pos_nwu_m[0]
            ey = ref.pos_nwu_m[1] - est.pos_nwu_m[1]
            if not hold:
                lim = self.imax_xy
                self.i_x = clamp(self.i_x + ex * dt, -lim, lim)
                self.i_y = clamp(self.i_y + ey * dt, -lim, lim)
            kp, ki, kd = self.xp, self.xi, self.xd
            ax = kp * ex + ki * self.i_x + kd * (ref.vel_nwu_ms[0] - est.vel_nwu_ms[0]) \
                + ref.acc_nwu_mss[0]
            ay = kp * ey + ki * self.i_y + kd * (ref.vel_nwu_ms[1] - est.vel_nwu_ms[1]) \
                + ref.acc_nwu_mss[1]
            ux, uy = virtual_from_accel(m.m, ax, ay, u1)
            phi_d, theta_d = tilt_from_virtual(ux, uy, psi, inp.max_tilt_rad)
        else:
            phi_d = clamp(ref.roll_rad, -inp.max_tilt_rad, inp.max_tilt_rad)
            theta_d = clamp(ref.pitch_rad, -inp.max_tilt_rad, inp.max_tilt_rad)

        # attitude (eq. 3.2-3.4)
        e_r = phi_d - phi
        e_p = theta_d - theta
        e_y = wrap_pi(ref.yaw_rad - psi)
        if not hold:
            lim = self.imax_att
            self.i_roll = clamp(self.i_roll + e_r * dt, -lim, lim)
            self.i_pitch = clamp(self.i_pitch + e_p * dt, -lim, lim)
            self.i_yaw = clamp(self.i_yaw + e_y * dt, -lim, lim)
        # (rate and acceleration feed-forward: 0 unless a shaped setpoint sets them; the
        # acceleration through the nominal inertia, U = φ̈d/b1)
        u2 = self.rp * e_r + self.ri * self.i_roll + self.rd * (ref.roll_rate_rads - phid) \
            + ref.roll_acc_rads2 / m.b1
        u3 = self.pp * e_p + self.pi * self.i_pitch + self.pd * (ref.pitch_rate_rads - thetad) \
            + ref.pitch_acc_rads2 / m.b2
        u4 = self.yp * e_y + self.yi * self.i_yaw + self.yd * (ref.yaw_rate_rads - psid) \
            + ref.yaw_acc_rads2 / m.b3
        return ControlEffort(u1, u2, u3, u4, phi_d, theta_d, ref.yaw_rad)
