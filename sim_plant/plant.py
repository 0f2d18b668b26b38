"""The simulated quadcopter: rigid body + rotors + ground, stepped at its own fixed rate.

The flight controller never sees this object; the sensor models read it, and the
wiring in ``mavquad.simulation`` hands the sensors' samples to the flight controller.

The equations are ``mavquad.sim_plant.dynamics``'s, one source: by default their numba compilation
(``mavquad.sim_plant.fast_dynamics``) runs on the plant's numpy arrays; with ``compiled=False`` the
very same plain-Python functions run on Python lists (the reference, bit-identical).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from mavquad.flightcore.laws.common import wrap_pi  # (the sensor core wraps with it too)
from mavquad.flightcore.types import TruthSample, Vec3, Vec4
from mavquad.sim_plant.battery import Battery
from mavquad.sim_plant.dynamics import (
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
    N_OUTPUTS,
    N_STATES,
    ModelCoefficients,
    body_rates,
    earth_to_body,
    pack_coefficients,
    rk4_step_arrays,
)
from mavquad.sim_plant.environment import NO_DISTURBANCE, Disturbance, Environment
from mavquad.sim_plant.fast_dynamics import HAVE_NUMBA, rk4_step_fast, warm_up
from mavquad.sim_plant.vehicle import Vehicle


@dataclass(slots=True)
class GroundEvent:
    t_s: float
    kind: str
    """"takeoff", "touchdown" or "crash"."""
    speed_ms: float
    tilt_rad: float


BATTERY_STEP_S = 0.02 - 1e-9
"""The pack is drained at 50 Hz (with the rotor speeds at that tick), not at the loop
rate: a pack changes slowly, its sensor reads at 10 Hz, and stepping it every 400 Hz tick
cost 3 µs, a tenth of the whole tick (measured)."""

MAX_GROUND_EVENTS = 256
"""Ground events kept (the oldest go first)."""


class Plant:
    """12-state thesis rigid body with rotor lag, limits, ground contact, disturbances."""

    def __init__(
        self,
        vehicle: Vehicle,
        environment: Environment | None = None,
        substeps: int = 1,
        compiled: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.coeffs = ModelCoefficients.from_airframe(vehicle.airframe)
        self._packed = pack_coefficients(self.coeffs)
        self._packed_list = self._packed.tolist()
        self.compiled = compiled and HAVE_NUMBA
        """Run the numba compilation of ``dynamics.rk4_step_arrays`` (fast_dynamics) rather
        than the plain function itself (the same arithmetic, bit for bit, ~13× slower)."""
        if self.compiled:
            warm_up()
        self.environment = environment or Environment()
        self.substeps = int(substeps)
        m = vehicle.motors
        self.tau_s = m.time_constant_s if m.model == "lag" else 0.0
        self.omega_min = m.omega_min_rads
        self.omega_max = m.omega_max_rads
        self.t_s = 0.0
        self._n_steps = 0
        self.state = np.zeros(N_STATES)
        self.omega_rads = np.zeros(4)
        self._cmd = np.zeros(4)
        self._eff = np.ones(4)
        self._ext = np.zeros(6)
        self._acc = np.zeros(N_OUTPUTS)
        """Kernel output: accel NWU, body rates FLU, specific force FLU (see
        ``dynamics.rk4_step_arrays``)."""
        self._acc_list = [0.0] * N_OUTPUTS
        self._rates: Vec3 = (0.0, 0.0, 0.0)
        self._sf: Vec3 = (0.0, 0.0, 0.0)
        self._truth: TruthSample | None = None
        self._impact: Vec3 = (0.0, 0.0, 0.0)
        self.omega_cmd_rads: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self.on_ground = True
        self.crashed = False
        self.events: deque[GroundEvent] = deque(maxlen=MAX_GROUND_EVENTS)
        """The latest take-offs, touchdowns and crashes (bounded: a hopping vehicle
        logs one each time)."""
        self._last_disturbance: Disturbance = NO_DISTURBANCE
        self._accel_nwu: Vec3 = (0.0, 0.0, 0.0)
        self.battery = Battery(vehicle.battery, vehicle.airframe.drag_coeff_d)
        self._battery_dt_s = 0.0
        """The flight battery, drained by the rotors once per :meth:`step` (a reset moves
        the vehicle, not the pack's charge)."""

    # ------------------------------------------------------------------ set-up
    def reset(
        self,
        pos_nwu_m: Vec3 = (0.0, 0.0, 0.0),
        vel_nwu_ms: Vec3 = (0.0, 0.0, 0.0),
        euler_rad: Vec3 = (0.0, 0.0, 0.0),
        euler_rate_rads: Vec3 = (0.0, 0.0, 0.0),
        omega_rads: Vec4 | None = None,
    ) -> None:
        """Place the vehicle (airborne if z > 0), rotors at ``omega_rads`` (default: hover
        speed when airborne, stopped on the ground)."""
        x, y, z = pos_nwu_m
        self.state = np.array([
            x, vel_nwu_ms[0], y, vel_nwu_ms[1], z, vel_nwu_ms[2],
            euler_rad[0], euler_rate_rads[0], euler_rad[1], euler_rate_rads[1],
            euler_rad[2], euler_rate_rads[2],
        ], dtype=np.float64)
        self.on_ground = z <= 0.0
        if omega_rads is None:
            w = 0.0 if self.on_ground else self.vehicle.airframe.hover_omega_rads
            omega_rads = (w, w, w, w)
        self.omega_rads = np.array(omega_rads, dtype=np.float64)
        self.set_motor_commands(omega_rads)
        self.crashed = False
        self.events.clear()
        self._truth = None
        self._accel_nwu = (0.0, 0.0, 0.0)
        self._rates = self._python_body_rates()
        self._sf = self._python_specific_force()

    # ------------------------------------------------------------------ stepping
    def set_motor_commands(self, omega_cmd_rads: Vec4) -> None:
        """Rotor speed commands M1..M4 [rad/s], clamped to the motors' limits; a
        non-finite command stops that motor (as an ESC does on a bad signal)."""
        lo, hi = self.omega_min, self.omega_max
        w1, w2, w3, w4 = omega_cmd_rads
        if not math.isfinite(w1 + w2 + w3 + w4):
            w1, w2, w3, w4 = (w if math.isfinite(w) else 0.0 for w in omega_cmd_rads)
        cmds = (
            lo if w1 < lo else hi if w1 > hi else w1,
            lo if w2 < lo else hi if w2 > hi else w2,
            lo if w3 < lo else hi if w3 > hi else w3,
            lo if w4 < lo else hi if w4 > hi else w4,
        )
        self.omega_cmd_rads = cmds
        c = self._cmd
        c[0], c[1], c[2], c[3] = cmds  # (item by item: a third of a slice's cost, measured)

    def step(self, dt_s: float) -> None:
        """Advance the plant by ``dt_s`` in ``substeps`` RK4 steps."""
        h = dt_s / self.substeps
        s = self.state
        for _ in range(self.substeps):
            dist = self.environment.at(self.t_s)
            last = self._last_disturbance
            if dist is not last:
                # (a windy world gives a new Disturbance every step; its efficiencies are
                # usually the same tuple object as before: copied only when they change)
                if dist.motor_eff is not last.motor_eff:
                    eff = self._eff
                    eff[0], eff[1], eff[2], eff[3] = dist.motor_eff
                self._last_disturbance = dist
                ext = self._ext
                ext[0], ext[1], ext[2] = dist.force_nwu_n
                ext[3], ext[4], ext[5] = dist.torque_n
            if self.crashed:
                # a crashed vehicle lies where it fell; rotors spin down
                self.set_motor_commands((0.0, 0.0, 0.0, 0.0))
            if self.compiled:
                rk4_step_fast(self._packed, s, self.omega_rads, self._cmd, self.tau_s, h,
                              self._eff, self._ext, self._acc)
            else:
                # the same function, uncompiled, on Python floats
                s_l, w_l, acc = s.tolist(), self.omega_rads.tolist(), self._acc_list
                d = self._last_disturbance
                rk4_step_arrays(self._packed_list, s_l, w_l, self.omega_cmd_rads, self.tau_s, h,
                                d.motor_eff, (*d.force_nwu_n, *d.torque_n), acc)
                s[:] = s_l
                self.omega_rads[:] = w_l
                self._acc[:] = acc
            if self.on_ground:
                self._ground_step()
            elif s[IZ] < 0.0:
                self._touch_down(h)
            self._n_steps += 1
            # time from a step count, not a running sum: no drift over long flights
            self.t_s = self._n_steps * h
        self._battery_dt_s += dt_s
        if self._battery_dt_s >= BATTERY_STEP_S:
            self.battery.step(self._battery_dt_s, self.omega_rads.tolist())
            self._battery_dt_s = 0.0
        self._truth = None
        if self.on_ground:
            # the ground moved the state after the kernel's outputs: recompute them
            self._acc[:3] = self._impact
            self._impact = (0.0, 0.0, 0.0)
            ax, ay, az = self._acc[:3].tolist()
            self._accel_nwu = (ax, ay, az)
            self._rates = self._python_body_rates()
            self._sf = self._python_specific_force()
        else:
            ax, ay, az, p, q, r, fx, fy, fz = self._acc.tolist()
            self._accel_nwu = (ax, ay, az)
            self._rates = (p, q, r)
            self._sf = (fx, fy, fz)

    def _ground_step(self) -> None:
        """Resting on the ground: the ground holds the vehicle up (no sinking, no
        bouncing); it lifts off when the thrust's vertical part exceeds the weight."""
        s = self.state
        if s[IZ] > 0.0 and not self.crashed:
            self.on_ground = False
            self.events.append(GroundEvent(self.t_s, "takeoff", float(s[IZD]), 0.0))
            return
        s[IXD] = s[IYD] = s[IZD] = 0.0
        s[IZ] = 0.0
        s[IPHI] = s[ITH] = 0.0
        s[IPHID] = s[ITHD] = s[IPSID] = 0.0

    def _touch_down(self, h: float) -> None:
        s = self.state
        speed = -s[IZD]
        # the ground stops the vehicle within this step: an accelerometer feels that
        impact = (-s[IXD] / h, -s[IYD] / h, speed / h)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(s[IPHI]) * math.cos(s[ITH]))))
        g = self.vehicle.ground
        kind = "crash" if (speed > g.crash_speed_ms or tilt > g.crash_tilt_rad) else "touchdown"
        if kind == "crash":
            self.crashed = True
        self.events.append(GroundEvent(self.t_s, kind, float(speed), float(tilt)))
        self.on_ground = True
        self._impact = impact
        s[IZ] = 0.0
        s[IXD] = s[IYD] = s[IZD] = 0.0
        s[IPHI] = s[ITH] = 0.0
        s[IPHID] = s[ITHD] = s[IPSID] = 0.0

    # ------------------------------------------------------------------ outputs
    @property
    def accel_nwu_mss(self) -> Vec3:
        """Kinematic acceleration of the body in the earth frame at the end of the last
        step [m/s²] (zero while resting)."""
        return self._accel_nwu

    def truth(self) -> TruthSample:
        """The true state at the end of the last step (built once per step)."""
        if self._truth is None:
            self._truth = self._build_truth()
        return self._truth

    def _build_truth(self) -> TruthSample:
        s = self.state.tolist()
        return TruthSample(
            t_s=self.t_s,
            pos_nwu_m=(s[IX], s[IY], s[IZ]),
            vel_nwu_ms=(s[IXD], s[IYD], s[IZD]),
            euler_rad=(s[IPHI], s[ITH], wrap_pi(s[IPSI])),
            euler_rate_rads=(s[IPHID], s[ITHD], s[IPSID]),
        )

    def body_rate_flu_rads(self) -> Vec3:
        """Body angular rate (p, q, r) at the end of the last step [rad/s]."""
        return self._rates

    def specific_force_flu_mss(self) -> Vec3:
        """What an ideal accelerometer reads: Cᵀ·(a − g_vec), body FLU [m/s²]."""
        return self._sf

    def _python_body_rates(self) -> Vec3:
        """Body angular rate (p, q, r) from the Euler rates (ZYX kinematics)."""
        s = self.state.tolist()
        phi, th = s[IPHI], s[ITH]
        return body_rates(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                          s[IPHID], s[ITHD], s[IPSID])

    def _python_specific_force(self) -> Vec3:
        ax, ay, az = self._accel_nwu
        az += self.coeffs.g
        s = self.state
        return earth_to_body(float(s[IPHI]), float(s[ITH]), float(s[IPSI]), (ax, ay, az))

