"""Sensor noise on the feedback: perfect sensing with the estimator's errors added.

``sensors="feedback-noise"`` (``mavquad step --sensors``, sweeps, the batch engine) gives
the controllers the true state plus noise whose size and colour match what the noisy
sensors and the complementary estimator (``sensors="noisy"``) leave in the estimate,
without flying the estimator: a cheaper stand-in for them (the batch engine flies both;
this one at about 1.3× the noisy sensors' throughput), which the single vehicle flies bit
for bit as the batch does (``tests/test_batch.py``). Over the noise study's population it
is optimistic on attitude steps (README, "The thesis's question, at scale").

The model, per state of the thesis's X (eq. 2.53) the laws read, channel j::

    x̂_j = x_j + β_j + n_j,     n_j ← a_j·n_j + σ_j·√(1 − a_j²)·w_j  each tick,
    a_j = exp(−dt/τ_j)  (τ_j = 0: white),   β_j ~ N(0, σβ_j²) once a flight,
    n_j ~ N(0, σ_j²) at the start (stationary from the first tick),

with ψ̂ wrapped to (−π, π] again. The σ, τ and σβ are the vehicle file's ``[sensors]``
``fb_*`` keys. Their defaults were measured on the default vehicle in a 60 s hover after
take-off with the tuned PID, three seeds (estimate − truth): horizontal position 0.017 m
and vertical 0.010 m RMS, correlation time (autocorrelation 1/e) 0.35–0.56 s; velocity
0.011–0.012 m/s and 0.009–0.011 m/s, 0.31–0.44 s; roll and pitch a per-flight offset of
0.0008–0.0054 rad (the gyro and accelerometer biases; RMS 0.0033) plus 0.0008–0.0009 rad
over 0.09–0.12 s; yaw an offset of 0.001–0.011 rad (RMS 0.007) that wanders over 2–3 s;
Euler rates white (one tick), 0.0030–0.0031 rad/s (the gyro's noise).

What it leaves out: the errors' cross-correlations (position and velocity errors come from
the same GPS fix), their growth in manoeuvres (the estimator lags a fast tilt), the GPS's
latency and the estimator's start-up. The IMU samples, the supervisor's body-rate check and
telemetry's sensors stay noiseless; the supervisor's tilt check reads the noisy angles, as it
reads the estimate.

Random numbers: L'Ecuyer's MRG32k3a (combined multiple-recursive generator, period about
2^191; P. L'Ecuyer, "Good parameters and implementations for combined multiple recursive
random number generators", Operations Research 47(1), 1999), standard normals by
Marsaglia's polar method, from ``sim_plant/noise_rng.py`` (shared with the noisy sensors'
core, ``sim_plant/sensor_core.py``). Plain integer arithmetic (every product below 2^53), so
that the same function runs in CPython and compiled in the batch kernel with the same
bits, with a state of six integers per vehicle seeded from the flight's sensor seed
(numpy's SeedSequence, stream key ``0xFB_401``): a vehicle's noise
depends on its seed alone, not on N, the chunk or the thread. (numpy's generators cannot be
called per vehicle inside a compiled kernel, and drawing every tick's normals beforehand
would cost 384 kB a vehicle for a 10 s flight.)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mavquad.flightcore.estimator import TruthEstimator
from mavquad.flightcore.laws.common import jitable, wrap_pi
from mavquad.flightcore.types import SensorFrame, StateEstimate
from mavquad.sim_plant.noise_rng import M1, NORM, normal_pair
from mavquad.sim_plant.noise_rng import seed_state as noise_seed_state
from mavquad.sim_plant.noise_rng import uniform as uniform  # (re-exported)
from mavquad.sim_plant.vehicle import SensorSpec

N_CH = 12
"""Noise channels: the 12 states of X (x, ẋ, y, ẏ, z, ż, φ, φ̇, ϑ, ϑ̇, ψ, ψ̇)."""

_M1 = M1  # (former names, kept for callers)
_NORM = NORM
FB_KEY = 0xFB_401
"""The feedback noise's stream key (:func:`mavquad.sim_plant.noise_rng.seed_state`)."""


@jitable
def normals(st: Any, out: Any) -> None:
    """Fill ``out`` (12 floats) with standard normals, six pairs by Marsaglia's polar
    method (``noise_rng.normal_pair``; Box–Muller without its sine and cosine: 0.44 µs for
    the 12 compiled, against 0.71 µs with them, measured here)."""
    for i in range(0, N_CH, 2):
        a, b = normal_pair(st)
        out[i] = a
        out[i + 1] = b


@jitable
def start(st: Any, sigma: Any, sigma_bias: Any, bias: Any, n: Any, w: Any) -> None:
    """A flight's start: the offsets β (σβ·w) and the first, stationary n (σ·w); ``w``
    12 floats of scratch."""
    normals(st, w)
    for j in range(N_CH):
        bias[j] = sigma_bias[j] * w[j]
    normals(st, w)
    for j in range(N_CH):
        n[j] = sigma[j] * w[j]


