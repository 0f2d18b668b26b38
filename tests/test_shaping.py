"""Reference shaping: the time-optimal rest-to-rest plan (flightcore/laws/shaping.py), its
numba-compiled twin, and the stage between mode and controller (flightcore/step_shaping.py):
what it shapes, what it leaves alone, and the presets."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.laws.shaping import lag_step, plan, sample, z_limits
from mavquad.flightcore.params import ParamStore
from mavquad.flightcore.step_shaping import LAG_SPAN, SHAPING_TUNED, StepShaper
from mavquad.flightcore.types import Reference, XyMode, ZMode

DT = 1.0 / 400.0
CASES = [(10.0, 6.2, 6.2, 200.0), (-10.0, 8.5, 9.5, 50.0), (0.5, 90.0, 90.0, 15000.0),
         (-1.0, 10.5, 10.5, 150.0), (0.01, 90.0, 90.0, 100.0)]


@pytest.mark.parametrize(("step", "a_acc", "a_brk", "jerk"), CASES)
def test_plan_is_rest_to_rest_within_its_limits(step: float, a_acc: float, a_brk: float,
                                                jerk: float) -> None:
    pl = plan(step, a_acc, a_brk, jerk)
    duration = pl[6]
    t = np.linspace(0.0, duration, 4001)
    p, v, a = np.array([sample(pl, x) for x in t]).T
    assert p[-1] == pytest.approx(step, abs=1e-9 * abs(step))
    assert sample(pl, duration + 1.0) == (step, 0.0, 0.0)
    assert abs(v[-1]) < 1e-6 and abs(a[-1]) < 1e-3 * max(a_acc, a_brk)
    # monotonic towards the target, never beyond it
    assert np.all(np.diff(p) * math.copysign(1.0, step) >= -1e-12)
    assert np.all(np.abs(p) <= abs(step) * (1 + 1e-12))
    # the acceleration within its limits: speeding up with a_acc, braking with a_brk
    s = math.copysign(1.0, step)
    assert np.all(s * a <= a_acc * (1 + 1e-9)) and np.all(-s * a <= a_brk * (1 + 1e-9))
    assert np.all(np.abs(np.diff(a) / np.diff(t)) <= jerk * (1 + 1e-6))
    # velocity and position are the integrals of the acceleration
    assert np.allclose(np.cumsum((a[1:] + a[:-1]) / 2 * np.diff(t)), v[1:],
                       atol=1e-4 * np.max(np.abs(v)))
    # never faster than bang-bang without a jerk limit; one jerk ramp slower at most
    bang = math.sqrt(2 * abs(step) * (1 / a_acc + 1 / a_brk))
    assert bang <= duration <= bang + 2 * max(a_acc, a_brk) / jerk + 1e-12


def test_symmetric_plan_has_the_closed_form_duration() -> None:
    """With equal limits and a trapezoid of acceleration, D = V·(V/a + a/j), T = 2(V/a + a/j)."""
    d, a, j = 10.0, 6.0, 30.0
    v = (-(a * a / j) + math.sqrt((a * a / j) ** 2 + 4 * d * a)) / 2 * 1.0
    assert plan(d, a, a, j)[6] == pytest.approx(2 * (v / a + a / j), rel=1e-12)


def test_z_limits_swap_for_a_descent() -> None:
    assert z_limits(5.0, 8.0, 9.0) == (8.0, 9.0)
    assert z_limits(-5.0, 8.0, 9.0) == (9.0, 8.0)


def test_lag_step_is_the_exact_first_order_lag() -> None:
    tau, u, dt = 0.02, 3.0, 0.01
    p = v = a = 0.0
    for k in range(1, 51):
        p, v, a = lag_step(p, v, a, u, dt, tau)
        t = k * dt
        e = math.exp(-t / tau)
        assert a == pytest.approx(u * (1 - e), rel=1e-12)
        assert v == pytest.approx(u * (t - tau * (1 - e)), rel=1e-12)
        assert p == pytest.approx(u * (t * t / 2 - tau * t + tau * tau * (1 - e)), rel=1e-10)
    assert lag_step(1.0, 2.0, 5.0, 3.0, dt, 0.0) == pytest.approx((1.0 + 2 * dt + 1.5 * dt * dt,
                                                                  2.0 + 3 * dt, 3.0))


def test_the_same_functions_compile_with_numba() -> None:
    """``numba.njit`` of the very functions (their code objects, the module's helpers
    compiled alongside) gives the plain results."""
    import numba

    from mavquad.flightcore.laws import shaping

    space = dict(vars(shaping))
    for name in ("_phase", "_distance", "_advance", "plan", "sample", "lag_step"):
        f = getattr(shaping, name)
        space[name] = numba.njit(types.FunctionType(f.__code__, space, name))
    c_plan, c_sample, c_lag = space["plan"], space["sample"], space["lag_step"]
    for step, a1, a2, j in CASES:
        pl = plan(step, a1, a2, j)
        assert c_plan(step, a1, a2, j) == pytest.approx(pl, rel=1e-12, abs=1e-15)
        for t in np.linspace(-0.1, pl[6] + 0.1, 37):
            assert c_sample(pl, t) == pytest.approx(sample(pl, t), rel=1e-12, abs=1e-12)
    assert c_lag(0.1, 0.2, 0.3, 1.0, DT, 0.02) == pytest.approx(
        lag_step(0.1, 0.2, 0.3, 1.0, DT, 0.02), rel=1e-14)


# --------------------------------------------------------------------------- the stage


def _shaper(**overrides: float) -> StepShaper:
    params = ParamStore(all_param_defs())
    for k, v in overrides.items():
        assert params.set(k, v, save=False).ok
    return StepShaper(params)


def _pos(x: float, y: float, z: float, **kw) -> Reference:
    return Reference(xy_mode=XyMode.POSITION, z_mode=ZMode.POSITION, pos_nwu_m=(x, y, z), **kw)


def test_tuned_preset_shapes_and_thesis_preset_does_not() -> None:
    from mavquad.simulation import SimConfig, Simulation

    sim = Simulation(SimConfig(sensors="perfect"))
    assert sim.params["SHP_ENABLE"] == 1 and sim.fc.step_shaper.enabled
    assert sim.params.set("CTRL_PRESET", 1).ok  # thesis
    assert sim.params["SHP_ENABLE"] == 0 and not sim.fc.step_shaper.enabled
    assert sim.params.set("CTRL_PRESET", 0).ok
    assert sim.fc.step_shaper.enabled
    assert all(sim.params[k] == v for k, v in SHAPING_TUNED.items())


def test_held_and_smoothly_moving_setpoints_pass_through_untouched() -> None:
    s = _shaper()
    hold = _pos(0.0, 0.0, 10.0)
    for k in range(100):
        assert s.shape(hold, k * DT, DT, True) is hold
    # a GUIDED-like ramp at 5 m/s with its velocity feed-forward: never shaped
    for k in range(100, 600):
        t = k * DT
        r = _pos(5.0 * (t - 100 * DT), 0.0, 10.0, vel_nwu_ms=(5.0, 0.0, 0.0))
        assert s.shape(r, t, DT, True) is r
    # a pilot yaw rate, an attitude setpoint creeping by less than the jump threshold
    for k in range(600, 800):
        r = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                      pos_nwu_m=(0.0, 0.0, 10.0), roll_rad=0.001 * (k - 600),
                      yaw_rad=0.01 * (k - 600), yaw_rate_rads=4.0)
        assert s.shape(r, k * DT, DT, True) is r
    assert not s.active


def test_a_position_step_becomes_the_planned_move() -> None:
    s = _shaper()
    hold, stepped = _pos(0.0, 0.0, 10.0), _pos(6.0, 8.0, 15.0)  # 10 m horizontally, 5 up
    s.shape(hold, 0.0, DT, True)
    xs, zs, vx, ax = [], [], [], []
    k = 1
    while True:
        out = s.shape(stepped, k * DT, DT, True)
        if out is stepped:
            break
        assert out is not stepped and stepped.pos_nwu_m == (6.0, 8.0, 15.0)  # not changed
        xs.append(out.pos_nwu_m[0])
        zs.append(out.pos_nwu_m[2])
        vx.append(out.vel_nwu_ms[0])
        ax.append(out.acc_nwu_mss[0])
        # along the step's direction: x/y in the ratio 6:8
        assert out.pos_nwu_m[1] == pytest.approx(out.pos_nwu_m[0] * 8 / 6, abs=1e-9)
        k += 1
    acc, jerk, tau = (SHAPING_TUNED[n] for n in ("SHP_XY_ACC", "SHP_XY_JERK", "SHP_XY_TAU"))
    up, dn, jz, tz = (SHAPING_TUNED[n] for n in ("SHP_Z_ACC_UP", "SHP_Z_ACC_DN",
                                                  "SHP_Z_JERK", "SHP_TAU"))
    end = max(plan(10.0, acc, acc, jerk)[6] + LAG_SPAN * tau,
              plan(5.0, up, dn, jz)[6] + LAG_SPAN * tz)
    assert k * DT == pytest.approx(end, abs=2 * DT)
    assert xs[0] == 0.0 and zs[0] == 10.0
    assert xs[-1] == pytest.approx(6.0, abs=1e-3) and zs[-1] == pytest.approx(15.0, abs=1e-3)
    assert np.all(np.diff(xs) >= -1e-9) and max(xs) <= 6.0 + 1e-6
    assert max(np.abs(ax)) == pytest.approx(acc * 0.6, rel=1e-6)  # x's share of the move
    assert max(vx) > 0.0
    assert s.shape(stepped, (k + 1) * DT, DT, True) is stepped and not s.active


def test_a_new_target_or_disarming_during_a_move_passes_the_setpoint_through() -> None:
    s = _shaper()
    s.shape(_pos(0.0, 0.0, 10.0), 0.0, DT, True)
    first = _pos(10.0, 0.0, 10.0)
    assert s.shape(first, DT, DT, True) is not first
    second = _pos(3.0, 0.0, 10.0)
    assert s.shape(second, 2 * DT, DT, True) is second  # overtaken: today's behaviour
    s.shape(second, 3 * DT, DT, True)
    third = _pos(3.0, 5.0, 10.0)
    assert s.shape(third, 4 * DT, DT, True) is not third  # at rest again: shaped
    assert s.shape(third, 5 * DT, DT, False) is third and not s.active  # disarmed


def test_attitude_steps_get_rate_and_acceleration_feed_forward() -> None:
    s = _shaper()
    level = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                      pos_nwu_m=(0.0, 0.0, 10.0), yaw_rad=3.0)
    s.shape(level, 0.0, DT, True)
    # roll 0.5 rad and yaw 3.0 → −3.0 rad (0.28 rad the short way, through π)
    tilted = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                       pos_nwu_m=(0.0, 0.0, 10.0), roll_rad=0.5, yaw_rad=-3.0)
    rolls, yaws, rates = [], [], []
    for k in range(1, 400):
        out = s.shape(tilted, k * DT, DT, True)
        rolls.append(out.roll_rad)
        yaws.append(out.yaw_rad)
        rates.append((out.roll_rate_rads, out.roll_acc_rads2, out.yaw_rate_rads))
    rolls_a = np.array(rolls)
    assert rolls_a[0] == 0.0 and np.all(np.diff(rolls_a) >= -1e-12)
    assert rolls_a[-1] == 0.5
    r = np.array(rates)
    assert r[:, 0].max() > 0.0 and r[:, 1].max() == pytest.approx(SHAPING_TUNED["SHP_RP_ACC"],
                                                                   rel=1e-6)
    assert r[:, 2].min() == 0.0 and r[:, 2].max() > 0.0  # yaw turns positive, through π
    unwrapped = np.unwrap(np.array([3.0, *yaws]))
    assert np.all(np.diff(unwrapped) >= -1e-12)
    assert unwrapped[-1] == pytest.approx(2 * math.pi - 3.0, abs=1e-9)
    assert not s.active


def test_the_shaped_copy_carries_every_field_of_the_reference() -> None:
    """The stage rewrites one Reference in place (no allocation per tick): its copy must
    know every field, including ones added later."""
    from dataclasses import fields

    from mavquad.flightcore import step_shaping

    src = Reference()
    for i, f in enumerate(fields(Reference)):
        value = getattr(src, f.name)
        if isinstance(value, float):
            setattr(src, f.name, float(i + 1))
        elif isinstance(value, tuple):
            setattr(src, f.name, (float(i), float(i) + 0.5, float(i) + 0.25))
    src.xy_mode, src.z_mode = XyMode.RATE, ZMode.POSITION
    dst = Reference()
    step_shaping._copy(dst, src)
    assert dst == src


def test_an_attitude_move_never_plans_a_rate_the_supervisor_would_stop() -> None:
    """At SUP_RATE_MAX's floor (6 rad/s) a full-stick roll reversal (+35° → −35°) is
    planned at no more than 75 % of it; at the default (20 rad/s) the same move keeps the
    full SHP_RP_ACC and peaks higher (the tuned steps are untouched)."""
    peaks = {}
    for sup in (6.0, 20.0):
        s = _shaper()
        assert s.params.set("SUP_RATE_MAX", sup, save=False).ok
        right = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                          pos_nwu_m=(0.0, 0.0, 10.0), roll_rad=0.61)
        left = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                         pos_nwu_m=(0.0, 0.0, 10.0), roll_rad=-0.61)
        s.shape(right, 0.0, DT, True)
        rates = [s.shape(left, k * DT, DT, True).roll_rate_rads for k in range(1, 800)]
        peaks[sup] = max(abs(r) for r in rates)
        assert not s.active
    assert peaks[6.0] <= 0.75 * 6.0 + 1e-9, peaks
    assert peaks[20.0] > 0.75 * 6.0, peaks
