"""State estimators: sensor samples in, the thesis state X (eq. 2.53) out.

Two estimators share the :class:`Estimator` interface:

- :class:`TruthEstimator` passes on the true state that the "perfect sensing" sensor model
  puts in ``frame.truth`` (the thesis's controllers are fed the true state);
- :class:`ComplementaryEstimator`, fixed-gain complementary filters on the IMU, barometer,
  magnetometer and GPS samples. Their arithmetic is ``flightcore/laws/estimation.py``
  (plain functions over arrays, compiled by numba where it is installed, the batch
  kernel's too); the class holds one vehicle's arrays and turns a
  :class:`~mavquad.flightcore.types.SensorFrame` into that module's sample layout.

Frames (SPEC §2): earth NWU, body FLU, thesis Euler angles (φ, ϑ, ψ) with
C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4) mapping body to earth; positive ϑ is nose down. At rest an
accelerometer reads f = Cᵀ·(0, 0, g) = g·(−sin ϑ, sin φ cos ϑ, cos φ cos ϑ), hence the
gravity-direction angles φ_a = atan2(f_y, f_z), ϑ_a = atan2(−f_x, √(f_y² + f_z²)).

This module imports nothing outside ``flightcore``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from mavquad.flightcore.laws import estimation as core
from mavquad.flightcore.laws.records import (
    M_ALT,
    M_AX,
    M_AY,
    M_AZ,
    M_BARO,
    M_BX,
    M_BY,
    M_BZ,
    M_GPS,
    M_GPS_T,
    M_GPS_VX,
    M_GPS_VY,
    M_GPS_VZ,
    M_GPS_X,
    M_GPS_Y,
    M_GPS_Z,
    M_GX,
    M_GY,
    M_GZ,
    M_IMU,
    M_MAG,
    M_T,
    N_M,
)
from mavquad.flightcore.types import SensorFrame, StateEstimate


@runtime_checkable
class Estimator(Protocol):
    """What the flight loop needs of an estimator."""

    @property
    def name(self) -> str:
        """Short identifier ("truth", "complementary")."""
        ...

    def reset(self) -> None:
        """Forget everything (as after power-up)."""
        ...

    def update(self, frame: SensorFrame, dt_s: float) -> StateEstimate:
        """Fuse this tick's samples; ``dt_s`` is the time since the previous tick [s]."""
        ...


# --------------------------------------------------------------------------- truth


class TruthEstimator:
    """Copies the true state of ``frame.truth`` (needs the perfect-sensing sensor model).

    Body rates come from the IMU sample when there is one (noiseless under perfect
    sensing), else from the true Euler rates (ZYX kinematics). The earth-frame
    acceleration is the accelerometer's specific force rotated to NWU with the true
    attitude minus gravity (exact under perfect sensing); without an IMU sample it is the
    finite difference of the true velocity (zero on the first tick).
    """

    __slots__ = ("gravity_mss", "_prev_vel", "_prev_t")

    def __init__(self, gravity_mss: float = 9.81) -> None:
        self.gravity_mss = float(gravity_mss)
        self.reset()

    @property
    def name(self) -> str:
        return "truth"

    def reset(self) -> None:
        self._prev_vel: tuple[float, float, float] | None = None
        self._prev_t = 0.0

    def update(self, frame: SensorFrame, dt_s: float) -> StateEstimate:
        tr = frame.truth
        if tr is None:
            raise ValueError("TruthEstimator needs frame.truth: use the perfect-sensing model")
        phi, th, psi = tr.euler_rad
        cph, sph = math.cos(phi), math.sin(phi)
        cth, sth = math.cos(th), math.sin(th)
        imu = frame.imu
        vel = tr.vel_nwu_ms
        if imu is not None:
            rates = imu.gyro_flu_rads
            fx, fy, fz = imu.accel_flu_mss
            cps, sps = math.cos(psi), math.sin(psi)
            r12 = sph * sth
            r13 = cph * sth
            accel = (
                cps * cth * fx + (cps * r12 - sps * cph) * fy + (cps * r13 + sps * sph) * fz,
                sps * cth * fx + (sps * r12 + cps * cph) * fy + (sps * r13 - cps * sph) * fz,
                -sth * fx + cth * sph * fy + cth * cph * fz - self.gravity_mss,
            )
        else:
            phid, thd, psid = tr.euler_rate_rads
            rates = (
                phid - sth * psid,
                cph * thd + sph * cth * psid,
                -sph * thd + cph * cth * psid,
            )
            prev = self._prev_vel
            h = tr.t_s - self._prev_t
            if prev is None or h <= 0.0:
                accel = (0.0, 0.0, 0.0)
            else:
                accel = ((vel[0] - prev[0]) / h, (vel[1] - prev[1]) / h, (vel[2] - prev[2]) / h)
        self._prev_vel = vel
        self._prev_t = tr.t_s
        return StateEstimate(
            frame.t_s, tr.pos_nwu_m, vel, tr.euler_rad, tr.euler_rate_rads, rates, accel,
            True, True, True,
        )


