"""Sensor models: IMU (gyro + accelerometer), barometer, magnetometer and GPS (SPEC §3).

The flight controller never reads the plant; it gets a
:class:`~mavquad.flightcore.types.SensorFrame` per flight-loop tick from one of the two sensor
models here, chosen where the parts are wired together:

- :class:`SensorSuite`: each sensor at its own rate, with white noise, biases, bias random
  walk and GPS latency, all drawn from one seed (same seed and same ticks ⇒ bit-identical
  samples);
- :class:`PerfectSensing`: noiseless samples of every sensor on every tick plus the true
  state (``frame.truth``), for reproducing the thesis's runs, which feed the controllers the
  true state.

Frames and units follow ``mavquad.flightcore.types``: body FLU, earth NWU, SI units, gauss for the
magnetic field. The noise figures come from the vehicle file's ``[sensors]`` table
(:class:`~mavquad.sim_plant.vehicle.SensorSpec`):

- gyro: ``ω_meas = ω_true + b_g + n``; ``b_g(0) ~ N(0, gyro_bias_rads²)`` per axis, then a
  random walk ``b_g(t+T) = b_g(t) + gyro_bias_walk_rads·√T·N(0, 1)`` per sample interval T;
  ``n ~ N(0, gyro_noise_rads²)`` per sample. The accelerometer likewise with ``accel_*``.
- barometer: ``alt_m = z + b + n`` with ``b ~ N(0, baro_bias_m²)`` drawn once (a constant
  offset) and ``n ~ N(0, baro_noise_m²)``; ``pressure_pa`` and ``temperature_c`` are the ISA
  (ICAO standard atmosphere, troposphere) values at ``home_alt_amsl_m + alt_m``, so pressure
  and altitude agree.
- magnetometer: the earth field, given NED in the vehicle file, is turned into NWU
  (x, −y, −z), rotated into body FLU with the true attitude (``earth_to_body``) and gets
  white noise ``N(0, mag_noise_gauss²)`` per axis.
- GPS: position (relative to home) and velocity NWU with white noise (``gps_noise_m``
  horizontal, ``gps_noise_vert_m`` vertical, ``gps_vel_noise_ms`` per axis), 3D fix, a fixed
  satellite count; a fix measured at time t is delivered ``gps_latency_s`` later, stamped
  with its measurement time t.
- battery (power module, :class:`BatterySensor`): the pack's terminal voltage and current
  (``mavquad.sim_plant.battery``) at the vehicle file's ``[battery] sensor_rate_hz`` with white
  noise;
  :class:`PerfectSensing` gives the exact values on every tick.

Scheduling: each sensor samples on the first tick at or after its due time; due times are
``t0 + k/rate`` (t0 = the plant time of the first ``sample`` call, k = 0, 1, 2 …), so rates
hold exactly over long runs whatever the loop rate. If the loop is slower than a sensor,
the sensor gives one sample per tick (the newest) and its bias walk still advances with
time.

Performance: ``sample`` runs every 400 Hz tick. It is scalar Python; the IMU's error
(bias + white noise) is generated with numpy in blocks of ``_BLOCK`` samples at a time
(a cumulative sum for the random walk) and read from Python lists, the other sensors read
pre-drawn standard normals from lists; nothing grows with the number of ticks.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from mavquad.flightcore.types import (
    BaroSample,
    BatterySample,
    GpsSample,
    ImuSample,
    MagSample,
    SensorFrame,
    TruthSample,
    Vec3,
)
from mavquad.sim_plant.plant import Plant, earth_to_body
from mavquad.sim_plant.vehicle import BatterySpec, SensorSpec

_BLOCK = 4096
"""Samples of noise generated per numpy call (per sensor)."""

_EPS_S = 1e-6
"""Tolerance on due times [s]: the plant clock is a sum of steps and drifts by ~1e-12 s."""

# ICAO standard atmosphere, troposphere (valid to 11 km)
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_KPM = 0.0065
ISA_EXPONENT = 5.255877
"""g·M / (R·L) of the ISA troposphere."""


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """ISA static pressure at geopotential altitude ``alt_amsl_m`` above mean sea level [Pa]."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_KPM * alt_amsl_m / ISA_T0_K) ** ISA_EXPONENT


