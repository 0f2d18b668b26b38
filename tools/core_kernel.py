"""The vehicle core's tick loop: one simulated vehicle flown for several 400 Hz ticks in one
compiled call, for the ticks in which nothing but the flight core has work to do.

This file is a template (as ``tools/batch/kernel.py``): :mod:`mavquad.vehicle_core` writes
one copy per law (the ``from mavquad.flightcore.laws import pid as law`` line rewritten
to the law's module) into the cache directory, named by a hash of the sources, and
compiles its :func:`coast` with numba's disk cache. The plain-Python tick
(``tools/simulation.py`` ``Simulation.tick`` → ``FlightController.tick`` → ``Plant.step``)
stays the reference: a coasted tick computes what that tick computes, in its order, with
the same functions, bit for bit (``tests/test_vehicle_core.py`` flies both side by side).

One tick, in ``Simulation.tick``'s order, for a vehicle armed and in the air, flying a
shaped position reference (``flightcore/modes.py``'s GUIDED, AUTO, RTL and LAND, through
``flightcore/coast.py``'s ``program``):

1. the sensors (``sim_plant/sensor_core.py`` ``sample``), with the IMU reading the plant's
   last step outputs; the latest sample of each sensor is kept in ``last``;
2. the estimator (``flightcore/laws/estimation.py`` ``update``);
3. the mode's reference: the moving point (``laws/guidance.py`` ``shaper_step``) toward the
   program's target (whose x, y or z may follow the point, as RTL's climb and AUTO's
   take-off and landing approach do), the yaw target (``advance_yaw``); the step shaper's jump test
   (``flightcore/step_shaping.py``: a reference that moves smoothly passes unshaped);
4. the law (the template's ``law``) and the mixer (``laws/mixer.py``);
5. the supervisor's three checks (``flightcore/supervisor.py``), the flight statistics;
6. the land detector's quiet timer (``flightcore/land_detector.py``);
7. the motors' clamp and the plant's RK4 step (``sim_plant/fast_dynamics.py``); the
   pack's drain is recorded for the shell to replay (``Plant.step``'s battery step).

Where the reference path would decide something (a guard), the call ends and the shell
runs that tick in Python:

- **before a tick** (``WHY_DUE``): a tick whose time reaches the program's stop time (a
  mode's timer), its guided timeout or the battery sensor's next reading;
- **inside a tick** (``WHY_GUARD``): the estimate reaching a mode's threshold (a waypoint's
  radius, a take-off or climb height, a landing point, a descent's height band, a yaw
  target; the moving point the take-off height), the position estimate lost in LAND, a
  supervisor stop, a confirmed landing, a touchdown. The tick's state is then
  half-written: the shell restores the copy taken when the call began and coasts again
  the ticks before it (the same arithmetic gives the same numbers), then runs that tick
  in Python;
- **after a tick** (``WHY_AFTER``): its end time reaching the next telemetry due time, its
  time the fence or EKF check's (the shell runs the tick's checks after it,
  ``FlightController.checks``: they act from the next tick on), or a GPS fix the onboard
  log records.

The guards are conservative where an expression differs from the mode's own (a
waypoint's distance): they may hand a tick to Python that it would not have needed,
never the reverse.
"""

from __future__ import annotations

import math

import numpy as np