@jitable
def advance(st: Any, a: Any, b: Any, n: Any, w: Any) -> None:
    """One tick of the Gauss–Markov noise: n ← a·n + b·w, b = σ·√(1 − a²)."""
    normals(st, w)
    for j in range(N_CH):
        n[j] = a[j] * n[j] + b[j] * w[j]


@jitable
def apply(x: Any, bias: Any, n: Any) -> None:
    """``x`` (the 12 states, ψ wrapped) += β + n, ψ wrapped again."""
    for j in range(N_CH):
        x[j] = x[j] + (bias[j] + n[j])
    x[10] = wrap_pi(x[10])


def coefficients(spec: SensorSpec, dt_s: float) -> np.ndarray:
    """(4, 12): the rows a = e^(−dt/τ), b = σ·√(1 − a²), σ and σβ per channel, from the
    ``fb_*`` keys (:func:`advance`'s and :func:`start`'s arguments)."""
    pos = (spec.fb_pos_noise_m, spec.fb_pos_noise_m, spec.fb_alt_noise_m)
    vel = (spec.fb_vel_noise_ms, spec.fb_vel_noise_ms, spec.fb_vz_noise_ms)
    sigma = [pos[0], vel[0], pos[1], vel[1], pos[2], vel[2],
             spec.fb_att_noise_rad, spec.fb_rate_noise_rads,
             spec.fb_att_noise_rad, spec.fb_rate_noise_rads,
             spec.fb_att_noise_rad, spec.fb_rate_noise_rads]
    tc = [spec.fb_pos_tc_s, spec.fb_vel_tc_s] * 3 + [spec.fb_att_tc_s, 0.0] * 3
    bias = [0.0] * 6 + [spec.fb_att_bias_rad, 0.0, spec.fb_att_bias_rad, 0.0,
                        spec.fb_yaw_bias_rad, 0.0]
    c = np.zeros((4, N_CH))
    for j in range(N_CH):
        a = math.exp(-dt_s / tc[j]) if tc[j] > 0.0 else 0.0
        c[0, j] = a
        c[1, j] = sigma[j] * math.sqrt(1.0 - a * a)
        c[2, j] = sigma[j]
        c[3, j] = bias[j]
    return c


def seed_state(seed: int) -> list[int]:
    """MRG32k3a's six state words for sensor seed ``seed`` (from numpy's SeedSequence,
    its own stream, key :data:`FB_KEY`: other seeded draws of the same flight do not share
    it)."""
    return noise_seed_state(seed, FB_KEY)


class FeedbackNoiseEstimator(TruthEstimator):
    """The true state (:class:`TruthEstimator`) with the feedback noise of this module
    added to position, velocity, Euler angles and Euler rates; body rates and the
    acceleration stay the truth's. ``dt_s`` is the loop's tick [s] (one noise step per
    :meth:`update`); ``seed`` the sensor seed. Plain Python (the batch kernel compiles
    the same functions)."""

    __slots__ = ("spec", "dt_s", "seed", "_a", "_b", "_sigma", "_sigma_bias", "_st",
                 "_bias", "_n", "_w", "_x")

    def __init__(self, spec: SensorSpec, dt_s: float, seed: int = 0,
                 gravity_mss: float = 9.81) -> None:
        self.spec = spec
        self.dt_s = float(dt_s)
        self.seed = int(seed)
        c = coefficients(spec, self.dt_s)
        self._a, self._b, self._sigma, self._sigma_bias = (
            [float(v) for v in row] for row in c)
        super().__init__(gravity_mss)

    @property
    def name(self) -> str:
        return "truth+noise"

    def reset(self) -> None:
        """The flight's start again: the same seed gives the same noise."""
        super().reset()
        self._st = seed_state(self.seed)
        self._bias = [0.0] * N_CH
        self._n = [0.0] * N_CH
        self._w = [0.0] * N_CH
        self._x = [0.0] * N_CH
        start(self._st, self._sigma, self._sigma_bias, self._bias, self._n, self._w)

    def update(self, frame: SensorFrame, dt_s: float) -> StateEstimate:
        e = super().update(frame, dt_s)
        advance(self._st, self._a, self._b, self._n, self._w)
        x = self._x
        x[0], x[2], x[4] = e.pos_nwu_m
        x[1], x[3], x[5] = e.vel_nwu_ms
        x[6], x[8], x[10] = e.euler_rad
        x[7], x[9], x[11] = e.euler_rate_rads
        apply(x, self._bias, self._n)
        return StateEstimate(e.t_s, (x[0], x[2], x[4]), (x[1], x[3], x[5]),
                             (x[6], x[8], x[10]), (x[7], x[9], x[11]),
                             e.body_rate_flu_rads, e.accel_nwu_mss, True, True, True)