def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature at ``alt_amsl_m`` [°C]."""
    return ISA_T0_K - ISA_LAPSE_KPM * alt_amsl_m - 273.15


def isa_altitude_m(pressure_pa: float) -> float:
    """Inverse of :func:`isa_pressure_pa`: pressure altitude AMSL [m]."""
    return ISA_T0_K / ISA_LAPSE_KPM * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


def mag_field_nwu_gauss(field_ned_gauss: tuple[float, float, float]) -> Vec3:
    """The earth magnetic field in NWU from its NED components [gauss]."""
    n, e, d = field_ned_gauss
    return (float(n), -float(e), -float(d))


def mag_declination_rad(field_ned_gauss: tuple[float, float, float]) -> float:
    """Magnetic declination [rad], positive east (the WMM convention): the angle from true
    north to the field's horizontal part, atan2(E, N)."""
    n, e, _ = field_ned_gauss
    return math.atan2(e, n)


class _Normals:
    """Standard normals from one numpy generator, pre-drawn ``_BLOCK`` at a time."""

    __slots__ = ("_rng", "_buf", "_i")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def take(self, n: int) -> list[float]:
        """The next ``n`` standard normals of the stream."""
        i = self._i
        j = i + n
        if j > len(self._buf):
            self._buf = self._buf[i:] + self._rng.standard_normal(max(_BLOCK, n)).tolist()
            i, j = 0, n
        self._i = j
        return self._buf[i:j]


class _Schedule:
    """Due times ``t0 + k·period`` of one sensor (see the module docstring)."""

    __slots__ = ("period_s", "t0_s", "k", "next_s")

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"sensor rate must be > 0 Hz, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.t0_s = 0.0
        self.k = 0
        self.next_s = math.inf

    def start(self, t_s: float) -> None:
        self.t0_s = t_s
        self.k = 0
        self.next_s = t_s

    def advance(self, t_s: float) -> int:
        """Called on a tick at which the sensor is due: move to the next due time; returns
        how many sample intervals have passed since the previous sample (1 normally)."""
        k_old = self.k
        k = k_old + 1
        nxt = self.t0_s + k * self.period_s
        if nxt <= t_s + _EPS_S:  # the loop is slower than the sensor: skip to now
            k = int((t_s + _EPS_S - self.t0_s) / self.period_s) + 1
            nxt = self.t0_s + k * self.period_s
        self.k = k
        self.next_s = nxt
        return k - k_old


