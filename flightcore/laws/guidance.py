"""The flight modes' per-tick reference shaping as plain functions over floats and arrays:
the moving reference point (the "carrot") that chases a target, and the yaw target that
turns toward a CONDITION_YAW heading at its rate.

The modes (``flightcore/modes.py``: ``Shaper.step``, ``FlightController.advance_yaw``) call
these on Python lists; the vehicle core (``tools/vehicle_core.py``) calls the very same
functions, compiled, on numpy arrays, for the ticks in which a mode has nothing to decide.
Both give the same numbers bit for bit, which is why the horizontal distance is
``sqrt(dx² + dy²)`` and not ``math.hypot``: CPython's and numba's ``hypot`` differ in the
last bit for about one argument pair in a thousand (measured), ``sqrt`` is exact in both.
"""

from __future__ import annotations

import math
from typing import Any

from mavquad.flightcore.laws.common import jitable


@jitable
def shaper_step(pos: Any, vel: Any, acc: Any, tx: float, ty: float, tz: float, dt: float,
                speed_xy: float, speed_up: float, speed_dn: float, accel: float,
                vfx: float, vfy: float, vfz: float) -> None:
    """Move the reference point (``pos`` NWU [m], ``vel`` [m/s], ``acc`` [m/s²], three
    floats each, in place) one tick ``dt`` [s] toward the target (tx, ty, tz) NWU [m], or
    along the velocity feed-forward (vfx, vfy, vfz) [m/s] on the axes where the target is
    NaN; horizontal speed at most ``speed_xy``, vertical ``speed_up``/``speed_dn`` [m/s],
    acceleration ``accel`` [m/s²] per axis. The speed toward a target is the one that
    still lets it stop there, v = √(2·a·d), and it lands exactly on the target once
    within a step of it, at rest."""
    # settled on a fixed target: nothing to do (the common case, hover)
    if (tx == pos[0] and ty == pos[1] and tz == pos[2]
            and vel[0] == 0.0 and vel[1] == 0.0 and vel[2] == 0.0):
        acc[0] = 0.0
        acc[1] = 0.0
        acc[2] = 0.0
        return
    fin_x = math.isfinite(tx)
    fin_y = math.isfinite(ty)
    fin_z = math.isfinite(tz)
    wx = vfx
    wy = vfy
    dx = tx - pos[0] if fin_x else 0.0
    dy = ty - pos[1] if fin_y else 0.0
    dist = math.sqrt(dx * dx + dy * dy)
    if fin_x or fin_y:
        if dist > 1e-9:
            v = min(speed_xy, math.sqrt(2.0 * accel * dist), dist / dt)
            if fin_x:
                wx = v * dx / dist
            if fin_y:
                wy = v * dy / dist
        else:
            if fin_x:
                wx = 0.0
            if fin_y:
                wy = 0.0
    if fin_z:
        dz = tz - pos[2]
        lim = speed_up if dz > 0 else speed_dn
        wz = math.copysign(min(lim, math.sqrt(2.0 * accel * abs(dz)), abs(dz) / dt), dz)
    else:
        wz = max(-speed_dn, min(speed_up, vfz))
    dv_max = accel * dt
    for i in range(3):
        want = wx if i == 0 else wy if i == 1 else wz
        dv = max(-dv_max, min(dv_max, want - vel[i]))
        acc[i] = dv / dt
        vel[i] += dv
        pos[i] += vel[i] * dt
    for i in range(3):
        t = tx if i == 0 else ty if i == 1 else tz
        if math.isfinite(t) and abs(t - pos[i]) < 1e-6 and abs(vel[i]) < dv_max:
            pos[i] = t
            vel[i] = 0.0


@jitable
def advance_yaw(yaw: float, rate: float, target: float, target_rate: float,
                dt: float) -> tuple[float, bool]:
    """The yaw target [rad] one tick ``dt`` [s] on: toward ``target`` [rad] (a
    CONDITION_YAW heading; NaN: none) at ``max(|target_rate|, 0.1)`` [rad/s], the shorter
    way; without one, turned at ``rate`` [rad/s]. Returns (yaw, reached): ``reached`` when
    this tick arrives at ``target`` (the caller then forgets it)."""
    if math.isfinite(target):
        err = math.atan2(math.sin(target - yaw), math.cos(target - yaw))
        step = max(abs(target_rate), 0.1) * dt
        if abs(err) <= step:
            return yaw + err, True
        return yaw + math.copysign(step, err), False
    return yaw + rate * dt, False
