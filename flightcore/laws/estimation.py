"""The complementary estimator as plain functions over arrays: the one implementation the
single vehicle (``flightcore/estimator.py``'s :class:`ComplementaryEstimator`, a thin
wrapper) and the batch kernel (``tools/batch/kernel.py``) both run.

The filters themselves (attitude from the gyro with accelerometer levelling or GPS aiding,
heading from the magnetometer, the vertical third-order filter on the barometer, the
horizontal filter on the latency-corrected GPS) are described in
:class:`mavquad.flightcore.estimator.ComplementaryEstimator`'s docstring; this module is
that description written as arithmetic on index constants, in the order the class ran it
before it became a wrapper (bit for bit the same numbers).

Written with index access and ``math`` only, every function :func:`jitable`: it runs as
plain Python on lists (the reference, ``MAVQUAD_COMPILED=0``) and compiled by numba on
float64 arrays (``flightcore/compiled.py``'s ``estimator_update``, the batch kernel), with
the same bits (``tests/test_estimator.py``). Nothing here allocates.

Arrays:

- ``es`` (:data:`N_E` floats): the filter state, E_* below; flags are 0.0/1.0;
- ``hist`` (history_len·7 floats, row after row): a ring of (t, x, y, ẋ, ẏ, Sx, Sy), the
  estimates the GPS latency looks back into (``E_HI`` its next row);
- ``gn`` (:data:`N_G` floats): the gains (G_*: :class:`EstimatorGains`' fields in order,
  then g, the magnetic declination and 1/(acc_gate·g)), :func:`gains_array`;
- ``m`` (``records.N_M``): one tick's sensor samples (``records.M_*``);
- ``out`` (:data:`N_O` floats): the estimate (O_*), what ``StateEstimate`` holds.
"""

from __future__ import annotations

import math
from typing import Any

from mavquad.flightcore.laws.common import jitable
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
    M_GPS_X,
    M_GPS_Y,
    M_GX,
    M_GY,
    M_GZ,
    M_IMU,
    M_MAG,
    M_T,
)

_TWO_PI = 2.0 * math.pi
_EPS_S = 1e-6

# ---- the state (es)
N_E = 66
(E_PHI, E_TH, E_PSI, E_BGX, E_BGY, E_BGZ, E_P, E_Q, E_R, E_PHID, E_THD, E_PSID, E_CPHI,
 E_CTH, E_Z, E_VZ, E_BAZ, E_X, E_Y, E_VX, E_VY, E_AXE, E_AYE, E_AZE, E_SX, E_SY,
 E_ATT_INIT, E_IMU_ATTN, E_WARM, E_T_IMU0, E_N_IMU, E_T_IMU, E_MAG_INIT, E_T_MAG0, E_N_MAG,
 E_T_MAG, E_ALT_INIT, E_T_BARO0, E_T_BARO, E_POS_INIT, E_T_GPS0, E_T_GPS, E_T_GPS_MEAS,
 E_GPS_AID, E_GCPHI, E_GCTH, E_BASE, E_B_T, E_B_VX, E_B_VY, E_B_SX, E_B_SY, E_RLX, E_RLY,
 E_GALIGN, E_ELP, E_MALIGN, E_ATT_OK, E_ALT_OK, E_POS_OK, E_CHECK_T, E_HI, E_POS_RATIO,
 E_VEL_RATIO, E_HGT_RATIO, E_MAG_RATIO) = range(N_E)
"""E_BASE: 1.0 when the GPS-aiding base (E_B_*: a fix's time, velocity and specific-force
integral) is set."""