from mavquad.flightcore.coast import (
    IO_AIR,
    IO_B0,
    IO_FLAGS,
    IO_K,
    IO_M1,
    IO_M2,
    IO_M3,
    IO_M4,
    IO_NB,
    IO_PHID,
    IO_SAT,
    IO_THD,
    IO_U1,
    IO_U2,
    IO_U3,
    IO_U4,
    IO_WHY,
    NB_MAX,
    P_AX,
    P_BATT_NEXT,
    P_BDT,
    P_BSTEP,
    P_DESC_LOW,
    P_DESC_ON,
    P_DT,
    P_FFX,
    P_FFY,
    P_FFZ,
    P_FOLLOW_XY,
    P_FOLLOW_Z,
    P_G_H2,
    P_G_HX,
    P_G_HY,
    P_G_POS_OK,
    P_G_R2,
    P_G_RX,
    P_G_RY,
    P_G_RZ,
    P_G_SHZ,
    P_G_ZABOVE,
    P_HOME_Z,
    P_LAND_LOW,
    P_LAND_S,
    P_LAND_U1,
    P_LAND_VZ,
    P_LIMITED,
    P_MAX_TILT,
    P_MIX_B,
    P_MIX_D,
    P_PX,
    P_QUIET,
    P_REF_YAW_RATE,
    P_SACC,
    P_SDN,
    P_SEND_AT,
    P_SS_JUMP_M,
    P_SS_JUMP_RAD,
    P_SS_ON,
    P_SS_PX,
    P_SS_PY,
    P_SS_PZ,
    P_SS_YAW,
    P_STAMP,
    P_STOP_ON_GPS,
    P_SUP,
    P_SUP_COS,
    P_SUP_RATE,
    P_SXY,
    P_T_AFTER,
    P_T_STOP,
    P_TIMEOUT,
    P_TX,
    P_TY,
    P_TZ,
    P_VX,
    P_W2MAX,
    P_W2MIN,
    P_WC0,
    P_WC1,
    P_WC2,
    P_WC3,
    P_WMAX,
    P_WMIN,
    P_YAW,
    P_YAW_ALWAYS,
    P_YAW_RATE,
    P_YAW_TGT,
    P_YAW_TGT_RATE,
    WHY_AFTER,
    WHY_BUDGET,
    WHY_DUE,
    WHY_GUARD,
)
from mavquad.flightcore.laws import estimation as est
from mavquad.flightcore.laws import guidance
from mavquad.flightcore.laws import pid as law
from mavquad.flightcore.laws.mixer import mix
from mavquad.flightcore.laws.records import (
    M_ALT,
    M_BARO,
    M_BX,
    M_GPS,
    M_GPS_EPV,
    M_GPS_T,
    M_GX,
    M_IMU,
    M_MAG,
    M_TEMP,
    N_R,
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_XYPOS,
    R_Y,
    R_YAW,
    R_YAW_RATE,
    R_Z,
    R_ZPOS,
)
from mavquad.sim_plant import sensor_core as sens
from mavquad.sim_plant.fast_dynamics import rk4_step_fast

EPS_S = sens.EPS_S


def _keep(arrays, srng, bf, bi, restore):
    """Copy the call's mutable state (``arrays``, float64, then the generators ``srng``)
    into the flat copies ``bf``/``bi``, or back from them where ``restore``."""
    o = 0
    n = srng.shape[1]
    if restore:
        for a in arrays:
            a[:] = bf[o:o + a.shape[0]]
            o += a.shape[0]
        for i in range(srng.shape[0]):
            srng[i, :] = bi[i * n:(i + 1) * n]
    else:
        for a in arrays:
            bf[o:o + a.shape[0]] = a
            o += a.shape[0]
        for i in range(srng.shape[0]):
            bi[i * n:(i + 1) * n] = srng[i, :]