class SensorSuite:
    """IMU, barometer, magnetometer and GPS with noise, bias, drift and latency.

    ``spec`` holds the noise figures and rates (vehicle file ``[sensors]``), ``seed`` makes
    every sample reproducible, ``home_alt_amsl_m`` is the home point's altitude above mean
    sea level [m] (sets the barometer's absolute pressure). Call :meth:`sample` once per
    flight-loop tick, after the plant step.
    """

    __slots__ = (
        "spec", "seed", "home_alt_amsl_m", "_started",
        "_imu_s", "_baro_s", "_mag_s", "_gps_s",
        "_imu_rng", "_imu_cols", "_imu_bias", "_imu_i", "_imu_bias_last",
        "_imu_white_sigma", "_imu_walk_sigma",
        "_baro_n", "_baro_bias_m", "_mag_n", "_mag_nwu", "_gps_n", "_gps_queue",
        "_gps_latency_s", "_gps_eph_m", "_gps_epv_m", "faults", "_battery",
    )

    def __init__(self, spec: SensorSpec, seed: int, home_alt_amsl_m: float = 0.0) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        self._imu_s = _Schedule(spec.imu_rate_hz)
        self._baro_s = _Schedule(spec.baro_rate_hz)
        self._mag_s = _Schedule(spec.mag_rate_hz)
        self._gps_s = _Schedule(spec.gps_rate_hz)
        if spec.gps_latency_s < 0.0:
            raise ValueError("gps_latency_s must be >= 0")
        self._gps_latency_s = float(spec.gps_latency_s)
        # a fix waits at most latency; one more slot for the fix measured on the same tick
        qlen = int(math.ceil(self._gps_latency_s * spec.gps_rate_hz + 1e-9)) + 2
        self._gps_queue: deque[tuple[float, GpsSample]] = deque(maxlen=qlen)
        self._gps_eph_m = max(float(spec.gps_noise_m), 0.01)
        self._gps_epv_m = max(float(spec.gps_noise_vert_m), 0.01)
        self._mag_nwu = mag_field_nwu_gauss(spec.mag_field_ned_gauss)
        self.faults: Any = None
        """A :class:`mavquad.sim_plant.faults.SimFaults` (or None): while its ``active`` is true,
        every tick's samples pass through its ``apply`` (sensor faults, GPS disable and
        glitch, baro drift); otherwise this costs one test per tick."""
        self._imu_white_sigma = np.array(
            [spec.gyro_noise_rads] * 3 + [spec.accel_noise_mss] * 3, dtype=float
        )
        self._imu_walk_sigma = np.array(
            [spec.gyro_bias_walk_rads] * 3 + [spec.accel_bias_walk_mss] * 3, dtype=float
        ) * math.sqrt(self._imu_s.period_s)
        self._battery: BatterySensor | None = None
        self.reset()

    # ------------------------------------------------------------------ set-up
    def reset(self) -> None:
        """Back to the state just after construction (same seed ⇒ same samples again)."""
        spec = self.spec
        ss = np.random.SeedSequence(self.seed)
        bias_ss, imu_ss, baro_ss, mag_ss, gps_ss = ss.spawn(5)
        bias_rng = np.random.default_rng(bias_ss)
        b0 = bias_rng.standard_normal(7)
        self._imu_bias_last = np.concatenate(
            (b0[0:3] * spec.gyro_bias_rads, b0[3:6] * spec.accel_bias_mss)
        )
        self._baro_bias_m = float(b0[6]) * spec.baro_bias_m
        self._imu_rng = np.random.default_rng(imu_ss)
        self._imu_bias = np.zeros((0, 6))
        self._imu_i = 0
        self._refill_imu()
        self._baro_n = _Normals(np.random.default_rng(baro_ss))
        self._mag_n = _Normals(np.random.default_rng(mag_ss))
        self._gps_n = _Normals(np.random.default_rng(gps_ss))
        self._gps_queue.clear()
        self._started = False
        for s in (self._imu_s, self._baro_s, self._mag_s, self._gps_s):
            s.next_s = math.inf
        self._battery = None

    def _refill_imu(self) -> None:
        """The next ``_BLOCK`` IMU errors (bias + white noise), gyro xyz then accel xyz."""
        rng = self._imu_rng
        walk = rng.standard_normal((_BLOCK, 6)) * self._imu_walk_sigma
        white = rng.standard_normal((_BLOCK, 6)) * self._imu_white_sigma
        bias = self._imu_bias_last + np.cumsum(walk, axis=0)
        self._imu_bias_last = bias[-1].copy()
        self._imu_bias = bias
        err = (bias + white).T
        c = err.tolist()
        self._imu_cols = (c[0], c[1], c[2], c[3], c[4], c[5])
        self._imu_i = 0

    # ------------------------------------------------------------------ inspection
    @property
    def gps_queue_len(self) -> int:
        """Fixes measured but not yet delivered (bounded by the latency)."""
        return len(self._gps_queue)

    @property
    def gps_queue_maxlen(self) -> int:
        return self._gps_queue.maxlen or 0

    @property
    def mag_declination_rad(self) -> float:
        """Declination of the simulated earth field [rad], positive east; what an estimator
        needs to turn a magnetic heading into a true one."""
        return mag_declination_rad(self.spec.mag_field_ned_gauss)

    @property
    def gyro_bias_flu_rads(self) -> Vec3:
        """The gyro's current true bias [rad/s] (for tests and diagnostics)."""
        b = self._imu_bias[max(self._imu_i - 1, 0)]
        return (float(b[0]), float(b[1]), float(b[2]))

    @property
    def accel_bias_flu_mss(self) -> Vec3:
        """The accelerometer's current true bias [m/s²] (for tests and diagnostics)."""
        b = self._imu_bias[max(self._imu_i - 1, 0)]
        return (float(b[3]), float(b[4]), float(b[5]))

    @property
    def baro_bias_m(self) -> float:
        return self._baro_bias_m

    # ------------------------------------------------------------------ sampling
    def sample(self, plant: Plant) -> SensorFrame:
        """The samples due at ``plant.t_s`` (call once per tick, after the plant step)."""
        t = plant.t_s
        if not self._started:
            self._started = True
            for s in (self._imu_s, self._baro_s, self._mag_s, self._gps_s):
                s.start(t)
            self._battery = BatterySensor(plant.battery.spec, self.seed, t)
        te = t + _EPS_S
        imu = baro = mag = gps = None

        imu_s = self._imu_s
        if te >= imu_s.next_s:
            # inline of _Schedule.advance for the common case (one interval passed)
            k = imu_s.k + 1
            nxt = imu_s.t0_s + k * imu_s.period_s
            if nxt > te:
                imu_s.k = k
                imu_s.next_s = nxt
                i = self._imu_i
            else:
                i = self._imu_i + imu_s.advance(t) - 1
            if i >= _BLOCK:
                while i >= _BLOCK:
                    self._refill_imu()
                    i -= _BLOCK
            self._imu_i = i + 1
            c0, c1, c2, c3, c4, c5 = self._imu_cols
            p, q, r = plant.body_rate_flu_rads()
            fx, fy, fz = plant.specific_force_flu_mss()
            imu = ImuSample(
                t, (p + c0[i], q + c1[i], r + c2[i]), (fx + c3[i], fy + c4[i], fz + c5[i])
            )

        truth: TruthSample | None = None
        if te >= self._baro_s.next_s:
            self._baro_s.advance(t)
            truth = plant.truth()
            alt = truth.pos_nwu_m[2] + self._baro_bias_m
            alt += self.spec.baro_noise_m * self._baro_n.take(1)[0]
            amsl = self.home_alt_amsl_m + alt
            baro = BaroSample(t, isa_pressure_pa(amsl), isa_temperature_c(amsl), alt)

        if te >= self._mag_s.next_s:
            self._mag_s.advance(t)
            if truth is None:
                truth = plant.truth()
            phi, th, psi = truth.euler_rad
            bx, by, bz = earth_to_body(phi, th, psi, self._mag_nwu)
            nx, ny, nz = self._mag_n.take(3)
            sig = self.spec.mag_noise_gauss
            mag = MagSample(t, (bx + sig * nx, by + sig * ny, bz + sig * nz))

        queue = self._gps_queue
        if te >= self._gps_s.next_s:
            self._gps_s.advance(t)
            if truth is None:
                truth = plant.truth()
            spec = self.spec
            n = self._gps_n.take(6)
            x, y, z = truth.pos_nwu_m
            vx, vy, vz = truth.vel_nwu_ms
            sh = spec.gps_noise_m
            sv = spec.gps_vel_noise_ms
            fix = GpsSample(
                t,
                (x + sh * n[0], y + sh * n[1], z + spec.gps_noise_vert_m * n[2]),
                (vx + sv * n[3], vy + sv * n[4], vz + sv * n[5]),
                3,
                spec.gps_num_sats,
                self._gps_eph_m,
                self._gps_epv_m,
            )
            queue.append((t + self._gps_latency_s, fix))
        if queue and queue[0][0] <= te:
            gps = queue.popleft()[1]
            while queue and queue[0][0] <= te:  # loop slower than the GPS: newest wins
                gps = queue.popleft()[1]
        batt_s = self._battery
        batt = batt_s.sample(plant, te) if te >= batt_s.next_s else None  # type: ignore[union-attr]
        faults = self.faults
        if faults is not None and faults.active:
            imu, baro, mag, gps = faults.apply(t, imu, baro, mag, gps)
            batt = faults.battery(t, batt)
        return SensorFrame(t, imu, baro, mag, gps, None, batt)