# ---- the gains (gn), EstimatorGains' fields in their order, then the vehicle's
GAIN_FIELDS = (
    "acc_tilt_gain", "acc_gate", "gps_tilt_gain", "gps_align_gain", "gps_tilt_max_rad",
    "mag_yaw_gain", "mag_align_gain", "align_threshold_rad", "align_tau_s", "gyro_bias_gain",
    "gyro_bias_max_rads", "baro_alt_gain", "baro_vel_gain", "baro_bias_gain", "gps_pos_gain",
    "gps_pos_vel_gain", "gps_vel_gain", "attitude_settle_s", "altitude_settle_s",
    "position_settle_s", "imu_timeout_s", "baro_timeout_s", "gps_timeout_s", "gps_gate_m",
    "gps_vel_gate_ms", "baro_gate_m", "mag_gate_rad",
)
N_G = len(GAIN_FIELDS) + 3
(G_ACC_TILT, G_ACC_GATE, G_GPS_TILT, G_GPS_ALIGN, G_GPS_TILT_MAX, G_MAG_YAW, G_MAG_ALIGN,
 G_ALIGN_THR, G_ALIGN_TAU, G_BIAS, G_BIAS_MAX, G_BARO_ALT, G_BARO_VEL, G_BARO_BIAS,
 G_GPS_POS, G_GPS_POS_VEL, G_GPS_VEL, G_ATT_SETTLE, G_ALT_SETTLE, G_POS_SETTLE, G_IMU_TO,
 G_BARO_TO, G_GPS_TO, G_GPS_GATE, G_GPS_VEL_GATE, G_BARO_GATE, G_MAG_GATE, G_GRAVITY,
 G_DECL, G_INV_GATE_G) = range(N_G)

# ---- the estimate (out)
N_O = 21
(O_X, O_Y, O_Z, O_VX, O_VY, O_VZ, O_PHI, O_TH, O_PSI, O_PHID, O_THD, O_PSID, O_P, O_Q,
 O_R, O_AXE, O_AYE, O_AZE, O_ATT_OK, O_ALT_OK, O_POS_OK) = range(N_O)

N_H = 7
"""Columns of the history ring: t, x, y, ẋ, ẏ, Sx, Sy."""


def gains_array(gains: Any, gravity_mss: float, mag_declination_rad: float) -> list[float]:
    """``gn`` from an :class:`~mavquad.flightcore.estimator.EstimatorGains`, the gravity
    the accelerometer reads at rest [m/s²] and the declination (positive east) [rad]."""
    gn = [float(getattr(gains, f)) for f in GAIN_FIELDS]
    gate = gains.acc_gate * gravity_mss
    gn += [float(gravity_mss), float(mag_declination_rad),
           1.0 / gate if gate > 0.0 else math.inf]
    return gn


@jitable
def reset(es: Any, hist: Any) -> None:
    """Forget everything (as after power-up): zeros, the next IMU sample initialises the
    attitude, no health deadline, an empty history."""
    for i in range(N_E):
        es[i] = 0.0
    es[E_IMU_ATTN] = 1.0
    es[E_CHECK_T] = math.inf
    for j in range(len(hist)):
        hist[j] = -math.inf if j % N_H == 0 else 0.0


@jitable
def wrap_turn(a: float) -> float:
    """Wrap an angle to (−π, π] (for angles already within a turn or two of it)."""
    while a > math.pi:
        a -= _TWO_PI
    while a <= -math.pi:
        a += _TWO_PI
    return a


@jitable
def aligning(active: float, err: float, threshold: float) -> float:
    """Hysteresis of the align gains: on above ``threshold``, off below half of it
    (1.0/0.0)."""
    if err > (0.5 * threshold if active != 0.0 else threshold):
        return 1.0
    return 0.0