# --------------------------------------------------------------------------- complementary


def estimate_of(t_s: float, o: Any) -> StateEstimate:
    """The estimate at ``t_s`` [s] from ``laws.estimation``'s output ``o`` (N_O floats in
    its O_* layout, a list): what ``ComplementaryEstimator.update`` returns and the vehicle
    core hands back (``flightcore/coast.py``)."""
    return StateEstimate(
        t_s, (o[0], o[1], o[2]), (o[3], o[4], o[5]), (o[6], o[7], o[8]),
        (o[9], o[10], o[11]), (o[12], o[13], o[14]), (o[15], o[16], o[17]),
        o[18] != 0.0, o[19] != 0.0, o[20] != 0.0,
    )


@dataclass(frozen=True, slots=True)
class EstimatorGains:
    """Tunables of :class:`ComplementaryEstimator` (defaults tuned for the default vehicle
    file's noise figures; the filter structure is in that class's docstring)."""

    acc_tilt_gain: float = 0.5
    """Without GPS aiding: rate at which roll/pitch are pulled toward the accelerometer's
    gravity direction [1/s] (1/gain is the time constant of trusting the accelerometer
    over the gyro)."""
    acc_gate: float = 0.15
    """Without GPS aiding: the accelerometer correction's weight falls linearly from 1 at
    |‖f‖ − g| = 0 to 0 at |‖f‖ − g| = acc_gate·g (f far from g is not gravity) [-]."""
    gps_tilt_gain: float = 0.3
    """With GPS aiding: rate at which roll/pitch are corrected by the tilt error measured
    from GPS velocity changes against the integrated specific force [1/s] (0 = never aid:
    always level on the accelerometer)."""
    gps_align_gain: float = 2.0
    """With GPS aiding: the faster correction rate used while the low-passed tilt error
    is large (above ``align_threshold_rad``, until it falls below half that): a large
    error (an estimator reset in flight, a tilt the accelerometer could not see) goes in
    about a second. The gyro bias is not learned meanwhile [1/s]."""
    gps_tilt_max_rad: float = 0.2
    """Clamp of one GPS interval's tilt-error measurement (guards against GPS glitches) [rad]."""
    mag_yaw_gain: float = 0.5
    """Rate at which yaw is pulled toward the tilt-compensated magnetometer heading [1/s]."""
    mag_align_gain: float = 3.0
    """The faster yaw correction rate used while the low-passed heading error is large
    (as ``gps_align_gain``); the gyro bias is not learned meanwhile [1/s]."""
    align_threshold_rad: float = 0.03
    """Error (tilt from GPS, heading from the magnetometer), low-passed over
    ``align_tau_s``, above which the align gains are used [rad]. With the default sensors
    the low-passed tilt measurement's noise is about 0.01 rad (1σ), the heading's 0.002."""
    align_tau_s: float = 1.0
    """Time constant of the low-pass on the tilt and heading errors [s]."""
    gyro_bias_gain: float = 0.1
    """Integral gain learning the gyro bias from the tilt and heading corrections [1/s²]
    (0 = no bias estimation)."""
    gyro_bias_max_rads: float = 0.05
    """Clamp of the learned gyro bias per axis [rad/s]."""
    baro_alt_gain: float = 3.0
    """Vertical filter, baro altitude error → altitude [1/s]."""
    baro_vel_gain: float = 3.0
    """Vertical filter, baro altitude error → vertical velocity [1/s²]."""
    baro_bias_gain: float = 1.0
    """Vertical filter, baro altitude error → vertical accelerometer bias [1/s³]
    (0 = no bias estimation). The three default baro gains put the filter's error poles
    at s = −1 rad/s (triple): (s + ω)³ = s³ + 3ω·s² + 3ω²·s + ω³."""
    gps_pos_gain: float = 2.0
    """Horizontal filter, GPS position innovation → position [1/s]."""
    gps_pos_vel_gain: float = 0.5
    """Horizontal filter, GPS position innovation → velocity [1/s²]."""
    gps_vel_gain: float = 2.0
    """Horizontal filter, GPS velocity innovation → velocity [1/s]."""
    attitude_settle_s: float = 0.5
    """IMU time before ``attitude_ok``; during it roll/pitch/yaw are running means of the
    accelerometer/magnetometer angles [s]."""
    altitude_settle_s: float = 0.2
    """Baro time before ``altitude_ok`` [s]."""
    position_settle_s: float = 1.0
    """GPS time before ``position_ok`` [s]."""
    imu_timeout_s: float = 0.2
    """No IMU sample for this long: ``attitude_ok`` false, rates and acceleration held
    at zero [s]."""
    baro_timeout_s: float = 1.0
    """No baro sample for this long: ``altitude_ok`` false [s]."""
    gps_timeout_s: float = 1.0
    """No usable GPS fix for this long: ``position_ok`` false, back to accelerometer
    levelling [s]. A fix is usable if it is new (a later measurement time than the last:
    a receiver that froze repeats its last solution, time included) and passes the
    innovation gate; so a GPS that stops, freezes or jumps loses ``position_ok``
    ``gps_timeout_s`` after its last good fix (at most one tick later)."""
    gps_gate_m: float = 5.0
    """Innovation gate: a fix whose horizontal position differs from the prediction by
    more than this is rejected as a glitch [m] (the default GPS's noise is 0.05 m; a
    persistent jump is taken as the new position once the position has been declared
    lost and the filter restarts on the next fix, as an EKF resets to GPS)."""
    gps_vel_gate_ms: float = 1.5
    """Reporting only (the ``vel_test_ratio``): the horizontal GPS velocity innovation
    that counts as a test ratio of 1 [m/s] (ArduPilot EKF3's 5σ gate on its default
    0.3 m/s GPS velocity noise, EK3_VEL_I_GATE / EK3_VELNE_M_NSE)."""
    baro_gate_m: float = 10.0
    """Reporting only (``hgt_test_ratio``): the baro altitude innovation that counts as a
    test ratio of 1 [m] (EKF3's 5σ gate on its default 2 m baro noise)."""
    mag_gate_rad: float = 1.5
    """Reporting only (``mag_test_ratio``): the magnetometer heading innovation that
    counts as a test ratio of 1 [rad] (EKF3's 3σ yaw gate on its default 0.5 rad yaw
    noise, EK3_YAW_I_GATE / EK3_YAW_M_NSE)."""
    history_len: int = 128
    """Ticks of estimate history kept for the GPS latency (128 ticks = 0.32 s at 400 Hz;
    a fix older than that is compared with the oldest entry)."""


