"""Layouts the laws index by: the estimate ``x`` (12 floats), the reference ``r``
(21 floats), and the numpy structured dtypes of the nominal model, of each law's gains
and of each law's state, with helpers that fill a dict (the plain path) or a record (the
batch) from a ``PlantModel`` or from the controller's parameter values.

The estimate layout is the plant's state layout (``sim_plant/dynamics.py``, eq. 2.53)::

    X = (x, ẋ, y, ẏ, z, ż, φ, φ̇, ϑ, ϑ̇, ψ, ψ̇)   NWU [m, m/s], thesis Euler angles [rad, rad/s]

so perfect sensing hands the plant state over unchanged (the constants are defined again
here because flightcore does not import sim_plant; ``tests/test_laws.py`` checks that they
are equal).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from mavquad.flightcore.types import XyMode, ZMode

N_X = 12
IX, IXD, IY, IYD, IZ, IZD, IPHI, IPHID, ITH, ITHD, IPSI, IPSID = range(N_X)

N_R = 21
(R_X, R_Y, R_Z, R_VX, R_VY, R_VZ, R_AX, R_AY, R_AZ, R_YAW, R_YAW_RATE, R_ROLL, R_PITCH,
 R_THRUST, R_ZPOS, R_XYPOS, R_ROLL_RATE, R_PITCH_RATE, R_ROLL_ACC, R_PITCH_ACC,
 R_YAW_ACC) = range(N_R)
"""Reference: position NWU [m], velocity [m/s], acceleration [m/s²], yaw [rad], yaw rate
[rad/s], roll/pitch setpoints [rad] (attitude mode), thrust U1 [N] (thrust mode),
R_ZPOS = 1.0 for z position control (0.0: thrust), R_XYPOS = 1.0 for x/y position
control (0.0: attitude setpoints); then the feed-forward of a shaped attitude setpoint
(``flightcore/step_shaping.py``; 0 otherwise): φ̇d, ϑ̇d [rad/s], φ̈d, ϑ̈d, ψ̈d [rad/s²]
(``Reference.roll_rate_rads`` … ``yaw_acc_rads2``)."""


N_M = 28
(M_T, M_IMU, M_GX, M_GY, M_GZ, M_AX, M_AY, M_AZ, M_MAG, M_BX, M_BY, M_BZ, M_BARO, M_ALT,
 M_PRESS, M_TEMP, M_GPS, M_GPS_T, M_GPS_X, M_GPS_Y, M_GPS_Z, M_GPS_VX, M_GPS_VY, M_GPS_VZ,
 M_GPS_FIX, M_GPS_SATS, M_GPS_EPH, M_GPS_EPV) = range(N_M)
"""One tick's sensor samples, what the sensor core (``sim_plant/sensor_core.py``) writes and
the estimator core (``flightcore/laws/estimation.py``) reads: M_T the tick's time [s]; then
per sensor a presence flag (1.0: a sample this tick, 0.0: none) and its values, as the
``flightcore.types`` samples: gyro (p, q, r) FLU [rad/s], accelerometer specific force FLU
[m/s²]; magnetic field FLU [gauss]; baro altitude above home [m], pressure [Pa],
temperature [°C]; GPS measurement time [s], position NWU relative to home [m], velocity
NWU [m/s], fix type, satellites, eph and epv [m]."""


_ZPOS, _XYPOS = ZMode.POSITION, XyMode.POSITION


def fill_reference(r: Any, ref: Any) -> None:
    """Write ``ref`` (a ``mavquad.flightcore.types.Reference``) into ``r`` (N_R floats, a list or a
    float64 array) in the R_* layout: the one place the layout is filled, for the single
    vehicle's law (every tick) and the batch engine's references alike."""
    r[R_X], r[R_Y], r[R_Z] = ref.pos_nwu_m
    r[R_VX], r[R_VY], r[R_VZ] = ref.vel_nwu_ms
    r[R_AX], r[R_AY], r[R_AZ] = ref.acc_nwu_mss
    r[R_YAW] = ref.yaw_rad
    r[R_YAW_RATE] = ref.yaw_rate_rads
    r[R_ROLL] = ref.roll_rad
    r[R_PITCH] = ref.pitch_rad
    r[R_THRUST] = ref.thrust_n
    r[R_ZPOS] = 1.0 if ref.z_mode == _ZPOS else 0.0
    r[R_XYPOS] = 1.0 if ref.xy_mode == _XYPOS else 0.0
    r[R_ROLL_RATE] = ref.roll_rate_rads  # (a shaped setpoint's feed-forward, else 0)
    r[R_PITCH_RATE] = ref.pitch_rate_rads
    r[R_ROLL_ACC] = ref.roll_acc_rads2
    r[R_PITCH_ACC] = ref.pitch_acc_rads2
    r[R_YAW_ACC] = ref.yaw_acc_rads2


# ------------------------------------------------------------------ the nominal model

MODEL_FIELDS = ("m", "g", "l", "b", "d", "ixx", "iyy", "izz", "ir", "kx", "ky", "kz", "kphi",
                "ktheta", "kpsi", "omega_max_rads", "a1", "a2", "a3", "a4", "a5", "b1", "b2",
                "b3", "hover_thrust_n", "max_thrust_n")
"""``mavquad.flightcore.controllers.base.PlantModel``'s fields, the derived ones included."""
MODEL_DTYPE = np.dtype([(f, np.float64) for f in MODEL_FIELDS])