@jitable
def update(es: Any, hist: Any, gn: Any, m: Any, dt_s: float, out: Any) -> None:
    """Predict by ``dt_s`` [s] with this tick's IMU sample (or the last one), then fuse the
    magnetometer, barometer and GPS samples of ``m``; the estimate into ``out``."""
    t = m[M_T]
    phi = es[E_PHI]
    th = es[E_TH]
    if m[M_IMU] != 0.0:
        if es[E_IMU_ATTN] != 0.0:  # first sample, or the first after a gap
            imu_back(es, gn, m[M_AX], m[M_AY], m[M_AZ], t)
            phi = es[E_PHI]
            th = es[E_TH]
        gx = m[M_GX]
        gy = m[M_GY]
        gz = m[M_GZ]
        ax = m[M_AX]
        ay = m[M_AY]
        az = m[M_AZ]
        p = gx - es[E_BGX]
        q = gy - es[E_BGY]
        r = gz - es[E_BGZ]
        psi = es[E_PSI]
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
        if es[E_GPS_AID] != 0.0:
            c_phi = es[E_GCPHI]
            c_th = es[E_GCTH]
        else:
            c_phi, c_th = level(es, gn, ax, ay, az, phi, th, sph, cph, t, dt_s)
        # specific force to NWU (rows of C), minus gravity and the vertical bias
        r12 = sph * sth
        r13 = cph * sth
        axe = cps * cth * ax + (cps * r12 - sps * cph) * ay + (cps * r13 + sps * sph) * az
        aye = sps * cth * ax + (sps * r12 + cps * cph) * ay + (sps * r13 - cps * sph) * az
        aze = -sth * ax + cth * sph * ay + cth * cph * az - gn[G_GRAVITY] - es[E_BAZ]
        es[E_P] = p
        es[E_Q] = q
        es[E_R] = r
        es[E_PHID] = phid
        es[E_THD] = thd
        es[E_PSID] = psid
        es[E_CPHI] = c_phi
        es[E_CTH] = c_th
        es[E_AXE] = axe
        es[E_AYE] = aye
        es[E_AZE] = aze
        es[E_T_IMU] = t
    else:
        if es[E_ATT_INIT] != 0.0 and t - es[E_T_IMU] > gn[G_IMU_TO]:
            imu_lost(es)
        phid = es[E_PHID]
        thd = es[E_THD]
        psid = es[E_PSID]
        c_phi = es[E_CPHI]
        c_th = es[E_CTH]
        axe = es[E_AXE]
        aye = es[E_AYE]
        aze = es[E_AZE]

    # ---- predict
    h = dt_s
    phi += (phid + c_phi) * h
    th += (thd + c_th) * h
    psi = es[E_PSI] + psid * h
    if psi > math.pi:
        psi -= _TWO_PI
    elif psi <= -math.pi:
        psi += _TWO_PI
    if phi > math.pi:
        phi -= _TWO_PI
    elif phi <= -math.pi:
        phi += _TWO_PI
    es[E_PHI] = phi
    es[E_TH] = th
    es[E_PSI] = psi
    hh = 0.5 * h * h
    vz = es[E_VZ]
    es[E_Z] += vz * h + aze * hh
    es[E_VZ] = vz + aze * h
    vx = es[E_VX]
    vy = es[E_VY]
    es[E_X] += vx * h + axe * hh
    es[E_Y] += vy * h + aye * hh
    es[E_VX] = vx + axe * h
    es[E_VY] = vy + aye * h
    es[E_SX] += axe * h
    es[E_SY] += aye * h

    # ---- fuse the slower sensors
    if m[M_MAG] != 0.0:
        fuse_mag(es, gn, m[M_BX], m[M_BY], m[M_BZ], t)
    if m[M_BARO] != 0.0:
        fuse_baro(es, gn, m[M_ALT], t)
    if m[M_GPS] != 0.0:
        fuse_gps(es, hist, gn, m[M_GPS_T], m[M_GPS_X], m[M_GPS_Y], m[M_GPS_VX], m[M_GPS_VY],
                 t)
    if t >= es[E_CHECK_T]:
        check_health(es, gn, t)

    # ---- history for the GPS latency
    i = int(es[E_HI])
    o = i * N_H
    hist[o] = t
    hist[o + 1] = es[E_X]
    hist[o + 2] = es[E_Y]
    hist[o + 3] = es[E_VX]
    hist[o + 4] = es[E_VY]
    hist[o + 5] = es[E_SX]
    hist[o + 6] = es[E_SY]
    i += 1
    es[E_HI] = 0.0 if i == _rows(hist) else float(i)

    out[O_X] = es[E_X]
    out[O_Y] = es[E_Y]
    out[O_Z] = es[E_Z]
    out[O_VX] = es[E_VX]
    out[O_VY] = es[E_VY]
    out[O_VZ] = es[E_VZ]
    out[O_PHI] = es[E_PHI]
    out[O_TH] = es[E_TH]
    out[O_PSI] = es[E_PSI]
    out[O_PHID] = phid
    out[O_THD] = thd
    out[O_PSID] = psid
    out[O_P] = es[E_P]
    out[O_Q] = es[E_Q]
    out[O_R] = es[E_R]
    out[O_AXE] = axe
    out[O_AYE] = aye
    out[O_AZE] = aze
    out[O_ATT_OK] = es[E_ATT_OK]
    out[O_ALT_OK] = es[E_ALT_OK]
    out[O_POS_OK] = es[E_POS_OK]


