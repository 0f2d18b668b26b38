"""Sensor models: IMU (gyro + accelerometer), barometer, magnetometer and GPS (SPEC §3).

The flight controller never reads the plant; it gets a
:class:`~mavquad.flightcore.types.SensorFrame` per flight-loop tick from one of the two sensor
models here, chosen where the parts are wired together:

- :class:`SensorSuite`: each sensor at its own rate, with white noise, biases, bias random
  walk and GPS latency, all drawn from one seed (same seed and same ticks ⇒ bit-identical
  samples); the models themselves are ``mavquad.sim_plant.sensor_core``'s plain functions
  over arrays, which a compiled batch kernel can call per vehicle too;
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

Random numbers: L'Ecuyer's MRG32k3a with Marsaglia's polar method for the normals
(``mavquad.sim_plant.noise_rng``, the generator the feedback noise uses), one stream per
sensor, each seeded from the suite's seed through numpy's SeedSequence with its own key: the
initial biases, the IMU (bias walk and white noise), the barometer, the magnetometer and the
GPS (``sensor_core.STREAM_KEYS``). So a sensor's noise depends on the seed and on that
sensor alone: another rate for one sensor leaves the others' samples as they were. A seeded
noisy flight's numbers changed once when the suite moved from numpy's PCG64
(``np.random.default_rng``, blocks of normals) to this generator: the same distributions
(the complementary estimator's worst hover errors over 100-150 seeds: the same mean and
spread within their sampling error), other values for a given seed. The battery sensor
(:class:`BatterySensor`) still draws from numpy, from its own stream.

Performance: ``sample`` runs every 400 Hz tick. By default (``compiled=None``: where
numba is installed, unless ``MAVQUAD_COMPILED=0``) it calls ``sensor_core.sample``
compiled by numba on numpy arrays and builds the sample objects from its output, about
2.2 µs a tick (1.8 µs for the numpy-generator version before it; measured on the 2-core
machine, hovering); the plain function on Python lists (the reference, the same bits)
costs about 14 µs, mostly the twelve IMU normals' integer arithmetic in CPython. Nothing
grows with the number of ticks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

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
    M_GPS_EPH,
    M_GPS_EPV,
    M_GPS_FIX,
    M_GPS_SATS,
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
    M_PRESS,
    M_TEMP,
    N_M,
)
from mavquad.flightcore.types import (
    BaroSample,
    BatterySample,
    GpsSample,
    ImuSample,
    MagSample,
    SensorFrame,
    Vec3,
)
from mavquad.sim_plant import sensor_core as core
from mavquad.sim_plant.plant import Plant, earth_to_body
from mavquad.sim_plant.sensor_core import (  # noqa: F401 - the ISA model, re-exported
    ISA_EXPONENT,
    ISA_LAPSE_KPM,
    ISA_P0_PA,
    ISA_T0_K,
    isa_pressure_pa,
    isa_temperature_c,
)
from mavquad.sim_plant.vehicle import BatterySpec, SensorSpec

_BLOCK = 4096
"""Samples of noise generated per numpy call (the battery sensor's stream)."""

_EPS_S = core.EPS_S
"""Tolerance on due times [s]: the plant clock is a sum of steps and drifts by ~1e-12 s."""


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


def samples_of(o: Any, t_imu: float | None, t_baro: float | None, t_mag: float | None,
               gps: bool) -> tuple[ImuSample | None, BaroSample | None, MagSample | None,
                                   GpsSample | None]:
    """The sample objects of the sensor core's output ``o`` (the ``records.M_*`` layout,
    a list): the IMU, barometer and magnetometer samples taken at the times given [s]
    (None: none), the GPS fix where ``gps`` (at its own measurement time). What
    :meth:`SensorSuite.sample` hands on each tick, and the vehicle core the latest of
    each after its ticks (``mavquad.vehicle_core``)."""
    imu = baro = mag = fix = None
    if t_imu is not None:
        imu = ImuSample(t_imu, (o[M_GX], o[M_GY], o[M_GZ]), (o[M_AX], o[M_AY], o[M_AZ]))
    if t_baro is not None:
        baro = BaroSample(t_baro, o[M_PRESS], o[M_TEMP], o[M_ALT])
    if t_mag is not None:
        mag = MagSample(t_mag, (o[M_BX], o[M_BY], o[M_BZ]))
    if gps:
        fix = GpsSample(o[M_GPS_T], (o[M_GPS_X], o[M_GPS_Y], o[M_GPS_Z]),
                        (o[M_GPS_VX], o[M_GPS_VY], o[M_GPS_VZ]), int(o[M_GPS_FIX]),
                        int(o[M_GPS_SATS]), o[M_GPS_EPH], o[M_GPS_EPV])
    return imu, baro, mag, fix


class SensorSuite:
    """IMU, barometer, magnetometer and GPS with noise, bias, drift and latency.

    ``spec`` holds the noise figures and rates (vehicle file ``[sensors]``), ``seed`` makes
    every sample reproducible, ``home_alt_amsl_m`` is the home point's altitude above mean
    sea level [m] (sets the barometer's absolute pressure). Call :meth:`sample` once per
    flight-loop tick, after the plant step.

    The samples come from ``sensor_core.sample``: compiled by numba (``compiled=True``) or
    the plain function on Python lists (``compiled=False``, the reference; the same
    numbers bit for bit). ``compiled=None`` (the default) follows
    ``mavquad.flightcore.compiled.use_compiled()`` and falls back to the plain function,
    with a warning, if the compiled one cannot be built.
    """

    __slots__ = (
        "spec", "seed", "home_alt_amsl_m", "compiled", "_started", "_fn",
        "_sp", "_st", "_rng", "_q", "_out", "faults", "_battery", "_battery_taken_s",
    )

    def __init__(self, spec: SensorSpec, seed: int, home_alt_amsl_m: float = 0.0,
                 compiled: bool | None = None) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        sp = core.params(spec, self.home_alt_amsl_m)
        fn = None
        if compiled is None:
            from mavquad.flightcore.compiled import use_compiled

            fn = core.compiled_sample_or_none() if use_compiled() else None
        elif compiled:
            fn = core.compiled_sample()
        self._fn = fn
        self.compiled = fn is not None
        """Samples come from the numba compilation of ``sensor_core.sample``."""
        st, rng, q = core.new_state(sp, self.seed)
        if self.compiled:
            self._sp, self._st, self._rng, self._q = sp, st, rng, q
            self._out: Any = np.zeros(N_M)
        else:
            self._sp, self._st, self._rng, self._q = (
                sp.tolist(), st.tolist(), rng.tolist(), q.tolist())
            self._out = [0.0] * N_M
        self.faults: Any = None
        """A :class:`mavquad.sim_plant.faults.SimFaults` (or None): while its ``active`` is true,
        every tick's samples pass through its ``apply`` (sensor faults, GPS disable and
        glitch, baro drift); otherwise this costs one test per tick."""
        self._battery: BatterySensor | None = None
        self.reset()

    # ------------------------------------------------------------------ set-up
    def reset(self) -> None:
        """Back to the state just after construction (same seed ⇒ same samples again)."""
        core.reset(self._sp, self._st, self._rng, self._q, self.seed)
        self._started = False
        self._battery = None
        self._battery_taken_s = -1.0

    # ------------------------------------------------------------------ inspection
    @property
    def gps_queue_len(self) -> int:
        """Fixes measured but not yet delivered (bounded by the latency)."""
        return int(self._st[core.S_Q_N])

    @property
    def gps_queue_maxlen(self) -> int:
        return core.queue_len(self._sp)

    @property
    def mag_declination_rad(self) -> float:
        """Declination of the simulated earth field [rad], positive east; what an estimator
        needs to turn a magnetic heading into a true one."""
        return mag_declination_rad(self.spec.mag_field_ned_gauss)

    @property
    def gyro_bias_flu_rads(self) -> Vec3:
        """The gyro's current true bias [rad/s] (for tests and diagnostics)."""
        st = self._st
        return (float(st[core.S_GBX]), float(st[core.S_GBY]), float(st[core.S_GBZ]))

    @property
    def accel_bias_flu_mss(self) -> Vec3:
        """The accelerometer's current true bias [m/s²] (for tests and diagnostics)."""
        st = self._st
        return (float(st[core.S_ABX]), float(st[core.S_ABY]), float(st[core.S_ABZ]))

    @property
    def baro_bias_m(self) -> float:
        return float(self._st[core.S_BARO_BIAS])

    # ------------------------------------------------------------------ sampling
    def sample(self, plant: Plant) -> SensorFrame:
        """The samples due at ``plant.t_s`` (call once per tick, after the plant step)."""
        t = plant.t_s
        if not self._started:
            self._started = True
            self._battery = BatterySensor(plant.battery.spec, self.seed, t)
        fn = self._fn
        if fn is not None:
            out = self._out
            fn(self._sp, self._st, self._rng, self._q, t, plant.state,
               plant.body_rate_flu_rads(), plant.specific_force_flu_mss(), out)
            o = out.tolist()
        else:
            o = self._out
            core.sample(self._sp, self._st, self._rng, self._q, t, plant.state.tolist(),
                        plant.body_rate_flu_rads(), plant.specific_force_flu_mss(), o)
        imu, baro, mag, gps = samples_of(o, t if o[M_IMU] else None,
                                         t if o[M_BARO] else None,
                                         t if o[M_MAG] else None, o[M_GPS] != 0.0)
        batt_s = self._battery
        te = t + _EPS_S
        batt = batt_s.sample(plant, te) if te >= batt_s.next_s else None  # type: ignore[union-attr]
        if self._battery_taken_s == t:  # (this tick's reading went ahead: take_battery)
            batt = None
        faults = self.faults
        if faults is not None and faults.active:
            imu, baro, mag, gps = faults.apply(t, imu, baro, mag, gps)
            batt = faults.battery(t, batt)
        return SensorFrame(t, imu, baro, mag, gps, None, batt)

    def battery_due(self, plant: Plant) -> bool:
        """The power module reads at ``plant.t_s`` (the tick :meth:`sample` is called next)."""
        b = self._battery
        return b is not None and plant.t_s + _EPS_S >= b.next_s

    def take_battery(self, plant: Plant) -> BatterySample:
        """This tick's power-module reading, ahead of :meth:`sample` (which then gives none
        for it): the vehicle core hands it to the battery monitor and flies the tick
        itself (``mavquad.vehicle_core``). Call only where :meth:`battery_due`."""
        t = plant.t_s
        self._battery_taken_s = t
        return self._battery.sample(plant, t + _EPS_S)  # type: ignore[union-attr]


class BatterySensor:
    """The power module: pack voltage and current at ``spec.sensor_rate_hz`` with white noise
    (``voltage_noise_v``, ``current_noise_a``, 1 σ), from its own random stream (seeded from
    the suite's seed, apart from the other sensors' streams, so adding it changed none of
    theirs). Built by :class:`SensorSuite` on its first sample, from the plant's pack."""

    __slots__ = ("spec", "_period_s", "_sched", "_n", "next_s")

    def __init__(self, spec: BatterySpec, seed: int, t0_s: float) -> None:
        self.spec = spec
        if not spec.sensor_rate_hz > 0.0:
            raise ValueError(f"sensor rate must be > 0 Hz, got {spec.sensor_rate_hz}")
        self._period_s = 1.0 / spec.sensor_rate_hz
        self._sched = [0.0, 0.0, 0.0]
        """(t0, k, next due time) as the other sensors' schedules (``sensor_core``)."""
        core.schedule_start(self._sched, 0, t0_s)
        self.next_s = t0_s
        """Due time of the next reading [s]."""
        ss = np.random.SeedSequence(int(seed), spawn_key=(0xBA77,))
        self._n = _Normals(np.random.default_rng(ss))

    def sample(self, plant: Plant, te: float) -> BatterySample:
        """A reading now (the caller checked that one is due)."""
        core.schedule_advance(self._sched, 0, self._period_s, plant.t_s)
        self.next_s = self._sched[2]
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
