"""The noisy sensors (IMU, barometer, magnetometer, GPS) as plain functions over arrays.

What :class:`mavquad.sim_plant.sensors.SensorSuite` samples, written so that one source
runs as ordinary Python (on lists: the readable reference) and compiled by numba (on numpy
arrays, called per vehicle from a batch kernel or through :func:`compiled_sample`) with the
same bits: index access and ``math`` only, no allocation in a tick (a kernel compiled with
``_nrt=False`` can call :func:`sample`), every function marked :func:`jitable`. The noise
model and scheduling are described in ``sim_plant/sensors.py``.

One vehicle's sensors are four arrays:

- ``sp`` (:data:`N_P` floats, ``P_*``, built by :func:`params` from the vehicle file's
  ``[sensors]``): periods [s], noise σ, bias-walk σ per sample (already × √period), the GPS
  latency [s], the home altitude AMSL [m], the earth field NWU [gauss], the GPS's
  satellites, eph and epv [m], the GPS queue's length in fixes;
- ``st`` (:data:`N_S` floats, ``S_*``): per sensor its schedule (t0 [s], k, next due time
  [s]), the IMU's current biases [rad/s, m/s²], the baro's bias [m], the GPS queue's head
  and length;
- ``rng`` (:data:`N_STREAMS` × 6 integers, an int64 array or lists): one MRG32k3a stream
  (``sim_plant/noise_rng.py``) per sensor, ``R_*``: the initial biases, the IMU's bias walk
  and white noise, the baro's, the magnetometer's and the GPS's white noise, each seeded
  from the sensor seed with its own key (:data:`STREAM_KEYS`), so that how many normals one
  sensor draws (its rate, the samples a slow loop skips) never moves another's noise;
- ``q`` (``qlen`` × :data:`Q_W` floats, flat): the GPS latency queue, a ring of fixes
  waiting for their delivery time (``Q_*``: due time, measurement time [s], position NWU
  [m], velocity NWU [m/s]).

:func:`sample` writes one tick's samples into ``out`` in the measurement layout of
``mavquad.flightcore.laws.records`` (``N_M``, ``M_*``: presence flags 1.0/0.0 and values),
what the estimator core reads.

Normals come in pairs (Marsaglia's polar method); a sensor needing an odd number per sample
(the baro one, the magnetometer three) drops the last pair's second.

Compiling (:func:`compiled_sample`): numba's ``cache=True`` keys a cached function on its
own file only, so an entry point cached in this file would keep old machine code after an
edit of a function it calls in another file (``noise_rng.py``, ``laws/common.py``,
``dynamics.py``; ``flightcore/compiled.py`` explains). The entry point is therefore written
to a small module named after a hash of every source it depends on, of numba's version and
of its own text, in the compiled laws' cache directory (``flightcore/compiled.py``'s
``cache_dir``), as the compiled laws are: a changed source is a new module, compiled afresh
(2.6 s measured, the first time), an unchanged one loads from numba's disk cache (5 ms
once numba is set up for the plant). It is loaded once per process, when a suite is built
(not in a tick).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from mavquad.flightcore.laws.common import jitable, wrap_pi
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
    M_T,
    M_TEMP,
    N_M,
)
from mavquad.sim_plant.dynamics import earth_to_body_cs
from mavquad.sim_plant.noise_rng import N_WORDS, normal_pair, seed_state
from mavquad.sim_plant.vehicle import SensorSpec

# the plant's rotation, called from compiled code too (its arithmetic stays dynamics.py's)
jitable(earth_to_body_cs)

EPS_S = 1e-6
"""Tolerance on due times [s]: the plant clock is a sum of steps and drifts by ~1e-12 s."""

# ICAO standard atmosphere, troposphere (valid to 11 km)
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_KPM = 0.0065
ISA_EXPONENT = 5.255877
"""g·M / (R·L) of the ISA troposphere."""

# ------------------------------------------------------------------ layouts
N_P = 25
(P_IMU_PERIOD, P_BARO_PERIOD, P_MAG_PERIOD, P_GPS_PERIOD,
 P_GYRO_SIGMA, P_ACCEL_SIGMA, P_GYRO_WALK, P_ACCEL_WALK,
 P_GYRO_BIAS, P_ACCEL_BIAS, P_BARO_BIAS, P_BARO_SIGMA, P_MAG_SIGMA,
 P_GPS_SIGMA_H, P_GPS_SIGMA_V, P_GPS_SIGMA_VEL, P_GPS_LATENCY, P_HOME_ALT,
 P_MAG_N, P_MAG_W, P_MAG_U, P_GPS_SATS, P_GPS_EPH, P_GPS_EPV, P_GPS_QLEN) = range(N_P)
"""Parameters: sample periods [s]; gyro [rad/s] and accelerometer [m/s²] white-noise σ,
their bias-walk σ per sample (× √period) and initial-bias σ; baro bias σ and noise σ [m];
magnetometer noise σ [gauss]; GPS horizontal, vertical [m] and velocity [m/s] noise σ,
latency [s]; home altitude AMSL [m]; earth field NWU [gauss]; GPS satellites, eph, epv
[m]; GPS queue slots."""

N_S = 22
(S_STARTED,
 S_IMU_T0, S_IMU_K, S_IMU_NEXT,
 S_BARO_T0, S_BARO_K, S_BARO_NEXT,
 S_MAG_T0, S_MAG_K, S_MAG_NEXT,
 S_GPS_T0, S_GPS_K, S_GPS_NEXT,
 S_GBX, S_GBY, S_GBZ, S_ABX, S_ABY, S_ABZ, S_BARO_BIAS,
 S_Q_HEAD, S_Q_N) = range(N_S)
"""State: 1.0 once the first sample was taken; per sensor its schedule (t0 [s], the due
sample's index k, its due time t0 + k·period [s]; ∞ before the first sample); the gyro
[rad/s] and accelerometer [m/s²] biases FLU; the baro bias [m]; the GPS queue's head slot
and number of fixes waiting."""

N_STREAMS = 5
R_BIAS, R_IMU, R_BARO, R_MAG, R_GPS = range(N_STREAMS)
"""Rows of ``rng``: one MRG32k3a stream each (six words)."""
STREAM_KEYS = (0x5E5_B1A5, 0x5E5_0001, 0x5E5_0002, 0x5E5_0003, 0x5E5_0004)
"""``noise_rng.seed_state`` keys of the streams, by ``R_*``."""

Q_W = 8
Q_DUE, Q_T, Q_X, Q_Y, Q_Z, Q_VX, Q_VY, Q_VZ = range(Q_W)
"""One GPS queue slot: delivery time, measurement time [s], position NWU [m], velocity NWU
[m/s]."""


# ------------------------------------------------------------------ shared helpers
@jitable
def isa_pressure_pa(alt_amsl_m: float) -> float:
    """ISA static pressure at geopotential altitude ``alt_amsl_m`` above mean sea level [Pa]."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_KPM * alt_amsl_m / ISA_T0_K) ** ISA_EXPONENT


@jitable
def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature at ``alt_amsl_m`` [°C]."""
    return ISA_T0_K - ISA_LAPSE_KPM * alt_amsl_m - 273.15


@jitable
def earth_to_body(phi: float, th: float, psi: float, x: float, y: float,
                  z: float) -> tuple[float, float, float]:
    """Cᵀ·v with C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4): the NWU vector (x, y, z) in body FLU
    (``dynamics.earth_to_body``'s arithmetic, from the same function)."""
    return earth_to_body_cs(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                            math.cos(psi), math.sin(psi), x, y, z)


# ------------------------------------------------------------------ set-up (Python)
def params(spec: SensorSpec, home_alt_amsl_m: float) -> np.ndarray:
    """The parameter array ``sp`` (:data:`N_P`, ``P_*``) of ``spec`` with the home point
    ``home_alt_amsl_m`` [m] AMSL; raises ValueError for a rate ≤ 0 or a negative latency."""
    rates = (spec.imu_rate_hz, spec.baro_rate_hz, spec.mag_rate_hz, spec.gps_rate_hz)
    for rate_hz in rates:
        if not rate_hz > 0.0:
            raise ValueError(f"sensor rate must be > 0 Hz, got {rate_hz}")
    if spec.gps_latency_s < 0.0:
        raise ValueError("gps_latency_s must be >= 0")
    sp = np.zeros(N_P)
    imu_period = 1.0 / spec.imu_rate_hz
    sp[P_IMU_PERIOD] = imu_period
    sp[P_BARO_PERIOD] = 1.0 / spec.baro_rate_hz
    sp[P_MAG_PERIOD] = 1.0 / spec.mag_rate_hz
    sp[P_GPS_PERIOD] = 1.0 / spec.gps_rate_hz
    sp[P_GYRO_SIGMA] = spec.gyro_noise_rads
    sp[P_ACCEL_SIGMA] = spec.accel_noise_mss
    sp[P_GYRO_WALK] = spec.gyro_bias_walk_rads * math.sqrt(imu_period)
    sp[P_ACCEL_WALK] = spec.accel_bias_walk_mss * math.sqrt(imu_period)
    sp[P_GYRO_BIAS] = spec.gyro_bias_rads
    sp[P_ACCEL_BIAS] = spec.accel_bias_mss
    sp[P_BARO_BIAS] = spec.baro_bias_m
    sp[P_BARO_SIGMA] = spec.baro_noise_m
    sp[P_MAG_SIGMA] = spec.mag_noise_gauss
    sp[P_GPS_SIGMA_H] = spec.gps_noise_m
    sp[P_GPS_SIGMA_V] = spec.gps_noise_vert_m
    sp[P_GPS_SIGMA_VEL] = spec.gps_vel_noise_ms
    sp[P_GPS_LATENCY] = spec.gps_latency_s
    sp[P_HOME_ALT] = home_alt_amsl_m
    n, e, d = spec.mag_field_ned_gauss
    sp[P_MAG_N], sp[P_MAG_W], sp[P_MAG_U] = float(n), -float(e), -float(d)
    sp[P_GPS_SATS] = spec.gps_num_sats
    sp[P_GPS_EPH] = max(float(spec.gps_noise_m), 0.01)
    sp[P_GPS_EPV] = max(float(spec.gps_noise_vert_m), 0.01)
    # a fix waits at most latency; one more slot for the fix measured on the same tick
    sp[P_GPS_QLEN] = int(math.ceil(spec.gps_latency_s * spec.gps_rate_hz + 1e-9)) + 2
    return sp


def queue_len(sp: Any) -> int:
    """Slots of the GPS latency queue (fixes)."""
    return int(sp[P_GPS_QLEN])


def seed(rng: Any, sensor_seed: int) -> None:
    """Write the streams of sensor seed ``sensor_seed`` into ``rng`` (N_STREAMS × 6)."""
    for r in range(N_STREAMS):
        words = seed_state(sensor_seed, STREAM_KEYS[r])
        row = rng[r]
        for w in range(N_WORDS):
            row[w] = words[w]


def new_state(sp: np.ndarray, sensor_seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(st, rng, q)`` for parameters ``sp``: the state (float64, :data:`N_S`), the streams
    (int64, (N_STREAMS, 6)) and the GPS queue (float64, qlen·Q_W), as after :func:`reset`."""
    st = np.zeros(N_S)
    rng = np.zeros((N_STREAMS, N_WORDS), dtype=np.int64)
    q = np.zeros(queue_len(sp) * Q_W)
    reset(sp, st, rng, q, sensor_seed)
    return st, rng, q


def reset(sp: Any, st: Any, rng: Any, q: Any, sensor_seed: int) -> None:
    """Back to a flight's start for sensor seed ``sensor_seed`` (same seed ⇒ same samples):
    reseeds the streams and calls :func:`init`. Works on arrays and on lists alike."""
    seed(rng, sensor_seed)
    init(sp, st, rng, q)


# ------------------------------------------------------------------ the core (jitable)
@jitable
def init(sp: Any, st: Any, rng: Any, q: Any) -> None:
    """A flight's start from freshly seeded streams: no sample yet (every due time ∞), the
    queue empty, the initial biases drawn: gyro xyz, accel xyz and baro, N(0, σ²) each."""
    for i in range(N_S):
        st[i] = 0.0
    st[S_IMU_NEXT] = math.inf
    st[S_BARO_NEXT] = math.inf
    st[S_MAG_NEXT] = math.inf
    st[S_GPS_NEXT] = math.inf
    b = rng[R_BIAS]
    w0, w1 = normal_pair(b)
    w2, w3 = normal_pair(b)
    w4, w5 = normal_pair(b)
    w6, _ = normal_pair(b)
    sg = sp[P_GYRO_BIAS]
    sa = sp[P_ACCEL_BIAS]
    st[S_GBX] = w0 * sg
    st[S_GBY] = w1 * sg
    st[S_GBZ] = w2 * sg
    st[S_ABX] = w3 * sa
    st[S_ABY] = w4 * sa
    st[S_ABZ] = w5 * sa
    st[S_BARO_BIAS] = w6 * sp[P_BARO_BIAS]
    for i in range(len(q)):
        q[i] = 0.0


@jitable
def schedule_start(st: Any, i: int, t: float) -> None:
    """Start the schedule at ``st[i:i+3]`` (t0, k, next) at time ``t`` [s]: due now."""
    st[i] = t
    st[i + 1] = 0.0
    st[i + 2] = t


@jitable
def schedule_advance(st: Any, i: int, period: float, t: float) -> int:
    """The sensor with schedule ``st[i:i+3]`` samples at ``t`` [s] (it is due): move to the
    next due time t0 + k·period; returns the sample intervals passed since the previous
    sample (1 normally, more when the loop is slower than the sensor: it skips to now)."""
    t0 = st[i]
    k_old = st[i + 1]
    k = k_old + 1.0
    nxt = t0 + k * period
    if nxt <= t + EPS_S:  # the loop is slower than the sensor: skip to now
        k = float(int((t + EPS_S - t0) / period) + 1)
        nxt = t0 + k * period
    st[i + 1] = k
    st[i + 2] = nxt
    return int(k - k_old)


@jitable
def imu_sample(sp: Any, st: Any, rng: Any, n: int, rates: Any, sf: Any, out: Any) -> None:
    """An IMU sample after ``n`` sample intervals: the biases walk ``n`` steps (one per
    interval), then white noise; gyro = ``rates`` + bias + noise, accel = ``sf`` + bias +
    noise, into ``out``."""
    s = rng[R_IMU]
    gw = sp[P_GYRO_WALK]
    aw = sp[P_ACCEL_WALK]
    for _ in range(n):
        w0, w1 = normal_pair(s)
        w2, w3 = normal_pair(s)
        w4, w5 = normal_pair(s)
        st[S_GBX] = st[S_GBX] + gw * w0
        st[S_GBY] = st[S_GBY] + gw * w1
        st[S_GBZ] = st[S_GBZ] + gw * w2
        st[S_ABX] = st[S_ABX] + aw * w3
        st[S_ABY] = st[S_ABY] + aw * w4
        st[S_ABZ] = st[S_ABZ] + aw * w5
    w0, w1 = normal_pair(s)
    w2, w3 = normal_pair(s)
    w4, w5 = normal_pair(s)
    gs = sp[P_GYRO_SIGMA]
    a_s = sp[P_ACCEL_SIGMA]
    out[M_IMU] = 1.0
    out[M_GX] = rates[0] + (st[S_GBX] + gs * w0)
    out[M_GY] = rates[1] + (st[S_GBY] + gs * w1)
    out[M_GZ] = rates[2] + (st[S_GBZ] + gs * w2)
    out[M_AX] = sf[0] + (st[S_ABX] + a_s * w3)
    out[M_AY] = sf[1] + (st[S_ABY] + a_s * w4)
    out[M_AZ] = sf[2] + (st[S_ABZ] + a_s * w5)


@jitable
def gps_push(sp: Any, st: Any, q: Any, due: float, t: float, x: float, y: float, z: float,
             vx: float, vy: float, vz: float) -> None:
    """Queue a fix measured at ``t`` [s] for delivery at ``due`` [s] (the oldest goes if
    the queue is full, as a bounded deque drops it)."""
    qlen = int(sp[P_GPS_QLEN])
    head = int(st[S_Q_HEAD])
    count = int(st[S_Q_N])
    if count == qlen:
        head = (head + 1) % qlen
        count -= 1
    j = ((head + count) % qlen) * Q_W
    q[j + Q_DUE] = due
    q[j + Q_T] = t
    q[j + Q_X] = x
    q[j + Q_Y] = y
    q[j + Q_Z] = z
    q[j + Q_VX] = vx
    q[j + Q_VY] = vy
    q[j + Q_VZ] = vz
    st[S_Q_HEAD] = float(head)
    st[S_Q_N] = float(count + 1)


@jitable
def gps_deliver(sp: Any, st: Any, q: Any, te: float, out: Any) -> None:
    """Into ``out``: the newest queued fix due at or before ``te`` [s] (those before it
    are dropped: the loop is slower than the GPS), or none."""
    qlen = int(sp[P_GPS_QLEN])
    head = int(st[S_Q_HEAD])
    count = int(st[S_Q_N])
    got = -1
    while count > 0 and q[head * Q_W + Q_DUE] <= te:
        got = head
        head = (head + 1) % qlen
        count -= 1
    if got < 0:
        out[M_GPS] = 0.0
        return
    st[S_Q_HEAD] = float(head)
    st[S_Q_N] = float(count)
    j = got * Q_W
    out[M_GPS] = 1.0
    out[M_GPS_T] = q[j + Q_T]
    out[M_GPS_X] = q[j + Q_X]
    out[M_GPS_Y] = q[j + Q_Y]
    out[M_GPS_Z] = q[j + Q_Z]
    out[M_GPS_VX] = q[j + Q_VX]
    out[M_GPS_VY] = q[j + Q_VY]
    out[M_GPS_VZ] = q[j + Q_VZ]
    out[M_GPS_FIX] = 3.0
    out[M_GPS_SATS] = sp[P_GPS_SATS]
    out[M_GPS_EPH] = sp[P_GPS_EPH]
    out[M_GPS_EPV] = sp[P_GPS_EPV]


@jitable
def sample(sp: Any, st: Any, rng: Any, q: Any, t: float, x: Any, rates: Any, sf: Any,
           out: Any) -> None:
    """The samples due at plant time ``t`` [s] into ``out`` (``records.N_M``; call once per
    flight-loop tick, after the plant step).

    ``x`` the plant's 12 states (x, ẋ, y, ẏ, z, ż, φ, φ̇, ϑ, ϑ̇, ψ, ψ̇; NWU [m, m/s], Euler
    angles [rad, rad/s], ψ as integrated: wrapped to (−π, π] here as ``Plant.truth`` does),
    ``rates`` the body rates (p, q, r) FLU [rad/s] and ``sf`` the specific force FLU [m/s²]
    the plant reports. Each sensor samples on the first tick at or after its due time
    t0 + k/rate, t0 the time of the first call."""
    te = t + EPS_S
    if st[S_STARTED] == 0.0:
        st[S_STARTED] = 1.0
        schedule_start(st, S_IMU_T0, t)
        schedule_start(st, S_BARO_T0, t)
        schedule_start(st, S_MAG_T0, t)
        schedule_start(st, S_GPS_T0, t)
    out[M_T] = t

    if te >= st[S_IMU_NEXT]:
        n = schedule_advance(st, S_IMU_T0, sp[P_IMU_PERIOD], t)
        imu_sample(sp, st, rng, n, rates, sf, out)
    else:
        out[M_IMU] = 0.0

    if te >= st[S_BARO_NEXT]:
        schedule_advance(st, S_BARO_T0, sp[P_BARO_PERIOD], t)
        w, _ = normal_pair(rng[R_BARO])
        alt = x[4] + st[S_BARO_BIAS]
        alt += sp[P_BARO_SIGMA] * w
        amsl = sp[P_HOME_ALT] + alt
        out[M_BARO] = 1.0
        out[M_ALT] = alt
        out[M_PRESS] = isa_pressure_pa(amsl)
        out[M_TEMP] = isa_temperature_c(amsl)
    else:
        out[M_BARO] = 0.0

    if te >= st[S_MAG_NEXT]:
        schedule_advance(st, S_MAG_T0, sp[P_MAG_PERIOD], t)
        bx, by, bz = earth_to_body(x[6], x[8], wrap_pi(x[10]),
                                   sp[P_MAG_N], sp[P_MAG_W], sp[P_MAG_U])
        s = rng[R_MAG]
        w0, w1 = normal_pair(s)
        w2, _ = normal_pair(s)
        sig = sp[P_MAG_SIGMA]
        out[M_MAG] = 1.0
        out[M_BX] = bx + sig * w0
        out[M_BY] = by + sig * w1
        out[M_BZ] = bz + sig * w2
    else:
        out[M_MAG] = 0.0

    if te >= st[S_GPS_NEXT]:
        schedule_advance(st, S_GPS_T0, sp[P_GPS_PERIOD], t)
        s = rng[R_GPS]
        w0, w1 = normal_pair(s)
        w2, w3 = normal_pair(s)
        w4, w5 = normal_pair(s)
        sh = sp[P_GPS_SIGMA_H]
        sv = sp[P_GPS_SIGMA_VEL]
        gps_push(sp, st, q, t + sp[P_GPS_LATENCY], t,
                 x[0] + sh * w0, x[2] + sh * w1, x[4] + sp[P_GPS_SIGMA_V] * w2,
                 x[1] + sv * w3, x[3] + sv * w4, x[5] + sv * w5)
    gps_deliver(sp, st, q, te, out)


# ------------------------------------------------------------------ compiled entry point
_ENTRY = '''"""Generated by sim_plant/sensor_core.py (sources hash {key})."""
from numba import njit

from mavquad.sim_plant import sensor_core as core


@njit(cache=True, fastmath=False, _nrt=False)
def sample(sp, st, rng, q, t, x, rates, sf, out):
    core.sample(sp, st, rng, q, t, x, rates, sf, out)
'''

_compiled: Callable[..., None] | None = None


def compiled_sample() -> Callable[..., None]:
    """numba's compilation of :func:`sample` (same arguments, as numpy arrays: ``sp``,
    ``st``, ``q``, ``out`` float64, ``rng`` int64 (N_STREAMS, 6), ``x`` float64, ``rates``
    and ``sf`` 3-tuples of floats), loaded once per process and warmed up: from numba's
    disk cache when the sources are unchanged (this file, ``noise_rng.py``,
    ``dynamics.py``, ``laws/common.py``, ``laws/records.py``), compiled otherwise
    (``mavquad.flightcore.jitcache.load_entry_points``)."""
    global _compiled
    if _compiled is None:
        from mavquad.flightcore.jitcache import load_entry_points
        from mavquad.flightcore.laws import common, records
        from mavquad.sim_plant import dynamics, noise_rng

        module = load_entry_points(
            "sensors", _ENTRY, [__file__, noise_rng.__file__, dynamics.__file__,
                                common.__file__, records.__file__], ("sample",),
            "the sensor models for this machine (once after installing or changing them; "
            "a few seconds)", lambda m: _warm_up(m.sample), common.make_jitable)
        _compiled = module.sample
    return _compiled


def compiled_sample_or_none() -> Callable[..., None] | None:
    """:func:`compiled_sample`, or None (with a warning) if it cannot be built here: the
    caller then samples with the plain functions."""
    try:
        return compiled_sample()
    except Exception as exc:  # noqa: BLE001 - any failure means: the plain functions
        warnings.warn(f"compiled sensor models unavailable, using plain Python: {exc}",
                      RuntimeWarning, stacklevel=2)
        return None


def _warm_up(fn: Callable[..., None]) -> None:
    """One call on the argument types the sensor suite passes, so no tick pays the load."""
    sp = np.zeros(N_P)
    sp[P_IMU_PERIOD] = sp[P_BARO_PERIOD] = sp[P_MAG_PERIOD] = sp[P_GPS_PERIOD] = 1.0
    sp[P_GPS_QLEN] = 2.0
    st, rng, q = new_state(sp, 0)
    fn(sp, st, rng, q, 0.0, np.zeros(12), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), np.zeros(N_M))
