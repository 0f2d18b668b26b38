"""The batch kernel: one ``prange`` launch flies a chunk of vehicles for all their ticks.

This file is a template: :mod:`mavquad.batch.compiled` writes one copy per law (the
``from mavquad.flightcore.laws import pid as law`` line below rewritten to the law's module)
into a cache directory named by a hash of this file, the laws and the plant kernel, and
imports it from there, so that numba's on-disk cache (``cache=True``) can never hand back
a kernel compiled from older sources (STYLE.md, "Stale cache").

Per tick and vehicle, in the single vehicle's order (tools/simulation.py Simulation.tick,
flightcore/flight_controller.py FlightController.tick, sim_plant/plant.py Plant.step):

1. perfect sensing: the estimate is the plant state, ψ wrapped to (−π, π] (as
   ``Plant.truth``); the body rates the supervisor checks are the plant kernel's
   (``rk4_step_fast``'s ``accel_out[3:6]`` arithmetic, as ``PerfectSensing``'s IMU);
   where the vehicle has W_FB_NOISE, that estimate plus the feedback noise
   (``mavquad.sim_plant.feedback_noise``: its own functions, its generator's state per vehicle,
   one noise step per tick as ``FeedbackNoiseEstimator.update``, one in the pre-roll);
2. the reference: the hold reference, the step reference from the step's time on; or,
   where the gain set shapes steps (SHP_ENABLE), the shaped reference of that tick,
   computed once per chunk and gain set by the flight controller's own
   ``StepShaper`` (it depends on time and the raw references only, not on the vehicle);
3. the law (``mavquad.flightcore.laws``) with Ω̄ of last tick's motor commands and the mixer's
   last saturation as ``hold``; the mixer (``mavquad.flightcore.laws.mixer.mix``);
4. the supervisor: a non-finite output, a tilt beyond SUP_TILT_MAX or a body rate beyond
   SUP_RATE_MAX stop the motors (and end the run);
5. the motors' clamp to [Ω_min, Ω_max] (a non-finite command stops that motor); the world
   (:func:`disturbance`, ``mavquad.sim_plant.environment.Environment.at``'s arithmetic); the plant
   (``mavquad.sim_plant.fast_dynamics.rk4_advance_lag_fast``: the plant's own RK4 step, compiled
   from ``mavquad.sim_plant.dynamics.rk4_advance_lag``, without the IMU outputs the batch does not
   read, the rotor lag's factor computed once a flight); a touchdown zeroes the state as
   ``Plant._touch_down`` does;
6. the run's checks (tools/step.py ``run_scenario``'s ``check``) and the streamed metrics.

Speed (``mavquad bench``'s batch figures): the tick loop creates no array view and calls
nothing that counts references (the plant, the laws and :func:`disturbance` are compiled
with ``_nrt=False``; they allocate nothing). numba's reference counts are atomic
increments on the *parent* array, which two threads' vehicles share: views a tick cost
about a fifth of the kernel's time before they went. A world without gusts, impulse or
wind is its constant force, set once. ``fly`` releases the GIL: the engine sets up the
next chunk in Python while this one flies.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mavquad.batch.layout import (
    A_CHAT_N,
    A_CHAT_SUM,
    A_DIST_LAST_OUT,
    A_DIST_PEAK,
    A_LAST,
    A_LAST_OUT,
    A_LO,
    A_MIN_COS,
    A_REACHED,
    A_SAT,
    A_SQ_SUM,
    A_SS_SUM,
    A_UP,
    A_YMAX,
    BOX_XY,
    BOX_Z,
    C_DRAG,
    C_DT,
    C_FX0,
    C_FY0,
    C_FZ0,
    C_GUST_DUR,
    C_HOLD0,
    C_IMP_T0,
    C_IMP_T1,
    C_KWIND,
    C_MAX_TILT,
    C_MIX_B,
    C_MIX_D,
    C_SUP_RATE,
    C_SUP_TILT_COS,
    C_T_STEP,
    C_TAU,
    C_TURB,
    C_W2MAX,
    C_W2MIN,
    C_W_HOVER,
    C_WIND_X,
    C_WIND_Y,
    C_WMAX,
    C_WMIN,
    NONFINITE_STATE,
    OK,
    PRE_ROLL,
    SUP_NONFINITE,
    SUP_RATE,
    SUP_TILT,
    TILT,
    W_FB_NOISE,
    W_GUST,
    W_IMPULSE,
    W_NOISY,
    W_WIND,
)
from mavquad.flightcore.laws import common
from mavquad.flightcore.laws import estimation as est
from mavquad.flightcore.laws import pid as law
from mavquad.flightcore.laws.mixer import mix
from mavquad.flightcore.laws.records import IPHI, IPSI, ITH, IX, IY, IZ, N_M, N_R
from mavquad.sim_plant import feedback_noise as fbn
from mavquad.sim_plant import sensor_core as sens
from mavquad.sim_plant.environment import WIND_TURB_TC_S as TURB_TC_S
from mavquad.sim_plant.fast_dynamics import body_rates_fast as plant_body_rates
from mavquad.sim_plant.fast_dynamics import (
    rk4_advance_lag_fast,
    rk4_step_fast,
    rotor_lag_factor_fast,
)

common.make_jitable()



@njit(cache=True, fastmath=False, _nrt=False)
def disturbance(cfg, world, gusts, n_gusts, gauss, turb, imp, t, ext, k_gauss):
    """``Environment.at(t)`` for one vehicle, into ``ext`` (Fx, Fy, Fz NWU [N], τ [N m]):
    constant force, gusts (1 − cos pulses, precomputed times and forces), the scenario's
    impulse and the wind drag of mean wind + turbulence (first-order, ``gauss`` the
    vehicle's own pre-drawn standard normals, ``turb`` = (x, y, last t)); ``imp`` the
    impulse's (Fx, Fy, Fz, τx, τy, τz). Returns the number of normals used so far."""
    fx = cfg[C_FX0]
    fy = cfg[C_FY0]
    fz = cfg[C_FZ0]
    tx = 0.0
    ty = 0.0
    tz = 0.0
    if world & W_GUST:
        dur = cfg[C_GUST_DUR]
        for j in range(n_gusts):
            t0 = gusts[j, 0]
            if t0 <= t < t0 + dur:
                k = 0.5 * (1.0 - math.cos(2.0 * math.pi * (t - t0) / dur))
                fx += k * gusts[j, 1]
                fy += k * gusts[j, 2]
                fz += k * gusts[j, 3]
    if world & W_IMPULSE:
        if cfg[C_IMP_T0] <= t < cfg[C_IMP_T1]:
            fx += imp[0]
            fy += imp[1]
            fz += imp[2]
            tx += imp[3]
            ty += imp[4]
            tz += imp[5]
    if world & W_WIND:
        wx = cfg[C_WIND_X]
        wy = cfg[C_WIND_Y]
        sigma = cfg[C_TURB]
        if sigma > 0.0:
            dt = t - turb[2] if turb[2] >= 0.0 else 0.0
            turb[2] = t
            if dt > 0.0:
                a = math.exp(-dt / TURB_TC_S)
                s = sigma * math.sqrt(1.0 - a * a)
                turb[0] = a * turb[0] + s * gauss[k_gauss]
                turb[1] = a * turb[1] + s * gauss[k_gauss + 1]
                k_gauss += 2
            wx += turb[0]
            wy += turb[1]
        if sigma > 0.0:
            k = cfg[C_DRAG] * math.hypot(wx, wy)
        else:  # (constant: computed by CPython's hypot, bit for bit the single vehicle's)
            k = cfg[C_KWIND]
        fx += k * wx
        fy += k * wy
    ext[0] = fx
    ext[1] = fy
    ext[2] = fz
    ext[3] = tx
    ext[4] = ty
    ext[5] = tz
    return k_gauss


@njit(cache=True, fastmath=False, _nrt=False)
def body_rates(s, rates):
    """(p, q, r) FLU [rad/s] from the Euler rates: ``rk4_step_fast``'s ``accel_out[3:6]``
    (the plant's own ``dynamics.body_rates``)."""
    phi = s[6]
    th = s[8]
    p, q, r = plant_body_rates(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                               s[7], s[9], s[11])
    rates[0] = p
    rates[1] = q
    rates[2] = r


@njit(cache=True, fastmath=False)
def fly_one(i, coef, cfg, eff, gains, lstate, model, s0, w0, rates0, ref_hold, ref_step,
            tab_of, world, gusts, n_gusts, gauss, impulse, fb_seed, fb_coef, nz_sp, nz_st,
            nz_rng, nz_q, nz_gn, imu0, n_hist, pre_max, ref_tab, n_settle, n_meas, axis, step, pre,
            dist_t, n_ss, acc, why, why_k, why_v, traj, traj_slot, n_pre_out):
    """Fly vehicle ``i`` (arguments: :func:`fly`)."""
    c = coef[i]
    f = cfg[i]
    g = gains[i]
    st = lstate[i]
    mdl = model[i]
    e = eff[i]
    s = s0[i].copy()
    omega = w0[i].copy()
    rates = rates0[i].copy()
    x = np.empty(12)
    r = np.empty(N_R)  # this tick's reference (a copy: a view a tick would cost atomics)
    cmd = np.empty(4)
    ext = np.zeros(6)
    imp = impulse[i]
    turb = np.zeros(3)  # (the pre-roll's Environment.at(0) set its last time to 0)
    a = acc[i]
    gs = gusts[i]
    ng = n_gusts[i]
    gv = gauss[i]
    wv = world[i]
    dt = f[C_DT]
    h = dt
    half = 0.5 * dt
    t_step = f[C_T_STEP]
    max_tilt = f[C_MAX_TILT]
    mix_b = f[C_MIX_B]
    mix_d = f[C_MIX_D]
    w2min = f[C_W2MIN]
    w2max = f[C_W2MAX]
    wmin = f[C_WMIN]
    wmax = f[C_WMAX]
    kh = rotor_lag_factor_fast(f[C_TAU], h)  # (the plant's own, once a flight)
    sup_cos = f[C_SUP_TILT_COS]
    sup_rate = f[C_SUP_RATE]
    w_lo = wmin + 1e-6
    w_hi = wmax - 1e-6
    cos_lim = math.cos(1.2)  # tools/step.py TILT_LIMIT_RAD
    law.reset(st)
    wc0 = 0.0  # the supervisor's last output (disarmed before the first tick: zeros)
    wc1 = 0.0
    wc2 = 0.0
    wc3 = 0.0
    limited = f[C_HOLD0] != 0.0  # the disarmed pre-roll tick's mixer saturation
    pw0 = 0.0
    pw1 = 0.0
    pw2 = 0.0
    pw3 = 0.0
    n_steps = 1  # the pre-roll's one plant step (perfect sensing is ready at once)
    k_gauss = 0
    slot = traj_slot[i]
    tab = tab_of[i]
    have_rates = True  # ``rates`` holds this state's body rates
    ct = math.cos(s[IPHI]) * math.cos(s[ITH])  # cos φ·cos ϑ of the present state
    a[A_LO] = -1.0
    a[A_UP] = -1.0
    a[A_REACHED] = 0.0
    a[A_LAST_OUT] = -1.0
    a[A_YMAX] = -np.inf
    a[A_SS_SUM] = 0.0
    a[A_SQ_SUM] = 0.0
    a[A_DIST_PEAK] = -1.0
    a[A_DIST_LAST_OUT] = -1.0
    a[A_SAT] = 0.0
    a[A_MIN_COS] = np.inf
    a[A_CHAT_SUM] = 0.0
    a[A_CHAT_N] = 0.0
    a[A_LAST] = -1.0
    why[i] = OK
    noisy = (wv & W_FB_NOISE) != 0
    # a world without gusts, impulse or wind is the constant force alone: set once
    varying = (wv & (W_GUST | W_IMPULSE | W_WIND)) != 0
    ext[0] = f[C_FX0]
    ext[1] = f[C_FY0]
    ext[2] = f[C_FZ0]
    fst = fb_seed[i].copy()
    fc = fb_coef[i]
    fa = fc[0]  # (the rows as views once: a view a tick would cost atomics)
    fb = fc[1]
    fbias = np.zeros(12)
    fn = np.zeros(12)
    fw = np.zeros(12)
    if noisy:  # FeedbackNoiseEstimator: built (reset), then the pre-roll's update
        fbn.start(fst, fc[2], fc[3], fbias, fn, fw)
        fbn.advance(fst, fa, fb, fn, fw)
    # ---- noisy sensing: the sensor models and the estimator (run_scenario's pre-roll:
    # disarmed, the plant held at its start and stepped at the hover speed each tick,
    # until the estimate is ready)
    sensed = (wv & W_NOISY) != 0
    sp = nz_sp[i]
    gn = nz_gn[i]
    sst = nz_st[i].copy()
    srng = nz_rng[i].copy()
    sq = nz_q[i].copy()
    es = np.zeros(est.N_E)
    hist = np.zeros(n_hist * est.N_H)
    meas = np.zeros(N_M)
    eo = np.zeros(est.N_O)
    out9 = np.zeros(9)
    imu_r = np.zeros(3)
    imu_f = np.zeros(3)
    if sensed:
        est.reset(es, hist)
        for j in range(3):
            imu_r[j] = imu0[i, j]
            imu_f[j] = imu0[i, 3 + j]
        hover = np.empty(4)
        hover[:] = f[C_W_HOVER]
        tau = f[C_TAU]
        s_hold = s.copy()
        n_steps = 0
        while not (eo[est.O_ATT_OK] != 0.0 and eo[est.O_ALT_OK] != 0.0
                   and eo[est.O_POS_OK] != 0.0):
            if n_steps >= pre_max:
                why[i] = PRE_ROLL
                why_k[i] = -n_settle
                n_pre_out[i] = n_steps
                return
            t = n_steps * h
            sens.sample(sp, sst, srng, sq, t, s, imu_r, imu_f, meas)
            est.update(es, hist, gn, meas, dt, eo)
            if varying:
                k_gauss = disturbance(f, wv, gs, ng, gv, turb, imp, t, ext, k_gauss)
            rk4_step_fast(c, s, omega, hover, tau, h, e, ext, out9)
            for j in range(3):
                imu_r[j] = out9[3 + j]
                imu_f[j] = out9[6 + j]
            for j in range(12):
                s[j] = s_hold[j]
            n_steps += 1
    n_pre_out[i] = n_steps
    n_total = n_settle + n_meas
    for k in range(n_total + 1):
        km = k - n_settle  # measured tick index (0: the state at the step)
        if km >= 0:
            # ---- metrics of the state after tick k (km = 0: after the settle)
            yk = s[axis] - pre
            ek = step - yk
            if a[A_LO] < 0.0 and yk - 0.1 * step >= 0.0:
                a[A_LO] = km
            if a[A_UP] < 0.0 and yk - 0.9 * step >= 0.0:
                a[A_UP] = km
            if yk / step >= 0.9:
                a[A_REACHED] = 1.0
            outside = abs(yk / step - 1.0) >= 0.02
            if outside:
                a[A_LAST_OUT] = km
            if yk > a[A_YMAX]:
                a[A_YMAX] = yk
            if km > n_meas - n_ss:
                a[A_SS_SUM] += ek
            a[A_SQ_SUM] += ek * ek
            if dist_t >= 0.0 and km * dt >= dist_t:
                if abs(ek) > a[A_DIST_PEAK]:
                    a[A_DIST_PEAK] = abs(ek)
                if outside:
                    a[A_DIST_LAST_OUT] = km
            if ct < a[A_MIN_COS]:
                a[A_MIN_COS] = ct
            a[A_LAST] = km
            if slot >= 0:
                for j in range(12):
                    traj[slot, km, j] = s[j]
        if k == n_total:
            break
        t = n_steps * h
        # ---- 1 estimate (perfect sensing, or the sensors and the estimator)
        if sensed:
            sens.sample(sp, sst, srng, sq, t, s, imu_r, imu_f, meas)
            est.update(es, hist, gn, meas, dt, eo)
            est.to_state(eo, x)
            ct_est = math.cos(x[IPHI]) * math.cos(x[ITH])
        else:
            for j in range(12):
                x[j] = s[j]
            x[IPSI] = common.wrap_pi(s[IPSI])
            ct_est = ct
        if noisy:
            fbn.advance(fst, fa, fb, fn, fw)
            fbn.apply(x, fbias, fn)
            ct_est = math.cos(x[IPHI]) * math.cos(x[ITH])
        # ---- 2 reference, 3 law and mixer
        if tab >= 0:  # a shaped reference (flightcore/step_shaping.py), tick by tick
            for j in range(N_R):
                r[j] = ref_tab[tab, k, j]
        elif t >= t_step - half:
            for j in range(N_R):
                r[j] = ref_step[i, j]
        else:
            for j in range(N_R):
                r[j] = ref_hold[i, j]
        wbar = wc0 + wc2 - wc1 - wc3
        u1, u2, u3, u4, _phi_d, _theta_d = law.update(g, st, mdl, x, r, dt, wbar, max_tilt,
                                                      limited)
        m1, m2, m3, m4, flags = mix(u1, u2, u3, u4, mix_b, mix_d, w2min, w2max)
        limited = (flags & 1) != 0
        # ---- 4 supervisor (ct = cos φ·cos ϑ of this estimate)
        stop = OK
        if not math.isfinite(m1 + m2 + m3 + m4 + u1 + u2 + u3 + u4):
            stop = SUP_NONFINITE
        elif not ct_est >= sup_cos:
            stop = SUP_TILT
            why_v[i, 0] = math.acos(max(-1.0, min(1.0, ct_est)))
        elif sensed:  # the estimate's body rates (the gyro less its learned bias)
            rate = max(abs(eo[est.O_P]), abs(eo[est.O_Q]), abs(eo[est.O_R]))
            if not rate <= sup_rate:
                stop = SUP_RATE
                why_v[i, 0] = rate
        else:
            # |p| <= |φ̇| + |ψ̇|, |q|, |r| <= |ϑ̇| + |ψ̇|: the rates proper only near the limit
            if not have_rates and (abs(s[7]) + abs(s[11]) > sup_rate
                                   or abs(s[9]) + abs(s[11]) > sup_rate
                                   or not math.isfinite(s[7] + s[9] + s[11])):
                body_rates(s, rates)
                have_rates = True
            if have_rates:
                rate = max(abs(rates[0]), abs(rates[1]), abs(rates[2]))
                if not rate <= sup_rate:
                    stop = SUP_RATE
                    why_v[i, 0] = rate
        if stop == OK:
            wc0 = m1
            wc1 = m2
            wc2 = m3
            wc3 = m4
        else:
            wc0 = 0.0
            wc1 = 0.0
            wc2 = 0.0
            wc3 = 0.0
        # ---- 5 motors, world, plant
        fin = math.isfinite(wc0 + wc1 + wc2 + wc3)
        for j in range(4):
            v = wc0 if j == 0 else wc1 if j == 1 else wc2 if j == 2 else wc3
            if not fin and not math.isfinite(v):
                v = 0.0
            cmd[j] = wmin if v < wmin else wmax if v > wmax else v
        if varying:
            k_gauss = disturbance(f, wv, gs, ng, gv, turb, imp, t, ext, k_gauss)
        if sensed:  # (with what the IMU reads at the end of the step, as the plant's)
            rk4_step_fast(c, s, omega, cmd, f[C_TAU], h, e, ext, out9)
            for j in range(3):
                imu_r[j] = out9[3 + j]
                imu_f[j] = out9[6 + j]
        else:
            rk4_advance_lag_fast(c, s, omega, cmd, kh, h, e, ext)
        have_rates = False
        if s[IZ] < 0.0:  # Plant._touch_down: the ground stops the vehicle
            s[IZ] = 0.0
            s[1] = 0.0
            s[3] = 0.0
            s[5] = 0.0
            s[IPHI] = 0.0
            s[ITH] = 0.0
            s[7] = 0.0
            s[9] = 0.0
            s[11] = 0.0
        n_steps += 1
        ct = math.cos(s[IPHI]) * math.cos(s[ITH])
        if km >= 0:
            # ---- saturation and chatter of this tick's mixer output (tick km + 1)
            if limited or max(m1, m2, m3, m4) >= w_hi or min(m1, m2, m3, m4) <= w_lo:
                a[A_SAT] += 1.0
            if km >= 1:
                d0 = m1 - pw0
                d1 = m2 - pw1
                d2 = m3 - pw2
                d3 = m4 - pw3
                a[A_CHAT_SUM] += d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
                a[A_CHAT_N] += 4.0
        pw0 = m1
        pw1 = m2
        pw2 = m3
        pw3 = m4
        # ---- 6 the run's checks (tools/step.py run_scenario.check)
        tot = 0.0
        for j in range(12):
            tot += s[j]
        reason = OK
        if not math.isfinite(tot):
            reason = NONFINITE_STATE
        elif stop != OK:
            reason = stop
        elif ct < cos_lim:
            reason = TILT
            why_v[i, 0] = math.acos(max(-1.0, min(1.0, ct)))
        elif abs(s[IX]) > 1000.0 or abs(s[IY]) > 1000.0:
            reason = BOX_XY
            why_v[i, 0] = s[IX]
            why_v[i, 1] = s[IY]
        elif s[IZ] < 1.0 or s[IZ] > 100.0:
            reason = BOX_Z
            why_v[i, 0] = s[IZ]
        if reason != OK:
            why[i] = reason
            why_k[i] = k + 1 - n_settle  # ticks since the step (<= 0: in the settle)
            if km + 1 >= 0:
                if ct < a[A_MIN_COS]:
                    a[A_MIN_COS] = ct
                a[A_LAST] = km + 1
                if slot >= 0:
                    for j in range(12):
                        traj[slot, km + 1, j] = s[j]
            return


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def fly(coef, cfg, eff, gains, lstate, model, s0, w0, rates0, ref_hold, ref_step, tab_of,
        world, gusts, n_gusts, gauss, impulse, fb_seed, fb_coef, nz_sp, nz_st, nz_rng, nz_q,
        nz_gn, imu0, n_hist, pre_max, ref_tab, n_settle, n_meas, axis, step, pre, dist_t, n_ss, acc,
        why, why_k, why_v, traj, traj_slot, n_pre_out):
    """Fly every vehicle of a chunk through the settle and the measured ticks.

    Per vehicle i: ``coef[i]`` the plant (``fast_dynamics.pack_coefficients``), ``cfg[i]``
    the C_* columns, ``eff[i]`` motor efficiencies, ``gains[i]``/``lstate[i]``/``model[i]``
    the law's records, ``s0[i]``, ``w0[i]``, ``rates0[i]`` initial state, rotor speeds and
    body rates, ``ref_hold[i]``/``ref_step[i]`` the references (records.R_*), or where
    ``tab_of[i] >= 0`` the shaped reference ``ref_tab[tab_of[i], k]`` of tick k, ``world[i]``
    the W_* flags, ``gusts[i, :n_gusts[i]]`` (t0, Fx, Fy, Fz), ``gauss[i]`` its normals,
    ``impulse[i]`` the pulse's force and torque, ``fb_seed[i]`` (6 int64) and
    ``fb_coef[i]`` (4, 12) the feedback noise's generator state and coefficients
    (``mavquad.sim_plant.feedback_noise``; read where W_FB_NOISE); where W_NOISY the sensor
    models' parameters, state, generator and GPS queue (``nz_sp[i]``, ``nz_st[i]``,
    ``nz_rng[i]``, ``nz_q[i]``: ``mavquad.sim_plant.sensor_core``), the estimator's gains
    ``nz_gn[i]`` (``mavquad.flightcore.laws.estimation``, a history of ``n_hist`` rows), the IMU's
    first reading ``imu0[i]`` (body rates, specific force of the placed plant) and the
    pre-roll's limit ``pre_max`` in ticks. Outputs: ``acc[i]`` (A_*), ``why[i]``,
    ``why_k[i]``, ``why_v[i]`` (reason code, tick since the step, values), trajectories in
    ``traj[traj_slot[i]]`` where ``traj_slot[i] >= 0``, the pre-roll's ticks
    ``n_pre_out[i]``."""
    for i in prange(coef.shape[0]):
        fly_one(i, coef, cfg, eff, gains, lstate, model, s0, w0, rates0, ref_hold, ref_step,
                tab_of, world, gusts, n_gusts, gauss, impulse, fb_seed, fb_coef, nz_sp, nz_st,
                nz_rng, nz_q, nz_gn, imu0, n_hist, pre_max, ref_tab, n_settle, n_meas, axis, step,
                pre, dist_t, n_ss, acc, why, why_k, why_v, traj, traj_slot, n_pre_out)