class BatterySensor:
    """The power module: pack voltage and current at ``spec.sensor_rate_hz`` with white noise
    (``voltage_noise_v``, ``current_noise_a``, 1 σ), from its own random stream (seeded from
    the suite's seed, apart from the other sensors' streams, so adding it changed none of
    theirs). Built by :class:`SensorSuite` on its first sample, from the plant's pack."""

    __slots__ = ("spec", "_sched", "_n", "next_s")

    def __init__(self, spec: BatterySpec, seed: int, t0_s: float) -> None:
        self.spec = spec
        self._sched = _Schedule(spec.sensor_rate_hz)
        self._sched.start(t0_s)
        self.next_s = t0_s
        """Due time of the next reading [s]."""
        ss = np.random.SeedSequence(int(seed), spawn_key=(0xBA77,))
        self._n = _Normals(np.random.default_rng(ss))

    def sample(self, plant: Plant, te: float) -> BatterySample:
        """A reading now (the caller checked that one is due)."""
        self._sched.advance(plant.t_s)
        self.next_s = self._sched.next_s
        nv, ni = self._n.take(2)
        b = plant.battery
        spec = self.spec
        return BatterySample(plant.t_s, b.voltage_v + spec.voltage_noise_v * nv,
                             b.current_a + spec.current_noise_a * ni)