@jitable
def to_state(out: Any, x: Any) -> None:
    """The estimate ``out`` as the laws read it: ``x`` in the thesis's state layout X
    (eq. 2.53; ``records.IX`` …), what ``LawController`` builds from a ``StateEstimate``."""
    x[0] = out[O_X]
    x[1] = out[O_VX]
    x[2] = out[O_Y]
    x[3] = out[O_VY]
    x[4] = out[O_Z]
    x[5] = out[O_VZ]
    x[6] = out[O_PHI]
    x[7] = out[O_PHID]
    x[8] = out[O_TH]
    x[9] = out[O_THD]
    x[10] = out[O_PSI]
    x[11] = out[O_PSID]


@jitable
def _rows(hist: Any) -> int:
    """Rows of the history ring."""
    return len(hist) // N_H


# ------------------------------------------------------------------ attitude
@jitable
def init_attitude(es: Any, gn: Any, ax: float, ay: float, az: float, t: float) -> None:
    es[E_PHI] = math.atan2(ay, az)
    es[E_TH] = math.atan2(-ax, math.sqrt(ay * ay + az * az))
    es[E_ATT_INIT] = 1.0
    es[E_WARM] = 1.0
    es[E_T_IMU0] = t
    es[E_N_IMU] = 0.0
    es[E_CHECK_T] = min(es[E_CHECK_T], t + gn[G_ATT_SETTLE])


@jitable
def level(es: Any, gn: Any, ax: float, ay: float, az: float, phi: float, th: float,
          sph: float, cph: float, t: float, dt_s: float) -> tuple[float, float]:
    """Accelerometer levelling: the roll and pitch correction rates [rad/s]; also learns
    the gyro bias from them."""
    warm = es[E_WARM] != 0.0
    if warm:
        # during the settle time the tilt is the running mean of the accelerometer's,
        # and the gyro bias is not learned (the corrections are not small yet)
        es[E_N_IMU] += 1.0
        if t - es[E_T_IMU0] >= gn[G_ATT_SETTLE] or dt_s <= 0.0:
            warm = False
            es[E_WARM] = 0.0
    ayz = math.sqrt(ay * ay + az * az)
    w = 1.0 - abs(math.sqrt(ax * ax + ayz * ayz) - gn[G_GRAVITY]) * gn[G_INV_GATE_G]
    if w <= 0.0:
        return 0.0, 0.0
    e_phi = wrap_turn(math.atan2(ay, az) - phi)
    e_th = math.atan2(-ax, ayz) - th
    k = gn[G_ACC_TILT] * w
    if warm:
        k = max(k, 1.0 / (es[E_N_IMU] * dt_s))
        return k * e_phi, k * e_th
    # gyro bias: integral of the correction in body axes (φ̇ → p; ϑ̇ → q cφ, −r sφ)
    kb = gn[G_BIAS] * w * dt_s
    es[E_BGX] -= kb * e_phi
    kb *= e_th
    es[E_BGY] -= kb * cph
    es[E_BGZ] += kb * sph
    return k * e_phi, k * e_th


@jitable
def bias_step(es: Any, gn: Any, dbx: float, dby: float, dbz: float) -> None:
    """Subtract (dbx, dby, dbz) from the gyro bias and clamp it."""
    lim = gn[G_BIAS_MAX]
    es[E_BGX] = min(lim, max(-lim, es[E_BGX] - dbx))
    es[E_BGY] = min(lim, max(-lim, es[E_BGY] - dby))
    es[E_BGZ] = min(lim, max(-lim, es[E_BGZ] - dbz))


@jitable
def imu_back(es: Any, gn: Any, ax: float, ay: float, az: float, t: float) -> None:
    es[E_IMU_ATTN] = 0.0
    if es[E_ATT_INIT] == 0.0:
        init_attitude(es, gn, ax, ay, az, t)
    elif t - es[E_T_IMU0] >= gn[G_ATT_SETTLE]:
        es[E_ATT_OK] = 1.0  # after a gap: carry on from the predicted attitude
        es[E_CHECK_T] = min(es[E_CHECK_T], t + gn[G_IMU_TO])


@jitable
def imu_lost(es: Any) -> None:
    es[E_ATT_OK] = 0.0
    es[E_IMU_ATTN] = 1.0
    es[E_P] = 0.0
    es[E_Q] = 0.0
    es[E_R] = 0.0
    es[E_PHID] = 0.0
    es[E_THD] = 0.0
    es[E_PSID] = 0.0
    es[E_CPHI] = 0.0
    es[E_CTH] = 0.0
    es[E_AXE] = 0.0
    es[E_AYE] = 0.0
    es[E_AZE] = -es[E_BAZ]