def coast(n0, n_max, restore, c, s, w, cmd, tau, eff, ext, acc, sp, sst, srng, sq, meas,
          es, hist, gn, eo, g, st, stf, mdl, p, io, last, bf, bi):
    """Fly up to ``n_max`` ticks from plant step ``n0``; see the module docstring.

    Plant: ``c`` its packed coefficients, ``s`` state, ``w`` rotor speeds, ``cmd`` the
    clamped commands, ``tau`` the rotor lag [s], ``eff``/``ext`` motor efficiencies and
    external force and torque, ``acc`` its step outputs (accel NWU, body rates, specific
    force). Sensors: ``sp``, ``sst``, ``srng``, ``sq``, ``meas`` (``sensor_core``). The
    estimator: ``es``, ``hist``, ``gn``, ``eo``. The law's gains, state and model as (1,)
    records ``g``, ``st``, ``mdl`` (``stf``: the state's fields as a float64 view).
    ``p`` the program (P_*), ``io`` the outputs (IO_*),
    ``last`` the latest sample of each sensor (the M_* layout, the flags holding the
    sample's time, or −1). ``bf``, ``bi`` the copy taken at entry; ``restore``
    1: start from that copy instead (after a guard) and take none."""
    _keep((s, w, cmd, acc, sst, sq, es, hist, eo, p, last, stf), srng, bf, bi, restore)
    gr = g[0]
    sr = st[0]
    mr = mdl[0]
    dt = p[P_DT]
    h = dt
    max_tilt = p[P_MAX_TILT]
    mix_b = p[P_MIX_B]
    mix_d = p[P_MIX_D]
    w2min = p[P_W2MIN]
    w2max = p[P_W2MAX]
    wmin = p[P_WMIN]
    wmax = p[P_WMAX]
    sup_cos = p[P_SUP_COS]
    sup_rate = p[P_SUP_RATE]
    land_u1 = p[P_LAND_U1]
    land_vz = p[P_LAND_VZ]
    land_s = p[P_LAND_S]
    quiet = p[P_QUIET]
    yaw = p[P_YAW]
    yaw_always = p[P_YAW_ALWAYS] != 0.0
    limited = p[P_LIMITED] != 0.0
    wc0 = p[P_WC0]
    wc1 = p[P_WC1]
    wc2 = p[P_WC2]
    wc3 = p[P_WC3]
    bdt = p[P_BDT]
    bstep = p[P_BSTEP]
    stop_gps = p[P_STOP_ON_GPS] != 0.0
    ss_on = p[P_SS_ON] != 0.0
    ss_x = p[P_SS_PX]
    ss_y = p[P_SS_PY]
    ss_z = p[P_SS_PZ]
    ss_yaw = p[P_SS_YAW]
    ss_jm = p[P_SS_JUMP_M]
    ss_jr = p[P_SS_JUMP_RAD]
    follow_xy = p[P_FOLLOW_XY] != 0.0
    follow_z = p[P_FOLLOW_Z] != 0.0
    pos_ok_guard = p[P_G_POS_OK] != 0.0
    desc_on = p[P_DESC_ON] != 0.0
    home_z = p[P_HOME_Z]
    land_low = p[P_LAND_LOW]
    desc_low = p[P_DESC_LOW] != 0.0
    pos = p[P_PX:P_PX + 3]
    vel = p[P_VX:P_VX + 3]
    accr = p[P_AX:P_AX + 3]
    rates = acc[3:6]  # (the IMU reads the plant's last step outputs: views, kept current)
    sf = acc[6:9]
    x = s.copy()
    r = np.zeros(N_R)
    r[R_ZPOS] = 1.0
    r[R_XYPOS] = 1.0
    r[R_YAW_RATE] = p[P_REF_YAW_RATE]
    air = 0
    sat = 0
    nb = 0
    why = WHY_BUDGET
    u1 = u2 = u3 = u4 = phid = thd = 0.0
    m1 = m2 = m3 = m4 = 0.0
    flags = 0
    k = 0
    while True:
        t = (n0 + k) * h
        if k >= n_max:
            why = WHY_BUDGET
            break
        if (t + EPS_S >= p[P_BATT_NEXT] or t >= p[P_T_STOP]
                or t - p[P_STAMP] > p[P_TIMEOUT] or nb >= NB_MAX):
            why = WHY_DUE
            break
        # ---- 1 sensors (after the last plant step)
        sens.sample(sp, sst, srng, sq, t, s, rates, sf, meas)
        got_gps = meas[M_GPS] != 0.0
        if meas[M_IMU] != 0.0:
            last[M_IMU] = t
            for j in range(6):
                last[M_GX + j] = meas[M_GX + j]
        if meas[M_MAG] != 0.0:
            last[M_MAG] = t
            for j in range(3):
                last[M_BX + j] = meas[M_BX + j]
        if meas[M_BARO] != 0.0:
            last[M_BARO] = t
            for j in range(M_ALT, M_TEMP + 1):
                last[j] = meas[j]
        if got_gps:
            last[M_GPS] = t
            for j in range(M_GPS_T, M_GPS_EPV + 1):
                last[j] = meas[j]
        # ---- 2 estimator
        est.update(es, hist, gn, meas, dt, eo)
        # ---- 3 the mode's reference (guards first: they decide nothing here)
        if eo[est.O_Z] >= p[P_G_ZABOVE]:
            why = WHY_GUARD
            break
        dx = eo[est.O_X] - p[P_G_RX]
        dy = eo[est.O_Y] - p[P_G_RY]
        dz = eo[est.O_Z] - p[P_G_RZ]
        if dx * dx + dy * dy + dz * dz <= p[P_G_R2]:
            why = WHY_GUARD
            break
        dx = eo[est.O_X] - p[P_G_HX]
        dy = eo[est.O_Y] - p[P_G_HY]
        if dx * dx + dy * dy <= p[P_G_H2]:
            why = WHY_GUARD
            break
        if pos_ok_guard and eo[est.O_POS_OK] == 0.0:
            why = WHY_GUARD
            break
        if desc_on and (eo[est.O_Z] - home_z < land_low) != desc_low:
            why = WHY_GUARD
            break
        if yaw_always or math.isfinite(p[P_YAW_TGT]):
            yaw, reached = guidance.advance_yaw(yaw, p[P_YAW_RATE], p[P_YAW_TGT],
                                                p[P_YAW_TGT_RATE], dt)
            if reached:
                why = WHY_GUARD
                break
        tx = pos[0] if follow_xy else p[P_TX]
        ty = pos[1] if follow_xy else p[P_TY]
        tz = pos[2] if follow_z else p[P_TZ]
        guidance.shaper_step(pos, vel, accr, tx, ty, tz, dt, p[P_SXY], p[P_SUP], p[P_SDN],
                             p[P_SACC], p[P_FFX], p[P_FFY], p[P_FFZ])
        if pos[2] >= p[P_G_SHZ]:
            why = WHY_GUARD
            break
        r[R_X] = pos[0]
        r[R_Y] = pos[1]
        r[R_Z] = pos[2]
        r[R_VX] = vel[0]
        r[R_VY] = vel[1]
        r[R_VZ] = vel[2]
        r[R_AX] = accr[0]
        r[R_AY] = accr[1]
        r[R_AZ] = accr[2]
        r[R_YAW] = yaw
        if ss_on:  # the step shaper's test for a jump (StepShaper.shape): Python's then
            if not (abs(pos[0] - ss_x) + abs(pos[1] - ss_y) <= ss_jm
                    and abs(pos[2] - ss_z) <= ss_jm and abs(yaw - ss_yaw) <= ss_jr):
                why = WHY_GUARD
                break
            ss_x = pos[0]
            ss_y = pos[1]
            ss_z = pos[2]
            ss_yaw = yaw
        # ---- 4 law and mixer
        est.to_state(eo, x)
        wbar = wc0 + wc2 - wc1 - wc3
        u1, u2, u3, u4, phid, thd = law.update(gr, sr, mr, x, r, dt, wbar, max_tilt,
                                               limited)
        m1, m2, m3, m4, flags = mix(u1, u2, u3, u4, mix_b, mix_d, w2min, w2max)
        # ---- 5 supervisor (armed, in the air)
        if not math.isfinite(m1 + m2 + m3 + m4 + u1 + u2 + u3 + u4):
            why = WHY_GUARD
            break
        if not math.cos(eo[est.O_PHI]) * math.cos(eo[est.O_TH]) >= sup_cos:
            why = WHY_GUARD
            break
        if not max(abs(eo[est.O_P]), abs(eo[est.O_Q]), abs(eo[est.O_R])) <= sup_rate:
            why = WHY_GUARD
            break
        wc0 = m1
        wc1 = m2
        wc2 = m3
        wc3 = m4
        limited = flags != 0
        air += 1
        if limited:
            sat += 1
        # ---- 6 land detector
        if abs(eo[est.O_VZ]) < land_vz and u1 < land_u1:
            if math.isnan(quiet):
                quiet = t
            elif t - quiet > land_s:
                why = WHY_GUARD
                break
        else:
            quiet = math.nan
        # ---- 7 motors and plant
        cmd[0] = wmin if wc0 < wmin else wmax if wc0 > wmax else wc0
        cmd[1] = wmin if wc1 < wmin else wmax if wc1 > wmax else wc1
        cmd[2] = wmin if wc2 < wmin else wmax if wc2 > wmax else wc2
        cmd[3] = wmin if wc3 < wmin else wmax if wc3 > wmax else wc3
        rk4_step_fast(c, s, w, cmd, tau, h, eff, ext, acc)
        if s[4] < 0.0:  # a touchdown: Plant._touch_down's business
            why = WHY_GUARD
            break
        bdt += dt
        if bdt >= bstep:
            b0 = IO_B0 + 5 * nb
            io[b0] = bdt
            for j in range(4):
                io[b0 + 1 + j] = w[j]
            nb += 1
            bdt = 0.0
        k += 1
        if (n0 + k) * h >= p[P_SEND_AT] or t >= p[P_T_AFTER] or (got_gps and stop_gps):
            why = WHY_AFTER
            break
    io[IO_K] = k
    io[IO_WHY] = why
    io[IO_U1] = u1
    io[IO_U2] = u2
    io[IO_U3] = u3
    io[IO_U4] = u4
    io[IO_PHID] = phid
    io[IO_THD] = thd
    io[IO_M1] = m1
    io[IO_M2] = m2
    io[IO_M3] = m3
    io[IO_M4] = m4
    io[IO_FLAGS] = flags
    io[IO_AIR] = air
    io[IO_SAT] = sat
    io[IO_NB] = nb
    p[P_QUIET] = quiet
    p[P_YAW] = yaw
    p[P_LIMITED] = 1.0 if limited else 0.0
    p[P_WC0] = wc0
    p[P_WC1] = wc1
    p[P_WC2] = wc2
    p[P_WC3] = wc3
    p[P_BDT] = bdt