# ------------------------------------------------------------------ gains and states
# (field, parameter name) pairs: the gains as the laws read them, from the parameters

PID_PARAMS = (
    ("rp", "PID_RLL_P"), ("ri", "PID_RLL_I"), ("rd", "PID_RLL_D"),
    ("pp", "PID_PIT_P"), ("pi", "PID_PIT_I"), ("pd", "PID_PIT_D"),
    ("yp", "PID_YAW_P"), ("yi", "PID_YAW_I"), ("yd", "PID_YAW_D"),
    ("zp", "PID_Z_P"), ("zi", "PID_Z_I"), ("zd", "PID_Z_D"),
    ("xp", "PID_XY_P"), ("xi", "PID_XY_I"), ("xd", "PID_XY_D"),
    ("imax_att", "PID_ATT_IMAX"), ("imax_z", "PID_Z_IMAX"), ("imax_xy", "PID_XY_IMAX"),
)
PID_GAINS = np.dtype([(f, np.float64) for f, _ in PID_PARAMS])
PID_STATE = np.dtype([(f, np.float64) for f in
                      ("i_roll", "i_pitch", "i_yaw", "i_z", "i_x", "i_y")])
"""The PID integrators ∫ξ dt per loop [m s or rad s]."""

# the six axes of the model-inversion laws: (field prefix, parameter axis name)
AXES = (("x", "X"), ("y", "Y"), ("z", "Z"), ("roll", "RLL"), ("pitch", "PIT"), ("yaw", "YAW"))
_BS_K = {"X": ("K1", "K2"), "Y": ("K3", "K4"), "Z": ("K5", "K6"), "RLL": ("K7", "K8"),
         "PIT": ("K9", "K10"), "YAW": ("K11", "K12")}
BS_PARAMS = tuple(
    pair for f, a in AXES for pair in (
        (f"{f}_ka", f"BS_{a}_{_BS_K[a][0]}"), (f"{f}_kb", f"BS_{a}_{_BS_K[a][1]}"),
        (f"{f}_lam", f"BS_{a}_LAM"))
)
BS_GAINS = np.dtype([(f, np.float64) for f, _ in BS_PARAMS])
BS_STATE = np.dtype([(f"{f}_chi", np.float64) for f, _ in AXES])
"""The integral backstepping integrators χ = ∫ε dt per axis [m s or rad s]."""

_SMC_Z = {"X": ("ZETA1", "ZETA2"), "Y": ("ZETA3", "ZETA4"), "Z": ("ZETA5", "ZETA6"),
          "RLL": ("ZETA7", "ZETA8"), "PIT": ("ZETA9", "ZETA10"), "YAW": ("ZETA11", "ZETA12")}
SMC_PARAMS = tuple(
    pair for f, a in AXES for pair in (
        (f"{f}_zsw", f"SMC_{a}_{_SMC_Z[a][0]}"), (f"{f}_zlin", f"SMC_{a}_{_SMC_Z[a][1]}"),
        (f"{f}_eta", f"SMC_{a}_ETA"), (f"{f}_phi", f"SMC_{a}_PHI"))
)
SMC_GAINS = np.dtype([(f, np.float64) for f, _ in SMC_PARAMS])
SMC_STATE = np.dtype([("unused", np.float64)])
"""Sliding mode keeps no memory; one placeholder field keeps the record well formed."""

LAW_PARAMS = {"pid": PID_PARAMS, "backstepping": BS_PARAMS, "smc": SMC_PARAMS}
LAW_GAINS = {"pid": PID_GAINS, "backstepping": BS_GAINS, "smc": SMC_GAINS}
LAW_STATE = {"pid": PID_STATE, "backstepping": BS_STATE, "smc": SMC_STATE}

# ------------------------------------------------------------------ fillers


def model_dict(model: Any) -> dict[str, float]:
    """The nominal model as the plain path passes it: ``PlantModel`` → {field: float}."""
    return {f: float(getattr(model, f)) for f in MODEL_FIELDS}


def gains_dict(law: str, params: Mapping[str, float]) -> dict[str, float]:
    """Law ``law``'s gains ("pid", "backstepping", "smc") from parameter values (a
    ``ParamStore`` or any name → value mapping)."""
    return {f: float(params[p]) for f, p in LAW_PARAMS[law]}


def state_dict(law: str) -> dict[str, float]:
    """A zeroed law-state of ``law`` as a dict."""
    return {f: 0.0 for f in LAW_STATE[law].names}


def fill(rec: Any, values: Mapping[str, float]) -> None:
    """Write ``values`` (field → float) into ``rec`` (a record ``arr[i]``, a 0-d structured
    array or a dict); every field of ``rec`` must be given."""
    names = rec.keys() if isinstance(rec, dict) else rec.dtype.names
    for f in names:
        rec[f] = values[f]


def to_record(values: Mapping[str, float], dtype: np.dtype) -> np.ndarray:
    """A (1,) structured array of ``dtype`` filled from ``values``; ``arr[0]`` is the record."""
    arr = np.zeros(1, dtype)
    fill(arr[0], values)
    return arr


def to_dict(rec: Any) -> dict[str, float]:
    """A record (or a 0-d structured array) → {field: float}."""
    return {f: float(rec[f]) for f in rec.dtype.names}
