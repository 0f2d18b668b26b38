"""The plant alone: the integrator against scipy, hover, signs, ground, disturbances."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mavquad.sim_plant.dynamics import continuous_rhs
from mavquad.sim_plant.environment import Environment, Impulse, MotorFault
from mavquad.sim_plant.plant import Plant, earth_to_body
from mavquad.sim_plant.vehicle import load_vehicle

VEHICLE = load_vehicle()
W0 = VEHICLE.airframe.hover_omega_rads
DT = 1.0 / 400.0


def _commands(k: int) -> tuple[float, float, float, float]:
    t = k * DT
    return (W0 + 1.5 * math.sin(3 * t), W0 + 1.0 * math.sin(2 * t + 1),
            W0 + 1.2 * math.sin(2.5 * t + 2) + 3, W0 + 0.8 * math.sin(4 * t + 3) + 1)


@pytest.mark.parametrize("compiled", [True, False])
def test_rk4_at_loop_rate_matches_scipy_reference(compiled: bool) -> None:
    """A tumbling 3 s flight with lagging rotors: RK4 at 400 Hz (one physics step per
    tick, the default) stays within 1e-6 of DOP853 at rtol 1e-12."""
    p = Plant(VEHICLE, compiled=compiled)
    p.reset(pos_nwu_m=(0.0, 0.0, 500.0))
    y = np.concatenate([p.state.copy(), p.omega_rads.copy()])
    worst = 0.0
    for k in range(int(3.0 / DT)):
        c = _commands(k)
        p.set_motor_commands(c)
        sol = solve_ivp(continuous_rhs(p.coeffs, c, p.tau_s), (0.0, DT), y, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        y = sol.y[:, -1]
        p.step(DT)
        worst = max(worst, float(np.max(np.abs(p.state - y[:12]))))
    assert abs(p.state[6]) > 1.0, "the test flight should tumble (a demanding reference)"
    assert worst < 1e-6


def _random_inputs(rng: np.random.Generator, k: int):
    """A random state, rotor speeds and commands, lag (none, nominal or random),
    efficiencies (one motor sometimes failed) and external force/torque."""
    s = rng.normal(size=12) * np.array([50, 5, 50, 5, 50, 5, 1, 3, 1, 3, 4, 3])
    w = rng.uniform(0.0, 400.0, 4)
    cmd = rng.uniform(0.0, 400.0, 4)
    tau = (0.0, VEHICLE.motors.time_constant_s, float(rng.uniform(1e-3, 0.1)))[k % 3]
    eff = rng.uniform(0.0, 1.0, 4)
    if k % 5 == 0:
        eff[k % 4] = 0.0
    ext = rng.normal(size=6) * np.array([3, 3, 3, 0.2, 0.2, 0.05])
    h = (DT, DT / 4, float(rng.uniform(1e-4, 0.01)))[k % 3]
    return s, w, cmd, tau, h, eff, ext


def test_compiled_kernel_is_njit_of_the_plain_functions_and_equal_bit_for_bit() -> None:
    """One source: fast_dynamics' kernels run dynamics' code objects, and compiled =
    plain-on-lists = plain-on-numpy exactly (fastmath off) over random inputs."""
    from mavquad.sim_plant import dynamics, fast_dynamics

    if not fast_dynamics.HAVE_NUMBA:
        pytest.skip("numba not installed")
    assert fast_dynamics.rk4_step_fast.py_func.__code__ is dynamics.rk4_step_arrays.__code__
    assert fast_dynamics._deriv.py_func.__code__ is dynamics.derivative_into.__code__
    assert not fast_dynamics.rk4_step_fast.targetoptions.get("fastmath")
    c = dynamics.pack_coefficients(Plant(VEHICLE).coeffs)
    rng = np.random.default_rng(7)
    for k in range(300):
        s, w, cmd, tau, h, eff, ext = _random_inputs(rng, k)
        runs = []
        for step, conv in ((fast_dynamics.rk4_step_fast, np.array),
                           (dynamics.rk4_step_arrays, list),
                           (fast_dynamics.rk4_step_fast.py_func, np.array)):
            ss, ww, acc = conv(s.tolist()), conv(w.tolist()), conv([0.0] * 9)
            step(conv(c.tolist()), ss, ww, conv(cmd.tolist()), tau, h, conv(eff.tolist()),
                 conv(ext.tolist()), acc)
            runs.append(np.concatenate([np.asarray(ss, float), np.asarray(ww, float),
                                        np.asarray(acc, float)]))
        assert np.all(np.isfinite(runs[0]))
        assert np.array_equal(runs[0], runs[1]), k
        assert np.array_equal(runs[0], runs[2]), k
        # the derivative alone, as the batch engine may call it
        out = np.empty(12)
        fast_dynamics._deriv(c, s, w[0], w[1], w[2], w[3], eff, ext, out)
        plain = dynamics.derivative(c.tolist(), s.tolist(), *w.tolist(), eff.tolist(),
                                    ext.tolist())
        assert out.tolist() == list(plain), k
        assert fast_dynamics.derivative_fast(c, s, w[0], w[1], w[2], w[3], eff, ext) == plain


def test_compiled_plant_equals_plain_plant_bit_for_bit() -> None:
    """Whole plants, compiled and plain, from the ground through a take-off into a
    tumbling flight in wind, with a torque impulse and a weakened motor: the same states,
    rotor speeds and IMU readings to the last bit."""
    def env() -> Environment:
        return Environment(wind_speed_ms=6.0, wind_turb_ms=1.0, gust_peak_n=1.0, seed=5,
                           impulses=[Impulse(t_s=0.6, duration_s=0.1, torque_n=(0.05, -0.03,
                                                                                0.01))],
                           motor_faults=[MotorFault(t_s=1.0, motor=2, efficiency=0.7)])

    a, b = Plant(VEHICLE, env(), compiled=True), Plant(VEHICLE, env(), compiled=False)
    for p in (a, b):
        p.reset()
    peak_rate = 0.0
    for k in range(800):
        for p in (a, b):
            p.set_motor_commands((0.9 * W0,) * 4 if k < 40 else (1.2 * W0,) * 4 if k < 400
                                 else _commands(k))
            p.step(DT)
        assert np.array_equal(a.state, b.state), k
        assert np.array_equal(a.omega_rads, b.omega_rads)
        assert a.body_rate_flu_rads() == b.body_rate_flu_rads()
        assert a.specific_force_flu_mss() == b.specific_force_flu_mss()
        assert a.accel_nwu_mss == b.accel_nwu_mss
        peak_rate = max(peak_rate, abs(a.body_rate_flu_rads()[0]))
    assert [e.kind for e in a.events] == [e.kind for e in b.events]
    assert a.events[0].kind == "takeoff" and peak_rate > 0.1  # a non-trivial flight


def test_compiled_plant_cache_is_keyed_on_the_sources() -> None:
    """The kernel loaded in this process carries the stamp of today's sources (an edit
    to dynamics.py or fast_dynamics.py recompiles; see test_jit_cache for the mechanism)."""
    from mavquad.flightcore.jitcache import functions_key, source_key
    from mavquad.sim_plant import fast_dynamics

    if not fast_dynamics.HAVE_NUMBA:
        pytest.skip("numba not installed")
    fast_dynamics.warm_up()
    key = functions_key(fast_dynamics.KERNELS, fast_dynamics.SOURCES,
                        fast_dynamics.JIT_OPTIONS, fast_dynamics.INLINED)
    assert key == source_key([*fast_dynamics.KERNELS, *fast_dynamics.SOURCES],
                             extra=repr(sorted(fast_dynamics.JIT_OPTIONS.items()))
                             + repr(sorted(fast_dynamics.INLINED)))
    stamp = fast_dynamics.rk4_step_fast._cache._cache_file._source_stamp
    assert stamp == ("mavquad-source-sha256", key)


def test_hover_equilibrium() -> None:
    assert W0 == pytest.approx(225.7, abs=0.05)
    p = Plant(VEHICLE)
    p.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    p.set_motor_commands((W0, W0, W0, W0))
    for _ in range(4000):
        p.step(DT)
    t = p.truth()
    assert t.pos_nwu_m == pytest.approx((0.0, 0.0, 10.0), abs=1e-9)
    assert t.euler_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # an accelerometer at rest in hover reads +g up in FLU
    assert p.specific_force_flu_mss() == pytest.approx((0.0, 0.0, 9.81), abs=1e-9)


def _fly_open_loop(delta: tuple[float, float, float, float], seconds: float = 1.0):
    p = Plant(VEHICLE)
    p.reset(pos_nwu_m=(0.0, 0.0, 50.0))
    p.set_motor_commands(tuple(W0 + d for d in delta))  # type: ignore[arg-type]
    for _ in range(int(seconds / DT)):
        p.step(DT)
    return p.truth()


def test_faster_rear_motor_pitches_nose_down_and_moves_forward() -> None:
    t = _fly_open_loop((0.0, 0.0, 2.0, 0.0))
    assert t.euler_rad[1] > 0.1  # ϑ > 0: nose down (SPEC §7.1)
    assert t.pos_nwu_m[0] > 0.1  # +x: north / forward


def test_faster_left_motor_rolls_right_and_moves_minus_y() -> None:
    t = _fly_open_loop((0.0, 0.0, 0.0, 2.0))
    assert t.euler_rad[0] > 0.1  # φ > 0: right side down
    assert t.pos_nwu_m[1] < -0.1  # −y: east / right


def test_faster_right_left_pair_yaws_counter_clockwise() -> None:
    """U4 = d(−Ω1² + Ω2² − Ω3² + Ω4²): M2/M4 faster gives ψ̈ > 0 (counter-clockwise
    seen from above in NWU; MAVLink's yaw decreases)."""
    t = _fly_open_loop((-1.0, 1.0, -1.0, 1.0))
    assert t.euler_rad[2] > 0.05
    assert abs(t.euler_rad[0]) < 1e-6 and abs(t.euler_rad[1]) < 1e-6


def _body_rates(phi: float, th: float, phid: float, thd: float, psid: float) -> np.ndarray:
    """Body rates (p, q, r) FLU from Euler rates, ZYX kinematics (independent of the plant)."""
    return np.array([phid - math.sin(th) * psid,
                     math.cos(phi) * thd + math.sin(phi) * math.cos(th) * psid,
                     -math.sin(phi) * thd + math.cos(phi) * math.cos(th) * psid])


def _c_body_to_earth(phi: float, th: float, psi: float) -> np.ndarray:
    """C = Rz(ψ)·Ry(ϑ)·Rx(φ) (eq. 2.4), built from elementary rotations."""
    cx, sx, cy, sy, cz, sz = (math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                              math.cos(psi), math.sin(psi))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.mark.parametrize("compiled", [True, False])
def test_spinning_rotors_precess_the_body_as_minus_omega_cross_h(compiled: bool) -> None:
    """The gyroscopic sign from first principles, not from the code's constants.

    1. Which way M1/M3 spin is read off the plant itself: their reaction torque turns the
       body the other way, so the body's yaw acceleration with M1/M3 faster gives the
       direction of their angular momentum h = Ir·Ω̄·ẑ (Ω̄ = Ω1 + Ω3 − Ω2 − Ω4).
    2. With that h, a body pitching at q feels the torque −ω×h: its roll accelerates as
       −q·|h|/Ixx (for h up), and with no external torque (no rotor drag torque, no air
       drag) the angular momentum of body + rotors, L = C·(I·ω + h), stays constant in the
       earth frame. The thesis's own a2/a4 signs would make L change by 2·(ω×h)·t.
    """
    # 1. spin direction from the reaction torque
    react = _fly_open_loop((40.0, -40.0, 40.0, -40.0))  # M1/M3 faster than M2/M4
    body_yaw_acc_sign = math.copysign(1.0, react.euler_rate_rads[2])
    h_dir = np.array([0.0, 0.0, -body_yaw_acc_sign])  # h of M1/M3 opposes the reaction
    assert h_dir[2] == 1.0, "eq. 2.52d's yaw sign: M1/M3 counter-clockwise seen from above"

    # 2. precession, with every external torque removed
    a = replace(VEHICLE.airframe, drag_coeff_d=0.0, kx=0.0, ky=0.0, kz=0.0, kphi=0.0,
                ktheta=0.0, kpsi=0.0)
    v = replace(VEHICLE, airframe=a)
    p = Plant(v, compiled=compiled)
    w_fast, w_slow = 300.0, 100.0  # Ω̄ = 400 rad/s; U2 = U3 = 0
    p.reset(pos_nwu_m=(0.0, 0.0, 1000.0), euler_rate_rads=(0.0, 1.0, 0.0),
            omega_rads=(w_fast, w_slow, w_fast, w_slow))
    ir, inertia = a.rotor_inertia_kgm2, np.diag([a.ixx_kgm2, a.iyy_kgm2, a.izz_kgm2])
    h = ir * (2 * w_fast - 2 * w_slow) * h_dir

    def momentum() -> np.ndarray:
        s = p.state
        w = _body_rates(s[6], s[8], s[7], s[9], s[11])
        return _c_body_to_earth(s[6], s[8], s[10]) @ (inertia @ w + h)

    w0 = _body_rates(0.0, 0.0, 0.0, 1.0, 0.0)
    expected_roll_acc = float((-np.cross(w0, h))[0] / a.ixx_kgm2)  # −q·|h|/Ixx < 0
    l0 = momentum()
    p.step(DT)
    roll_acc = p.state[7] / DT
    assert expected_roll_acc < 0.0
    assert roll_acc == pytest.approx(expected_roll_acc, rel=0.02)
    for _ in range(int(0.1 / DT) - 1):
        p.step(DT)
    assert p.state[7] < -0.3  # the precession is large over 0.1 s...
    drift = momentum() - l0
    wrong_sign_drift = float(np.linalg.norm(2.0 * np.cross(w0, h))) * 0.1
    # ...and the horizontal momentum, which the precession exchanges, is conserved (the
    # vertical part drifts slightly because eq. 2.56 keeps no gyroscopic term in ψ̈)
    assert float(np.linalg.norm(drift[:2])) < 0.01 * wrong_sign_drift
    assert float(np.linalg.norm(drift)) < 0.1 * wrong_sign_drift


def test_rests_on_ground_and_takes_off_when_thrust_exceeds_weight() -> None:
    p = Plant(VEHICLE)
    p.reset()
    p.set_motor_commands((0.9 * W0,) * 4)
    for _ in range(400):
        p.step(DT)
    assert p.on_ground and p.state[4] == 0.0 and p.state[5] == 0.0
    p.set_motor_commands((1.1 * W0,) * 4)
    for _ in range(400):
        p.step(DT)
    assert not p.on_ground and p.state[4] > 0.1
    assert [e.kind for e in p.events] == ["takeoff"]


def test_gentle_touchdown_is_not_a_crash_and_hard_impact_is() -> None:
    p = Plant(VEHICLE)
    p.reset(pos_nwu_m=(0.0, 0.0, 0.2))
    p.set_motor_commands((0.95 * W0,) * 4)
    for _ in range(2000):
        p.step(DT)
    assert p.on_ground and not p.crashed
    assert p.events[-1].kind == "touchdown"

    p = Plant(VEHICLE)
    p.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    p.set_motor_commands((0.0,) * 4)
    for _ in range(2000):
        p.step(DT)
    assert p.crashed and p.events[-1].kind == "crash"
    assert p.events[-1].speed_ms > VEHICLE.ground.crash_speed_ms
    assert p.state[4] == 0.0  # no sinking into the ground, no bounce


def test_motor_lag_and_limits() -> None:
    p = Plant(VEHICLE)
    p.reset(pos_nwu_m=(0.0, 0.0, 100.0), omega_rads=(0.0, 0.0, 0.0, 0.0))
    p.set_motor_commands((1000.0, 1000.0, 1000.0, 1000.0))
    assert p.omega_cmd_rads[0] == VEHICLE.motors.omega_max_rads
    tau = VEHICLE.motors.time_constant_s
    n = int(round(tau / DT))
    for _ in range(n):
        p.step(DT)
    # after one time constant a first-order lag has covered 1 − 1/e of the step
    assert p.omega_rads[0] == pytest.approx(320.0 * (1 - math.exp(-n * DT / tau)), rel=1e-9)
    p.set_motor_commands((math.nan, 100.0, 100.0, 100.0))
    assert p.omega_cmd_rads[0] == 0.0  # a bad command stops that motor


def test_disturbances_impulse_and_motor_failure() -> None:
    env = Environment(impulses=[Impulse(t_s=0.5, duration_s=0.1, torque_n=(0.2, 0.0, 0.0))],
                      motor_faults=[MotorFault(t_s=2.0, motor=3, efficiency=0.0)])
    p = Plant(VEHICLE, env)
    p.reset(pos_nwu_m=(0.0, 0.0, 100.0))
    p.set_motor_commands((W0,) * 4)
    for _ in range(int(0.45 / DT)):
        p.step(DT)
    assert abs(p.state[7]) < 1e-12
    for _ in range(int(0.2 / DT)):
        p.step(DT)
    # 0.2 N m for 0.1 s on Ixx = 7.5e-3: Δφ̇ = 2.67 rad/s
    assert p.state[7] == pytest.approx(0.2 * 0.1 / 7.5e-3, rel=0.02)
    rate_before = p.state[9]
    for _ in range(int(2.0 / DT)):
        p.step(DT)
    # rear motor lost: U3 = b(Ω3² − Ω1²) goes negative, pitch accelerates nose up
    assert p.state[9] < rate_before - 1.0


def test_gusts_are_seeded_and_bounded() -> None:
    a = Environment(gust_peak_n=2.0, seed=3)
    b = Environment(gust_peak_n=2.0, seed=3)
    c = Environment(gust_peak_n=2.0, seed=4)
    fa = [a.at(k * 0.01).force_nwu_n for k in range(3000)]
    fb = [b.at(k * 0.01).force_nwu_n for k in range(3000)]
    fc = [c.at(k * 0.01).force_nwu_n for k in range(3000)]
    assert fa == fb and fa != fc
    assert max(math.hypot(f[0], f[1]) for f in fa) <= 2.0 * 1.0001 * 2
    assert len(a._gusts) < 10


def test_earth_to_body_rotation_convention() -> None:
    # nose down by ϑ > 0: the body x axis points below the horizon, so "up" seen from the
    # body leans backwards (negative forward component)
    th = 0.3
    up = earth_to_body(0.0, th, 0.0, (0.0, 0.0, 1.0))
    assert up[0] == pytest.approx(-math.sin(th))
    assert up[2] == pytest.approx(math.cos(th))
    # yaw 90° counter-clockwise: north seen from the body is to the right (−y in FLU)
    north = earth_to_body(0.0, 0.0, math.pi / 2, (1.0, 0.0, 0.0))
    assert north == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)