@jitable
def fuse_mag(es: Any, gn: Any, bx: float, by: float, bz: float, t: float) -> None:
    phi = es[E_PHI]
    th = es[E_TH]
    sph = math.sin(phi)
    cph = math.cos(phi)
    sth = math.sin(th)
    cth = math.cos(th)
    mhx = cth * bx + sth * (sph * by + cph * bz)
    mhy = cph * by - sph * bz
    if mhx * mhx + mhy * mhy < 1e-12:
        return  # no horizontal field: no heading
    psi_m = -gn[G_DECL] - math.atan2(mhy, mhx)
    if es[E_MAG_INIT] == 0.0:
        es[E_MAG_INIT] = 1.0
        es[E_T_MAG0] = t
        es[E_T_MAG] = t
        es[E_N_MAG] = 1.0
        es[E_PSI] = wrap_turn(psi_m)
        return
    e = wrap_turn(psi_m - es[E_PSI])
    es[E_MAG_RATIO] = abs(e) / gn[G_MAG_GATE] if gn[G_MAG_GATE] > 0.0 else 0.0
    T = min(t - es[E_T_MAG], 1.0)
    es[E_T_MAG] = t
    es[E_N_MAG] += 1.0
    a = min(1.0, T / gn[G_ALIGN_TAU]) if gn[G_ALIGN_TAU] > 0.0 else 1.0
    es[E_ELP] += a * (e - es[E_ELP])
    al = aligning(es[E_MALIGN], abs(es[E_ELP]), gn[G_ALIGN_THR])
    es[E_MALIGN] = al
    alpha = (gn[G_MAG_ALIGN] if al != 0.0 else gn[G_MAG_YAW]) * T
    settling = t - es[E_T_MAG0] < gn[G_ATT_SETTLE]
    if settling:
        alpha = max(alpha, 1.0 / es[E_N_MAG])  # running mean while settling
    es[E_PSI] = wrap_turn(es[E_PSI] + min(alpha, 1.0) * e)
    if not (al != 0.0 or settling or es[E_WARM] != 0.0):
        # gyro bias from the heading correction (ψ̇ → p −sϑ, q sφ cϑ, r cφ cϑ)
        kb = gn[G_BIAS] * T * e
        bias_step(es, gn, -kb * sth, kb * sph * cth, kb * cph * cth)


# ------------------------------------------------------------------ altitude
@jitable
def fuse_baro(es: Any, gn: Any, alt_m: float, t: float) -> None:
    if es[E_ALT_INIT] == 0.0:
        es[E_ALT_INIT] = 1.0
        es[E_Z] = alt_m
        es[E_VZ] = 0.0
        es[E_T_BARO0] = t
        es[E_T_BARO] = t
        es[E_CHECK_T] = min(es[E_CHECK_T], t + gn[G_ALT_SETTLE])
        return
    T = t - es[E_T_BARO]
    es[E_T_BARO] = t
    e = alt_m - es[E_Z]
    es[E_HGT_RATIO] = abs(e) / gn[G_BARO_GATE] if gn[G_BARO_GATE] > 0.0 else 0.0
    es[E_Z] += min(1.0, gn[G_BARO_ALT] * T) * e
    es[E_VZ] += gn[G_BARO_VEL] * T * e
    es[E_BAZ] -= gn[G_BARO_BIAS] * T * e


# ------------------------------------------------------------------ position
@jitable
def estimate_at(es: Any, hist: Any, t_m: float,
                now: float) -> tuple[float, float, float, float, float, float]:
    """(x, y, ẋ, ẏ, Sx, Sy) as estimated at ``t_m`` (from the history ring)."""
    if t_m >= now - _EPS_S:
        return (es[E_X], es[E_Y], es[E_VX], es[E_VY], es[E_SX], es[E_SY])
    n = _rows(hist)
    j = (int(es[E_HI]) - 1) % n
    b = j * N_H
    for _ in range(n):
        b = j * N_H
        if hist[b] <= t_m + _EPS_S:
            break
        j = j - 1 if j > 0 else n - 1
    if hist[b] == -math.inf:  # no history yet
        return (es[E_X], es[E_Y], es[E_VX], es[E_VY], es[E_SX], es[E_SY])
    d = t_m - hist[b]  # 0 when the fix was measured on a tick, as the plant's are
    return (hist[b + 1] + hist[b + 3] * d, hist[b + 2] + hist[b + 4] * d, hist[b + 3],
            hist[b + 4], hist[b + 5] + es[E_AXE] * d, hist[b + 6] + es[E_AYE] * d)