class PerfectSensing:
    """Noiseless samples of every sensor on every tick, plus the true state.

    The thesis's controllers are fed the true state; this model gives it to the flight
    controller as ``frame.truth`` (for a truth estimator) and still fills the IMU, baro,
    magnetometer and GPS fields (noise-free, GPS without latency) so telemetry has sensor
    values. ``seed`` is accepted (and ignored) so either model can be built with the same
    arguments.
    """

    __slots__ = ("spec", "home_alt_amsl_m", "_mag_nwu", "_num_sats")

    def __init__(self, spec: SensorSpec, seed: int = 0, home_alt_amsl_m: float = 0.0) -> None:
        del seed
        self.spec = spec
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        self._mag_nwu = mag_field_nwu_gauss(spec.mag_field_ned_gauss)
        self._num_sats = spec.gps_num_sats

    def reset(self) -> None:
        """Nothing to reset (stateless); here for symmetry with :class:`SensorSuite`."""

    @property
    def mag_declination_rad(self) -> float:
        return mag_declination_rad(self.spec.mag_field_ned_gauss)

    def sample(self, plant: Plant) -> SensorFrame:
        """True state and noiseless samples at ``plant.t_s``."""
        t = plant.t_s
        truth = plant.truth()
        phi, th, psi = truth.euler_rad
        alt = truth.pos_nwu_m[2]
        amsl = self.home_alt_amsl_m + alt
        return SensorFrame(
            t,
            ImuSample(t, plant.body_rate_flu_rads(), plant.specific_force_flu_mss()),
            BaroSample(t, isa_pressure_pa(amsl), isa_temperature_c(amsl), alt),
            MagSample(t, earth_to_body(phi, th, psi, self._mag_nwu)),
            GpsSample(t, truth.pos_nwu_m, truth.vel_nwu_ms, 3, self._num_sats, 0.01, 0.01),
            truth,
            BatterySample(t, plant.battery.voltage_v, plant.battery.current_a),
        )