def test_controllers_cancel_the_plants_own_gyroscopic_and_coupling_terms() -> None:
    """The model inversion (flightcore) uses the coefficients the plant integrates."""
    from mavquad.simulation import plant_model_of

    model, c = plant_model_of(VEHICLE), Plant(VEHICLE).coeffs
    for name in ("a1", "a2", "a3", "a4", "a5", "b1", "b2", "b3"):
        assert getattr(model, name) == pytest.approx(getattr(c, name), rel=1e-15), name


def test_stage_sines_by_angle_addition_are_the_library_s_to_the_last_bits() -> None:
    """RK4's later stages take their sines and cosines from the step's starting ones
    (dynamics.sin_cos_add): within 2.3e-16 of the C library's at the unrounded angle
    a0 + d for increments up to SMALL_ANGLE_RAD (the library's at the rounded angle,
    corrected to first order by the sum's exact rounding error), the library's own
    beyond it, and NaN for a NaN increment."""
    import random

    from mavquad.sim_plant.dynamics import SMALL_ANGLE_RAD, sin_cos_add

    rng = random.Random(3)
    worst = 0.0
    for _ in range(20_000):
        a0 = rng.uniform(-40.0, 40.0)
        d = rng.uniform(-SMALL_ANGLE_RAD, SMALL_ANGLE_RAD)
        angle = a0 + d
        r = (angle - a0) - d  # angle = a0 + d + r exactly (|a0| >= |d|: Fast2Sum)
        s, c = sin_cos_add(math.sin(a0), math.cos(a0), d, angle)
        s_exact = math.sin(angle) - r * math.cos(angle)
        c_exact = math.cos(angle) + r * math.sin(angle)
        worst = max(worst, abs(s - s_exact), abs(c - c_exact))
    assert worst < 2.3e-16
    big = 2.5 * SMALL_ANGLE_RAD
    assert sin_cos_add(math.sin(1.0), math.cos(1.0), big, 1.0 + big) == (
        math.sin(1.0 + big), math.cos(1.0 + big))
    s, c = sin_cos_add(0.0, 1.0, math.nan, math.nan)
    assert math.isnan(s) and math.isnan(c)