@jitable
def fuse_gps(es: Any, hist: Any, gn: Any, t_m: float, px: float, py: float, gvx: float,
             gvy: float, now: float) -> None:
    lag = max(0.0, now - t_m)
    xm, ym, vxm, vym, sxm, sym = estimate_at(es, hist, t_m, now)
    if es[E_POS_INIT] == 0.0:
        es[E_T_GPS] = now
        es[E_POS_RATIO] = 0.0
        es[E_POS_INIT] = 1.0
        es[E_T_GPS0] = now
        es[E_T_GPS_MEAS] = t_m
        set_base(es, t_m, gvx, gvy, sxm, sym)
        es[E_CHECK_T] = min(es[E_CHECK_T], now + gn[G_POS_SETTLE])
        apply_xy(es, hist, px - xm, py - ym, gvx - vxm, gvy - vym, t_m, lag)
        return
    T = t_m - es[E_T_GPS_MEAS]
    if T <= 0.0:
        return  # not a new fix (or a frozen receiver): does not keep the position
    nx = px - xm
    ny = py - ym
    ratio = math.hypot(nx, ny) / gn[G_GPS_GATE] if gn[G_GPS_GATE] > 0.0 else 0.0
    es[E_POS_RATIO] = ratio
    if not ratio <= 1.0:  # a glitch (NaN too): rejected, the position is not kept
        return
    evx = gvx - vxm
    evy = gvy - vym
    if gn[G_GPS_VEL_GATE] > 0.0:
        es[E_VEL_RATIO] = math.hypot(evx, evy) / gn[G_GPS_VEL_GATE]
    es[E_T_GPS] = now
    es[E_T_GPS_MEAS] = t_m
    T = min(T, 1.0)
    kp = min(1.0, gn[G_GPS_POS] * T)
    kv = min(1.0, gn[G_GPS_VEL] * T)
    kpv = gn[G_GPS_POS_VEL] * T
    apply_xy(es, hist, kp * nx, kp * ny, kv * evx + kpv * nx, kv * evy + kpv * ny, t_m, lag)
    gps_tilt(es, gn, t_m, gvx, gvy, sxm, sym)


@jitable
def set_base(es: Any, t_m: float, vx: float, vy: float, sx: float, sy: float) -> None:
    es[E_BASE] = 1.0
    es[E_B_T] = t_m
    es[E_B_VX] = vx
    es[E_B_VY] = vy
    es[E_B_SX] = sx
    es[E_B_SY] = sy


@jitable
def apply_xy(es: Any, hist: Any, dx: float, dy: float, dvx: float, dvy: float, t_m: float,
             lag: float) -> None:
    """Apply corrections valid at ``t_m`` to the current estimate and to the history
    entries newer than ``t_m``."""
    es[E_X] += dx + dvx * lag
    es[E_Y] += dy + dvy * lag
    es[E_VX] += dvx
    es[E_VY] += dvy
    n = _rows(hist)
    j = (int(es[E_HI]) - 1) % n
    for _ in range(n):
        o = j * N_H
        tj = hist[o]
        if tj <= t_m + _EPS_S:
            break
        d = tj - t_m
        hist[o + 1] = hist[o + 1] + dx + dvx * d
        hist[o + 2] = hist[o + 2] + dy + dvy * d
        hist[o + 3] = hist[o + 3] + dvx
        hist[o + 4] = hist[o + 4] + dvy
        j = j - 1 if j > 0 else n - 1