class ComplementaryEstimator:
    """Fixed-gain complementary filters for attitude, altitude and horizontal position.

    Attitude: the bias-corrected gyro rates become Euler rates (ZYX kinematics) and are
    integrated::

        φ̇ = p + (q sφ + r cφ) tϑ,   ϑ̇ = q cφ − r sφ,   ψ̇ = (q sφ + r cφ) / cϑ

    Roll and pitch get a correction rate from one of two references:

    - *accelerometer levelling* (no GPS, and the first ``attitude_settle_s``): toward the
      accelerometer's gravity direction (φ_a, ϑ_a of the module docstring) at
      ``acc_tilt_gain``, weighted down when ‖f‖ is far from g. It assumes no sustained
      acceleration: a quadcopter's accelerometer sees only the thrust axis, so in a
      sustained horizontal acceleration this pulls the estimate toward level;
    - *GPS aiding* (once two fixes are in): as ArduPilot's DCM, the earth-frame specific
      force Ĉ·f integrated over a GPS interval, S, is compared with the GPS velocity change
      over the same interval (both at the fix's measurement time: S is kept in the latency
      history). A tilt error ρ (earth frame) adds ρ × (0, 0, g) to Ĉ·f, so the
      interval's mean acceleration error e = (Δv_gps − ΔS)/T gives
      ρ = (−e_y, e_x, 0)/g, applied as a correction rate ``gps_tilt_gain``·ρ until the
      next fix. This holds roll/pitch in maneuvers.

    Yaw is pulled toward the tilt-compensated magnetometer heading at ``mag_yaw_gain``::

        m_h = Ry(ϑ)·Rx(φ)·m_body,   ψ_m = −declination − atan2(m_h,y, m_h,x)

    The gyro bias is the integral of all these corrections (in body axes) times
    ``gyro_bias_gain``. ``euler_rate_rads`` is the Euler rate of the bias-corrected gyro.

    Align phases: while the GPS tilt error or the magnetometer heading error, low-passed
    over ``align_tau_s``, exceeds ``align_threshold_rad`` (until it is back under half of
    it), the faster ``gps_align_gain`` / ``mag_align_gain`` are used and the gyro bias is
    not learned, so a large error is removed in about a second without winding the bias
    integrator up. In steady flight with the default sensors they never engage.
    During the first ``attitude_settle_s`` roll/pitch/yaw are running means of the
    accelerometer/magnetometer angles and the gyro bias is not learned.

    Floor: an accelerometer bias b looks exactly like a tilt of b/g while the vehicle
    hovers (nothing here can tell them apart), and the tilt-compensated heading turns a
    tilt error δ into a heading error of up to δ·|m_D|/|m_H| (2δ for the default field).

    Vertical: z, ż and the vertical accelerometer bias b. The specific force rotated to
    NWU minus g minus b drives z̈ between baro samples; each baro sample corrects
    (z, ż, b) by the altitude error times (``baro_alt_gain``, ``baro_vel_gain``,
    −``baro_bias_gain``)·T, T the baro interval (a third-order complementary filter).

    Horizontal: x, y, ẋ, ẏ driven by the earth-frame acceleration. A GPS fix measured at
    t_m arrives a latency later: the estimate at t_m is looked up in a ring of the last
    ``history_len`` ticks' estimates, the innovations give corrections Δp, Δv valid at
    t_m, which are carried to now (p += Δp + Δv·lag, v += Δv) and into the newer history
    entries, so the next fix compares against corrected values.

    Ticks without an IMU sample predict with the last rates and acceleration.
    ``mag_declination_rad`` (positive east, as WMM gives it) turns magnetic headings
    into true ones; ``gravity_mss`` is the g the accelerometer reads at rest.
    """

    __slots__ = ("gains", "gravity_mss", "mag_declination_rad", "compiled", "_es", "_hist",
                 "_gn", "_m", "_out", "_update", "_tolist")

    def __init__(
        self,
        gains: EstimatorGains | None = None,
        *,
        gravity_mss: float = 9.81,
        mag_declination_rad: float = 0.0,
        compiled: bool | None = None,
    ) -> None:
        self.gains = gains if gains is not None else EstimatorGains()
        if self.gains.history_len < 2:
            raise ValueError("history_len must be >= 2")
        self.gravity_mss = float(gravity_mss)
        self.mag_declination_rad = float(mag_declination_rad)
        gn = core.gains_array(self.gains, self.gravity_mss, self.mag_declination_rad)
        n_hist = self.gains.history_len * core.N_H
        kernels = None
        if compiled is None or compiled:
            from mavquad.flightcore.compiled import kernels_or_none, use_compiled

            if compiled or use_compiled():
                kernels = kernels_or_none()
        self.compiled = kernels is not None
        """The numba compilation of ``laws.estimation.update`` runs (else the plain
        function on Python lists: the same arithmetic, bit for bit)."""
        if kernels is not None:
            import numpy as np

            self._es: Any = np.zeros(core.N_E)
            self._hist: Any = np.zeros(n_hist)
            self._gn: Any = np.array(gn)
            self._m: Any = np.zeros(N_M)
            self._out: Any = np.zeros(core.N_O)
            self._update = kernels.estimator_update
            self._tolist = self._out.tolist
        else:
            self._es = [0.0] * core.N_E
            self._hist = [0.0] * n_hist
            self._gn = gn
            self._m = [0.0] * N_M
            self._out = [0.0] * core.N_O
            self._update = core.update
            self._tolist = self._out.copy
        self.reset()

    @property
    def name(self) -> str:
        return "complementary"

    def reset(self) -> None:
        core.reset(self._es, self._hist)

    # ------------------------------------------------------------------ inspection
    @property
    def gyro_bias_flu_rads(self) -> tuple[float, float, float]:
        """The learned gyro bias [rad/s]."""
        es = self._es
        return (float(es[core.E_BGX]), float(es[core.E_BGY]), float(es[core.E_BGZ]))

    @property
    def accel_bias_up_mss(self) -> float:
        """The learned vertical (earth-frame) accelerometer bias [m/s²]."""
        return float(self._es[core.E_BAZ])

    @property
    def pos_test_ratio(self) -> float:
        """The last fix's horizontal position innovation over ``gps_gate_m`` [-]: above 1
        the fix was rejected (ArduPilot's EKF reports the same ratio as its position
        "variance"; FS_EKF_THRESH is compared with it)."""
        return float(self._es[core.E_POS_RATIO])

    @property
    def vel_test_ratio(self) -> float:
        """The last fix's horizontal velocity innovation over ``gps_vel_gate_ms`` [-]
        (reported in EKF_STATUS_REPORT.velocity_variance, as EKF3's √(test ratio))."""
        return float(self._es[core.E_VEL_RATIO])

    @property
    def hgt_test_ratio(self) -> float:
        """The last baro sample's altitude innovation over ``baro_gate_m`` [-]."""
        return float(self._es[core.E_HGT_RATIO])

    @property
    def mag_test_ratio(self) -> float:
        """The last magnetometer sample's heading innovation over ``mag_gate_rad`` [-]."""
        return float(self._es[core.E_MAG_RATIO])

    @property
    def gps_aided(self) -> bool:
        """True while roll/pitch are referenced to GPS rather than to the accelerometer."""
        return bool(self._es[core.E_GPS_AID])

    # ------------------------------------------------------------------ the tick
    def update(self, frame: SensorFrame, dt_s: float) -> StateEstimate:
        """Predict by ``dt_s`` with this tick's IMU sample (or the last one), then fuse the
        magnetometer, barometer and GPS samples of ``frame`` (``laws.estimation.update``)."""
        m = self._m
        m[M_T] = frame.t_s
        imu = frame.imu
        if imu is not None:
            m[M_IMU] = 1.0
            m[M_GX], m[M_GY], m[M_GZ] = imu.gyro_flu_rads
            m[M_AX], m[M_AY], m[M_AZ] = imu.accel_flu_mss
        else:
            m[M_IMU] = 0.0
        mag = frame.mag
        if mag is not None:
            m[M_MAG] = 1.0
            m[M_BX], m[M_BY], m[M_BZ] = mag.field_flu_gauss
        else:
            m[M_MAG] = 0.0
        baro = frame.baro
        if baro is not None:
            m[M_BARO] = 1.0
            m[M_ALT] = baro.alt_m
        else:
            m[M_BARO] = 0.0
        gps = frame.gps
        if gps is not None:
            m[M_GPS] = 1.0
            m[M_GPS_T] = gps.t_s
            m[M_GPS_X], m[M_GPS_Y], m[M_GPS_Z] = gps.pos_nwu_m
            m[M_GPS_VX], m[M_GPS_VY], m[M_GPS_VZ] = gps.vel_nwu_ms
        else:
            m[M_GPS] = 0.0
        self._update(self._es, self._hist, self._gn, m, dt_s, self._out)
        return estimate_of(frame.t_s, self._tolist())
