"""State estimators: sensor samples in, the thesis state X (eq. 2.53) out.

Two estimators share the :class:`Estimator` interface:

- :class:`TruthEstimator` passes on the true state that the "perfect sensing" sensor model
  puts in ``frame.truth`` (the thesis's controllers are fed the true state);
- :class:`ComplementaryEstimator`, fixed-gain complementary filters on the IMU, barometer,
  magnetometer and GPS samples, cheap enough for a 400 Hz loop in pure Python (a few µs a
  tick: scalar ``math`` only).

Frames (SPEC §2): earth NWU, body FLU, thesis Euler angles (φ, ϑ, ψ) with
C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4) mapping body to earth; positive ϑ is nose down. At rest an
accelerometer reads f = Cᵀ·(0, 0, g) = g·(−sin ϑ, sin φ cos ϑ, cos φ cos ϑ), hence the
gravity-direction angles φ_a = atan2(f_y, f_z), ϑ_a = atan2(−f_x, √(f_y² + f_z²)).

This module imports nothing outside ``flightcore``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from mavquad.flightcore.types import SensorFrame, StateEstimate

_TWO_PI = 2.0 * math.pi
_EPS_S = 1e-6


def _wrap(a: float) -> float:
    """Wrap an angle to (−π, π] (for angles already within a turn or two of it)."""
    while a > math.pi:
        a -= _TWO_PI
    while a <= -math.pi:
        a += _TWO_PI
    return a


def _aligning(active: bool, err: float, threshold: float) -> bool:
    """Hysteresis of the align gains: on above ``threshold``, off below half of it."""
    return err > (0.5 * threshold if active else threshold)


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

    __slots__ = (
        "gains", "gravity_mss", "mag_declination_rad", "_inv_gate_g",
        "_phi", "_th", "_psi", "_bgx", "_bgy", "_bgz",
        "_p", "_q", "_r", "_phid", "_thd", "_psid", "_cphi", "_cth",
        "_z", "_vz", "_baz", "_x", "_y", "_vx", "_vy", "_axe", "_aye", "_aze", "_sx", "_sy",
        "_att_init", "_imu_attn", "_warm", "_t_imu0", "_n_imu", "_t_imu",
        "_mag_init", "_t_mag0", "_n_mag", "_t_mag",
        "_alt_init", "_t_baro0", "_t_baro",
        "_pos_init", "_t_gps0", "_t_gps", "_t_gps_meas", "_gps_aid", "_gcphi", "_gcth",
        "_base", "_rlx", "_rly", "_galign", "_elp", "_malign",
        "_att_ok", "_alt_ok", "_pos_ok", "_check_t", "_hist", "_hi", "_pos_ratio",
        "_vel_ratio", "_hgt_ratio", "_mag_ratio",
    )

    def __init__(
        self,
        gains: EstimatorGains | None = None,
        *,
        gravity_mss: float = 9.81,
        mag_declination_rad: float = 0.0,
    ) -> None:
        self.gains = gains if gains is not None else EstimatorGains()
        if self.gains.history_len < 2:
            raise ValueError("history_len must be >= 2")
        self.gravity_mss = float(gravity_mss)
        self.mag_declination_rad = float(mag_declination_rad)
        gate = self.gains.acc_gate * self.gravity_mss
        self._inv_gate_g = 1.0 / gate if gate > 0.0 else math.inf
        self.reset()

    @property
    def name(self) -> str:
        return "complementary"

    def reset(self) -> None:
        self._phi = self._th = self._psi = 0.0
        self._bgx = self._bgy = self._bgz = 0.0
        self._p = self._q = self._r = 0.0
        self._phid = self._thd = self._psid = 0.0
        self._cphi = self._cth = self._gcphi = self._gcth = 0.0
        self._z = self._vz = self._baz = 0.0
        self._x = self._y = self._vx = self._vy = 0.0
        self._axe = self._aye = self._aze = 0.0
        self._sx = self._sy = 0.0
        self._rlx = self._rly = self._elp = 0.0
        self._galign = self._malign = False
        self._att_init = self._warm = self._mag_init = False
        self._imu_attn = True  # the next IMU sample initialises the attitude
        self._alt_init = self._pos_init = self._gps_aid = False
        self._att_ok = self._alt_ok = self._pos_ok = False
        self._pos_ratio = self._vel_ratio = self._hgt_ratio = self._mag_ratio = 0.0
        self._t_imu0 = self._t_imu = self._t_mag0 = self._t_mag = 0.0
        self._n_imu = self._n_mag = 0
        self._t_baro0 = self._t_baro = self._t_gps0 = self._t_gps = self._t_gps_meas = 0.0
        self._base: tuple[float, float, float, float, float] | None = None
        self._check_t = math.inf
        # (t, x, y, ẋ, ẏ, Sx, Sy) per tick, a ring
        self._hist: list[tuple[float, float, float, float, float, float, float]] = [
            (-math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        ] * self.gains.history_len
        self._hi = 0

    # ------------------------------------------------------------------ inspection
    @property
    def gyro_bias_flu_rads(self) -> tuple[float, float, float]:
        """The learned gyro bias [rad/s]."""
        return (self._bgx, self._bgy, self._bgz)

    @property
    def accel_bias_up_mss(self) -> float:
        """The learned vertical (earth-frame) accelerometer bias [m/s²]."""
        return self._baz

    @property
    def pos_test_ratio(self) -> float:
        """The last fix's horizontal position innovation over ``gps_gate_m`` [-]: above 1
        the fix was rejected (ArduPilot's EKF reports the same ratio as its position
        "variance"; FS_EKF_THRESH is compared with it)."""
        return self._pos_ratio

    @property
    def vel_test_ratio(self) -> float:
        """The last fix's horizontal velocity innovation over ``gps_vel_gate_ms`` [-]
        (reported in EKF_STATUS_REPORT.velocity_variance, as EKF3's √(test ratio))."""
        return self._vel_ratio

    @property
    def hgt_test_ratio(self) -> float:
        """The last baro sample's altitude innovation over ``baro_gate_m`` [-]."""
        return self._hgt_ratio

    @property
    def mag_test_ratio(self) -> float:
        """The last magnetometer sample's heading innovation over ``mag_gate_rad`` [-]."""
        return self._mag_ratio

    @property
    def gps_aided(self) -> bool:
        """True while roll/pitch are referenced to GPS rather than to the accelerometer."""
        return self._gps_aid

    # ------------------------------------------------------------------ the tick
    def update(self, frame: SensorFrame, dt_s: float) -> StateEstimate:
        """Predict by ``dt_s`` with this tick's IMU sample (or the last one), then fuse the
        magnetometer, barometer and GPS samples of ``frame``."""
        t = frame.t_s
        imu = frame.imu
        phi = self._phi
        th = self._th
        if imu is not None:
            if self._imu_attn:  # first sample, or the first after a gap
                self._imu_back(imu.accel_flu_mss, t)
                phi = self._phi
                th = self._th
            gx, gy, gz = imu.gyro_flu_rads
            ax, ay, az = imu.accel_flu_mss
            p = gx - self._bgx
            q = gy - self._bgy
            r = gz - self._bgz
            psi = self._psi
            sph = math.sin(phi)
            cph = math.cos(phi)
            sth = math.sin(th)
            cth = math.cos(th)
            sps = math.sin(psi)
            cps = math.cos(psi)
            if -1e-3 < cth < 1e-3:  # gimbal lock of the Euler kinematics: keep finite
                cth = 1e-3 if cth >= 0.0 else -1e-3
            u = q * sph + r * cph
            phid = p + u * sth / cth
            thd = q * cph - r * sph
            psid = u / cth
            if self._gps_aid:
                c_phi = self._gcphi
                c_th = self._gcth
            else:
                c_phi, c_th = self._level(ax, ay, az, phi, th, sph, cph, t, dt_s)
            # specific force to NWU (rows of C), minus gravity and the vertical bias
            r12 = sph * sth
            r13 = cph * sth
            axe = cps * cth * ax + (cps * r12 - sps * cph) * ay + (cps * r13 + sps * sph) * az
            aye = sps * cth * ax + (sps * r12 + cps * cph) * ay + (sps * r13 - cps * sph) * az
            aze = -sth * ax + cth * sph * ay + cth * cph * az - self.gravity_mss - self._baz
            self._p = p
            self._q = q
            self._r = r
            self._phid = phid
            self._thd = thd
            self._psid = psid
            self._cphi = c_phi
            self._cth = c_th
            self._axe = axe
            self._aye = aye
            self._aze = aze
            self._t_imu = t
        else:
            if self._att_init and t - self._t_imu > self.gains.imu_timeout_s:
                self._imu_lost()
            phid = self._phid
            thd = self._thd
            psid = self._psid
            c_phi = self._cphi
            c_th = self._cth
            axe = self._axe
            aye = self._aye
            aze = self._aze

        # ---- predict
        h = dt_s
        phi += (phid + c_phi) * h
        th += (thd + c_th) * h
        psi = self._psi + psid * h
        if psi > math.pi:
            psi -= _TWO_PI
        elif psi <= -math.pi:
            psi += _TWO_PI
        if phi > math.pi:
            phi -= _TWO_PI
        elif phi <= -math.pi:
            phi += _TWO_PI
        self._phi = phi
        self._th = th
        self._psi = psi
        hh = 0.5 * h * h
        vz = self._vz
        self._z += vz * h + aze * hh
        self._vz = vz + aze * h
        vx = self._vx
        vy = self._vy
        self._x += vx * h + axe * hh
        self._y += vy * h + aye * hh
        self._vx = vx + axe * h
        self._vy = vy + aye * h
        self._sx += axe * h
        self._sy += aye * h

        # ---- fuse the slower sensors
        if frame.mag is not None:
            self._fuse_mag(frame.mag.field_flu_gauss, t)
        if frame.baro is not None:
            self._fuse_baro(frame.baro.alt_m, t)
        if frame.gps is not None:
            gps = frame.gps
            self._fuse_gps(gps.t_s, gps.pos_nwu_m, gps.vel_nwu_ms, t)
        if t >= self._check_t:
            self._check_health(t)

        # ---- history for the GPS latency
        i = self._hi
        self._hist[i] = (t, self._x, self._y, self._vx, self._vy, self._sx, self._sy)
        i += 1
        self._hi = 0 if i == len(self._hist) else i

        return StateEstimate(
            t,
            (self._x, self._y, self._z),
            (self._vx, self._vy, self._vz),
            (self._phi, self._th, self._psi),
            (phid, thd, psid),
            (self._p, self._q, self._r),
            (axe, aye, aze),
            self._att_ok,
            self._alt_ok,
            self._pos_ok,
        )

    # ------------------------------------------------------------------ attitude
    def _init_attitude(self, accel: tuple[float, float, float], t: float) -> None:
        ax, ay, az = accel
        self._phi = math.atan2(ay, az)
        self._th = math.atan2(-ax, math.sqrt(ay * ay + az * az))
        self._att_init = True
        self._warm = True
        self._t_imu0 = t
        self._n_imu = 0
        self._check_t = min(self._check_t, t + self.gains.attitude_settle_s)

    def _level(
        self, ax: float, ay: float, az: float, phi: float, th: float, sph: float, cph: float,
        t: float, dt_s: float,
    ) -> tuple[float, float]:
        """Accelerometer levelling: the roll and pitch correction rates [rad/s]; also
        learns the gyro bias from them."""
        gains = self.gains
        warm = self._warm
        if warm:
            # during the settle time the tilt is the running mean of the accelerometer's,
            # and the gyro bias is not learned (the corrections are not small yet)
            self._n_imu += 1
            if t - self._t_imu0 >= gains.attitude_settle_s or dt_s <= 0.0:
                warm = self._warm = False
        ayz = math.sqrt(ay * ay + az * az)
        w = 1.0 - abs(math.sqrt(ax * ax + ayz * ayz) - self.gravity_mss) * self._inv_gate_g
        if w <= 0.0:
            return 0.0, 0.0
        e_phi = _wrap(math.atan2(ay, az) - phi)
        e_th = math.atan2(-ax, ayz) - th
        k = gains.acc_tilt_gain * w
        if warm:
            k = max(k, 1.0 / (self._n_imu * dt_s))
            return k * e_phi, k * e_th
        # gyro bias: integral of the correction in body axes (φ̇ → p; ϑ̇ → q cφ, −r sφ)
        kb = gains.gyro_bias_gain * w * dt_s
        self._bgx -= kb * e_phi
        kb *= e_th
        self._bgy -= kb * cph
        self._bgz += kb * sph
        return k * e_phi, k * e_th

    def _bias_step(self, dbx: float, dby: float, dbz: float) -> None:
        """Subtract (dbx, dby, dbz) from the gyro bias and clamp it."""
        lim = self.gains.gyro_bias_max_rads
        self._bgx = min(lim, max(-lim, self._bgx - dbx))
        self._bgy = min(lim, max(-lim, self._bgy - dby))
        self._bgz = min(lim, max(-lim, self._bgz - dbz))

    def _imu_back(self, accel: tuple[float, float, float], t: float) -> None:
        self._imu_attn = False
        if not self._att_init:
            self._init_attitude(accel, t)
        elif t - self._t_imu0 >= self.gains.attitude_settle_s:
            self._att_ok = True  # after a gap: carry on from the predicted attitude
            self._check_t = min(self._check_t, t + self.gains.imu_timeout_s)

    def _imu_lost(self) -> None:
        self._att_ok = False
        self._imu_attn = True
        self._p = self._q = self._r = 0.0
        self._phid = self._thd = self._psid = 0.0
        self._cphi = self._cth = 0.0
        self._axe = self._aye = 0.0
        self._aze = -self._baz

    def _fuse_mag(self, m: tuple[float, float, float], t: float) -> None:
        bx, by, bz = m
        phi, th = self._phi, self._th
        sph, cph = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        mhx = cth * bx + sth * (sph * by + cph * bz)
        mhy = cph * by - sph * bz
        if mhx * mhx + mhy * mhy < 1e-12:
            return  # no horizontal field: no heading
        psi_m = -self.mag_declination_rad - math.atan2(mhy, mhx)
        gains = self.gains
        if not self._mag_init:
            self._mag_init = True
            self._t_mag0 = self._t_mag = t
            self._n_mag = 1
            self._psi = _wrap(psi_m)
            return
        e = _wrap(psi_m - self._psi)
        self._mag_ratio = abs(e) / gains.mag_gate_rad if gains.mag_gate_rad > 0.0 else 0.0
        T = min(t - self._t_mag, 1.0)
        self._t_mag = t
        self._n_mag += 1
        a = min(1.0, T / gains.align_tau_s) if gains.align_tau_s > 0.0 else 1.0
        self._elp += a * (e - self._elp)
        aligning = self._malign = _aligning(
            self._malign, abs(self._elp), gains.align_threshold_rad
        )
        alpha = (gains.mag_align_gain if aligning else gains.mag_yaw_gain) * T
        settling = t - self._t_mag0 < gains.attitude_settle_s
        if settling:
            alpha = max(alpha, 1.0 / self._n_mag)  # running mean while settling
        self._psi = _wrap(self._psi + min(alpha, 1.0) * e)
        if not (aligning or settling or self._warm):
            # gyro bias from the heading correction (ψ̇ → p −sϑ, q sφ cϑ, r cφ cϑ)
            kb = gains.gyro_bias_gain * T * e
            self._bias_step(-kb * sth, kb * sph * cth, kb * cph * cth)

    # ------------------------------------------------------------------ altitude
    def _fuse_baro(self, alt_m: float, t: float) -> None:
        gains = self.gains
        if not self._alt_init:
            self._alt_init = True
            self._z = alt_m
            self._vz = 0.0
            self._t_baro0 = self._t_baro = t
            self._check_t = min(self._check_t, t + gains.altitude_settle_s)
            return
        T = t - self._t_baro
        self._t_baro = t
        e = alt_m - self._z
        self._hgt_ratio = abs(e) / gains.baro_gate_m if gains.baro_gate_m > 0.0 else 0.0
        self._z += min(1.0, gains.baro_alt_gain * T) * e
        self._vz += gains.baro_vel_gain * T * e
        self._baz -= gains.baro_bias_gain * T * e

    # ------------------------------------------------------------------ position
    def _estimate_at(
        self, t_m: float, now: float
    ) -> tuple[float, float, float, float, float, float]:
        """(x, y, ẋ, ẏ, Sx, Sy) as estimated at ``t_m`` (from the history ring)."""
        if t_m >= now - _EPS_S:
            return (self._x, self._y, self._vx, self._vy, self._sx, self._sy)
        hist = self._hist
        n = len(hist)
        j = (self._hi - 1) % n
        best = hist[j]
        for _ in range(n):
            best = hist[j]
            if best[0] <= t_m + _EPS_S:
                break
            j = j - 1 if j > 0 else n - 1
        if best[0] == -math.inf:  # no history yet
            return (self._x, self._y, self._vx, self._vy, self._sx, self._sy)
        d = t_m - best[0]  # 0 when the fix was measured on a tick, as the plant's are
        return (
            best[1] + best[3] * d, best[2] + best[4] * d, best[3], best[4],
            best[5] + self._axe * d, best[6] + self._aye * d,
        )

    def _fuse_gps(
        self,
        t_m: float,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        now: float,
    ) -> None:
        gains = self.gains
        lag = max(0.0, now - t_m)
        xm, ym, vxm, vym, sxm, sym = self._estimate_at(t_m, now)
        if not self._pos_init:
            self._t_gps = now
            self._pos_ratio = 0.0
            self._pos_init = True
            self._t_gps0 = now
            self._t_gps_meas = t_m
            self._base = (t_m, vel[0], vel[1], sxm, sym)
            self._check_t = min(self._check_t, now + gains.position_settle_s)
            self._apply_xy(pos[0] - xm, pos[1] - ym, vel[0] - vxm, vel[1] - vym, t_m, lag)
            return
        T = t_m - self._t_gps_meas
        if T <= 0.0:
            return  # not a new fix (or a frozen receiver): does not keep the position
        nx = pos[0] - xm
        ny = pos[1] - ym
        ratio = math.hypot(nx, ny) / gains.gps_gate_m if gains.gps_gate_m > 0.0 else 0.0
        self._pos_ratio = ratio
        if not ratio <= 1.0:  # a glitch (NaN too): rejected, the position is not kept
            return
        evx = vel[0] - vxm
        evy = vel[1] - vym
        if gains.gps_vel_gate_ms > 0.0:
            self._vel_ratio = math.hypot(evx, evy) / gains.gps_vel_gate_ms
        self._t_gps = now
        self._t_gps_meas = t_m
        T = min(T, 1.0)
        kp = min(1.0, gains.gps_pos_gain * T)
        kv = min(1.0, gains.gps_vel_gain * T)
        kpv = gains.gps_pos_vel_gain * T
        self._apply_xy(
            kp * nx, kp * ny, kv * evx + kpv * nx, kv * evy + kpv * ny, t_m, lag,
        )
        self._gps_tilt(t_m, vel, sxm, sym)

    def _apply_xy(
        self, dx: float, dy: float, dvx: float, dvy: float, t_m: float, lag: float
    ) -> None:
        """Apply corrections valid at ``t_m`` to the current estimate and to the history
        entries newer than ``t_m``."""
        self._x += dx + dvx * lag
        self._y += dy + dvy * lag
        self._vx += dvx
        self._vy += dvy
        hist = self._hist
        n = len(hist)
        j = (self._hi - 1) % n
        for _ in range(n):
            tj, xj, yj, vxj, vyj, sxj, syj = hist[j]
            if tj <= t_m + _EPS_S:
                break
            d = tj - t_m
            hist[j] = (tj, xj + dx + dvx * d, yj + dy + dvy * d, vxj + dvx, vyj + dvy, sxj, syj)
            j = j - 1 if j > 0 else n - 1

    def _gps_tilt(
        self, t_m: float, vel: tuple[float, float, float], sxm: float, sym: float
    ) -> None:
        """GPS aiding of roll/pitch (see the class docstring): sets the held correction
        rates and learns the gyro bias from them."""
        base = self._base
        self._base = (t_m, vel[0], vel[1], sxm, sym)
        gains = self.gains
        if base is None or gains.gps_tilt_gain <= 0.0 or not self._att_init or self._warm:
            return
        T = t_m - base[0]
        if not 0.0 < T <= 1.0:
            return
        g = self.gravity_mss
        # mean acceleration error over the interval → tilt error (earth frame)
        rx = -((vel[1] - base[2]) - (sym - base[4])) / (T * g)
        ry = ((vel[0] - base[1]) - (sxm - base[3])) / (T * g)
        lim = gains.gps_tilt_max_rad
        rx = min(lim, max(-lim, rx))
        ry = min(lim, max(-lim, ry))
        phi, th, psi = self._phi, self._th, self._psi
        cps, sps = math.cos(psi), math.sin(psi)
        cth, sth = math.cos(th), math.sin(th)
        if -1e-3 < cth < 1e-3:
            return
        rhx = cps * rx + sps * ry
        rhy = -sps * rx + cps * ry
        a = min(1.0, T / gains.align_tau_s) if gains.align_tau_s > 0.0 else 1.0
        self._rlx += a * (rx - self._rlx)
        self._rly += a * (ry - self._rly)
        aligning = self._galign = _aligning(
            self._galign, math.hypot(self._rlx, self._rly), gains.align_threshold_rad
        )
        k = gains.gps_align_gain if aligning else gains.gps_tilt_gain
        self._gcphi = k * rhx / cth
        self._gcth = k * rhy
        self._gps_aid = True
        if aligning:
            return
        # the same rotation in body axes, Cᵀ·ρ (ρ_z = 0), drives the gyro bias
        cph, sph = math.cos(phi), math.sin(phi)
        kb = gains.gyro_bias_gain * T
        self._bias_step(
            kb * cth * rhx,
            kb * (sph * sth * rhx + cph * rhy),
            kb * (cph * sth * rhx - sph * rhy),
        )

    def _gps_lost(self) -> None:
        self._pos_ok = False
        self._pos_ratio = self._vel_ratio = 0.0
        self._pos_init = False
        self._gps_aid = False
        self._gcphi = self._gcth = 0.0
        self._rlx = self._rly = 0.0
        self._galign = False
        self._base = None

    # ------------------------------------------------------------------ health
    def _check_health(self, t: float) -> None:
        """Update the *_ok flags; runs only when a deadline (``_check_t``) has passed."""
        gains = self.gains
        deadlines = []
        if self._att_init:
            if t - self._t_imu > gains.imu_timeout_s:
                self._att_ok = False
                self._imu_attn = True
            elif t - self._t_imu0 >= gains.attitude_settle_s - _EPS_S:
                self._att_ok = True
                deadlines.append(self._t_imu + gains.imu_timeout_s)
            else:
                deadlines.append(self._t_imu0 + gains.attitude_settle_s)
        if self._alt_init:
            if t - self._t_baro > gains.baro_timeout_s:
                self._alt_ok = False
                self._alt_init = False
            elif t - self._t_baro0 >= gains.altitude_settle_s - _EPS_S:
                self._alt_ok = True
                deadlines.append(self._t_baro + gains.baro_timeout_s)
            else:
                deadlines.append(self._t_baro0 + gains.altitude_settle_s)
        if self._pos_init:
            if t - self._t_gps > gains.gps_timeout_s:
                self._gps_lost()
            elif t - self._t_gps0 >= gains.position_settle_s - _EPS_S:
                self._pos_ok = True
                deadlines.append(self._t_gps + gains.gps_timeout_s)
            else:
                deadlines.append(self._t_gps0 + gains.position_settle_s)
        self._check_t = min(deadlines) if deadlines else math.inf