@jitable
def gps_tilt(es: Any, gn: Any, t_m: float, gvx: float, gvy: float, sxm: float,
             sym: float) -> None:
    """GPS aiding of roll/pitch (see the class docstring): sets the held correction
    rates and learns the gyro bias from them."""
    had = es[E_BASE] != 0.0
    b_t = es[E_B_T]
    b_vx = es[E_B_VX]
    b_vy = es[E_B_VY]
    b_sx = es[E_B_SX]
    b_sy = es[E_B_SY]
    set_base(es, t_m, gvx, gvy, sxm, sym)
    if (not had or gn[G_GPS_TILT] <= 0.0 or es[E_ATT_INIT] == 0.0
            or es[E_WARM] != 0.0):
        return
    T = t_m - b_t
    if not 0.0 < T <= 1.0:
        return
    g = gn[G_GRAVITY]
    # mean acceleration error over the interval → tilt error (earth frame)
    rx = -((gvy - b_vy) - (sym - b_sy)) / (T * g)
    ry = ((gvx - b_vx) - (sxm - b_sx)) / (T * g)
    lim = gn[G_GPS_TILT_MAX]
    rx = min(lim, max(-lim, rx))
    ry = min(lim, max(-lim, ry))
    phi = es[E_PHI]
    th = es[E_TH]
    psi = es[E_PSI]
    cps = math.cos(psi)
    sps = math.sin(psi)
    cth = math.cos(th)
    sth = math.sin(th)
    if -1e-3 < cth < 1e-3:
        return
    rhx = cps * rx + sps * ry
    rhy = -sps * rx + cps * ry
    a = min(1.0, T / gn[G_ALIGN_TAU]) if gn[G_ALIGN_TAU] > 0.0 else 1.0
    es[E_RLX] += a * (rx - es[E_RLX])
    es[E_RLY] += a * (ry - es[E_RLY])
    al = aligning(es[E_GALIGN], math.hypot(es[E_RLX], es[E_RLY]), gn[G_ALIGN_THR])
    es[E_GALIGN] = al
    k = gn[G_GPS_ALIGN] if al != 0.0 else gn[G_GPS_TILT]
    es[E_GCPHI] = k * rhx / cth
    es[E_GCTH] = k * rhy
    es[E_GPS_AID] = 1.0
    if al != 0.0:
        return
    # the same rotation in body axes, Cᵀ·ρ (ρ_z = 0), drives the gyro bias
    cph = math.cos(phi)
    sph = math.sin(phi)
    kb = gn[G_BIAS] * T
    bias_step(es, gn, kb * cth * rhx, kb * (sph * sth * rhx + cph * rhy),
              kb * (cph * sth * rhx - sph * rhy))


@jitable
def gps_lost(es: Any) -> None:
    es[E_POS_OK] = 0.0
    es[E_POS_RATIO] = 0.0
    es[E_VEL_RATIO] = 0.0
    es[E_POS_INIT] = 0.0
    es[E_GPS_AID] = 0.0
    es[E_GCPHI] = 0.0
    es[E_GCTH] = 0.0
    es[E_RLX] = 0.0
    es[E_RLY] = 0.0
    es[E_GALIGN] = 0.0
    es[E_BASE] = 0.0


# ------------------------------------------------------------------ health
@jitable
def check_health(es: Any, gn: Any, t: float) -> None:
    """Update the *_OK flags; runs only when a deadline (E_CHECK_T) has passed."""
    nxt = math.inf
    if es[E_ATT_INIT] != 0.0:
        if t - es[E_T_IMU] > gn[G_IMU_TO]:
            es[E_ATT_OK] = 0.0
            es[E_IMU_ATTN] = 1.0
        elif t - es[E_T_IMU0] >= gn[G_ATT_SETTLE] - _EPS_S:
            es[E_ATT_OK] = 1.0
            nxt = min(nxt, es[E_T_IMU] + gn[G_IMU_TO])
        else:
            nxt = min(nxt, es[E_T_IMU0] + gn[G_ATT_SETTLE])
    if es[E_ALT_INIT] != 0.0:
        if t - es[E_T_BARO] > gn[G_BARO_TO]:
            es[E_ALT_OK] = 0.0
            es[E_ALT_INIT] = 0.0
        elif t - es[E_T_BARO0] >= gn[G_ALT_SETTLE] - _EPS_S:
            es[E_ALT_OK] = 1.0
            nxt = min(nxt, es[E_T_BARO] + gn[G_BARO_TO])
        else:
            nxt = min(nxt, es[E_T_BARO0] + gn[G_ALT_SETTLE])
    if es[E_POS_INIT] != 0.0:
        if t - es[E_T_GPS] > gn[G_GPS_TO]:
            gps_lost(es)
        elif t - es[E_T_GPS0] >= gn[G_POS_SETTLE] - _EPS_S:
            es[E_POS_OK] = 1.0
            nxt = min(nxt, es[E_T_GPS] + gn[G_GPS_TO])
        else:
            nxt = min(nxt, es[E_T_GPS0] + gn[G_POS_SETTLE])
    es[E_CHECK_T] = nxt
