"""The simulation's portable random numbers: MRG32k3a uniforms and polar-method normals.

L'Ecuyer's MRG32k3a (combined multiple-recursive generator, period about 2^191; P.
L'Ecuyer, "Good parameters and implementations for combined multiple recursive random
number generators", Operations Research 47(1), 1999), standard normals in pairs by
Marsaglia's polar method. Written as plain integer arithmetic (every product below 2^53,
so exact in an int64 and in a Python int alike) and marked :func:`jitable`: the same
functions run in CPython and compiled by numba (a batch kernel, the sensor core) with the
same bits. A stream is six integers (a list or an int64 array), advanced in place, seeded
from a sensor seed and a stream key through numpy's SeedSequence (:func:`seed_state`):
each key is an independent stream, so a model's noise depends on its seed and key alone,
not on how many other streams draw, nor on the order in which they do.

Users: ``sim_plant/feedback_noise.py`` (key ``0xFB_401``) and ``sim_plant/sensor_core.py``
(one key per sensor).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mavquad.flightcore.laws.common import jitable

N_WORDS = 6
"""Integers per stream state: (s10, s11, s12, s20, s21, s22)."""

M1 = 4294967087
M2 = 4294944443
A12 = 1403580
A13N = 810728
A21 = 527612
A23N = 1370589
NORM = 2.328306549295727688e-10
"""1 / (M1 + 1)."""


@jitable
def uniform(st: Any) -> float:
    """The next MRG32k3a number in (0, 1); ``st`` six integers (a list or an int64
    array), advanced in place."""
    p1 = (A12 * st[1] - A13N * st[0]) % M1
    st[0] = st[1]
    st[1] = st[2]
    st[2] = p1
    p2 = (A21 * st[5] - A23N * st[3]) % M2
    st[3] = st[4]
    st[4] = st[5]
    st[5] = p2
    if p1 > p2:
        return (p1 - p2) * NORM
    return (p1 - p2 + M1) * NORM


@jitable
def normal_pair(st: Any) -> tuple[float, float]:
    """Two independent standard normals from stream ``st`` (Marsaglia's polar method:
    uniforms in the square until the point falls inside the unit circle, 4/π pairs of
    uniforms on average; Box–Muller without its sine and cosine)."""
    v1 = 0.0
    v2 = 0.0
    r2 = 0.0
    while r2 <= 0.0 or r2 >= 1.0:
        v1 = 2.0 * uniform(st) - 1.0
        v2 = 2.0 * uniform(st) - 1.0
        r2 = v1 * v1 + v2 * v2
    f = math.sqrt(-2.0 * math.log(r2) / r2)
    return v1 * f, v2 * f


def seed_state(seed: int, key: int) -> list[int]:
    """The six state words of stream ``key`` for seed ``seed``: numpy's SeedSequence of
    the entropy ``[seed & 0xFFFFFFFF, key]``, its first six 32-bit words reduced into
    MRG32k3a's valid ranges (each component's first word nonzero)."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(key)])
    w = ss.generate_state(N_WORDS, np.uint32)
    return [1 + int(w[0]) % (M1 - 1), int(w[1]) % M1, int(w[2]) % M1,
            1 + int(w[3]) % (M2 - 1), int(w[4]) % M2, int(w[5]) % M2]
