"""The tuned presets: the margins claimed above each ``_TUNED`` dict on the linearised loops
(python-control, first-order rotor lag and a one-sample delay included), the poles they
were placed at, the step-scenario targets on the full plant, and a contract every
registered controller keeps (finite output, hover thrust, restoring signs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavquad.flightcore.controllers.base import REGISTRY, ControllerInputs
from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.params import ParamStore
from mavquad.flightcore.types import Reference, StateEstimate, XyMode, ZMode
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.simulation import plant_model_of
from mavquad.step import SCENARIOS, loop_margins, rate_loop_margins, run_scenario

VEHICLE = load_vehicle()
MODEL = plant_model_of(VEHICLE)
TAU = VEHICLE.motors.time_constant_s

# The classical robustness requirements of a feedback design (e.g. Skogestad &
# Postlethwaite, Multivariable Feedback Control, §2.4: GM > 2 (6 dB), PM > 30°), not the
# figures the analysis printed: every tuned loop, every axis.
MIN_PHASE_MARGIN_DEG = 30.0
MIN_GAIN_MARGIN_DB = 6.0
AXES = ("roll", "pitch", "yaw", "z", "x", "y")


@pytest.mark.parametrize("controller", sorted(REGISTRY))
def test_tuned_loops_meet_the_classical_margins(controller: str) -> None:
    margins = loop_margins(controller, "tuned")
    assert set(AXES) <= set(margins)
    for axis in AXES:
        m = margins[axis]
        assert m["stable"], (axis, m)
        assert m["phase_margin_deg"] >= MIN_PHASE_MARGIN_DEG, (axis, m)
        assert m["gain_margin_up_db"] >= MIN_GAIN_MARGIN_DB, (axis, m)
        if m["gain_margin_down_db"] is not None:  # PID: an integrator on a double integrator
            assert m["gain_margin_down_db"] >= MIN_GAIN_MARGIN_DB, (axis, m)


def test_rate_loop_meets_the_classical_margins_and_crosses_over_at_kp_over_i() -> None:
    """The body-rate loop (flightcore/controllers/rate.py): the classical margins, and a
    crossover where the rigid body's 1/(I s) times the proportional gain is 1 (ω_c ≈
    Kp/I; the integral term and the rotor lag move it by a few per cent)."""
    from mavquad.flightcore.controllers.rate import RATE_TUNED

    margins = rate_loop_margins()
    a = VEHICLE.airframe
    inertia = {"roll": a.ixx_kgm2, "pitch": a.iyy_kgm2, "yaw": a.izz_kgm2}
    names = {"roll": "RLL", "pitch": "PIT", "yaw": "YAW"}
    assert set(margins) == set(inertia)
    for axis, i_kgm2 in inertia.items():
        m = margins[axis]
        assert m["stable"], (axis, m)
        assert m["phase_margin_deg"] >= MIN_PHASE_MARGIN_DEG, (axis, m)
        assert m["gain_margin_up_db"] >= MIN_GAIN_MARGIN_DB, (axis, m)
        wc = RATE_TUNED[f"RATE_{names[axis]}_P"] / i_kgm2
        assert m["crossover_rads"] == pytest.approx(wc, rel=0.15), (axis, m, wc)
    # without the rotor lag and delay there is more phase: the analysis sees the lag
    assert rate_loop_margins(tau_s=0.0)["roll"]["phase_margin_deg"] > 80.0
    # twenty times the tuned roll gains (26 dB) are unstable: the 24 dB margin is real
    from mavquad.flightcore.controllers.rate import RATE_TUNED
    hot = {k: 20 * v for k, v in RATE_TUNED.items() if k.startswith("RATE_RLL_")}
    assert not rate_loop_margins(hot)["roll"]["stable"]


def test_margin_analysis_sees_what_the_lag_does_to_the_thesis_gains() -> None:
    """The analysis itself: without rotor lag the thesis's PID pitch loop is stable, with
    the 20 ms lag it is not (SPEC §4's "oscillate and diverge"); the thesis's backstepping
    x loop, faster than the attitude loop beneath it, is unstable with the lag."""
    assert loop_margins("pid", "thesis", tau_s=0.0)["pitch"]["stable"]
    lagged = loop_margins("pid", "thesis")
    assert not lagged["pitch"]["stable"] and not lagged["z"]["stable"]
    assert lagged["pitch"]["phase_margin_deg"] < 0.0
    assert not loop_margins("backstepping", "thesis")["x"]["stable"]


def _roots(*coeffs: float) -> np.ndarray:
    return np.roots(coeffs)


def test_pid_attitude_poles_are_where_they_were_placed() -> None:
    """τs⁴ + s³ + b·κd·s² + b·κp·s + b·κi with the tuned roll gains: a pair at ω ≈ 12 rad/s,
    ζ ≈ 0.9, the slow integrator pole (0.05) and the lag's pole (−1/τ + the rest)."""
    k = REGISTRY["pid"].PRESETS["tuned"]
    b1 = MODEL.b1
    r = _roots(TAU, 1.0, b1 * k["PID_RLL_D"], b1 * k["PID_RLL_P"], b1 * k["PID_RLL_I"])
    pair = r[np.abs(r.imag) > 1e-6][0]
    assert abs(pair) == pytest.approx(12.0, rel=0.03)
    assert -pair.real / abs(pair) == pytest.approx(0.9, abs=0.03)
    assert min(abs(r)) == pytest.approx(0.05, rel=0.1)
    assert all(r.real < 0)


def test_backstepping_and_smc_attitude_poles() -> None:
    """With the lag, ε̈ + S ε̇ + P ε = 0 becomes τs³ + s² + S s + P: the dominant pole is real
    and near 7 rad/s for both nonlinear controllers' tuned attitude gains."""
    bs = REGISTRY["backstepping"].PRESETS["tuned"]
    ka, kb = bs["BS_RLL_K7"], bs["BS_RLL_K8"]
    r = _roots(TAU, 1.0, ka + kb, 1.0 + ka * kb)
    assert all(r.real < 0) and min(abs(r)) == pytest.approx(7.4, abs=0.3)
    sm = REGISTRY["smc"].PRESETS["tuned"]
    kk = sm["SMC_RLL_ZETA8"] + sm["SMC_RLL_ZETA7"] / sm["SMC_RLL_PHI"]
    eta = sm["SMC_RLL_ETA"]
    r = _roots(TAU, 1.0, kk + eta, kk * eta)
    assert all(r.real < 0) and min(abs(r)) == pytest.approx(7.0, abs=0.3)


# --------------------------------------------------------------------------- targets


@pytest.mark.parametrize("sensors", ["perfect", "noisy"])
@pytest.mark.parametrize("controller", sorted(REGISTRY))
def test_tuned_gains_fly_every_step_scenario(controller: str, sensors: str) -> None:
    """The issue's target: every step scenario completes, settles inside 10 s, and keeps
    the rotors off their limits for less than 0.5 s, with perfect sensing and with the
    estimator; with perfect sensing every step (the shaped tuned preset) settles within
    1.2x of its time-optimal bound. No chattering: the rotor commands' tick-to-tick change
    over the last 2 s stays under 1 rad/s RMS; over the whole run it may reach 2 rad/s,
    since a time-optimal 0.5 rad roll or pitch move swings two rotors across their range
    within 0.17 s."""
    for name, scn in SCENARIOS.items():
        r = run_scenario(controller, "tuned", name, sensors)
        assert r.diverged is None, (name, r.diverged)
        assert r.saturation_s < 0.5, (name, r.saturation_s, r.saturation_kinds_s)
        m = r.metrics
        assert m["settling_s"] is not None and m["settling_s"] < 8.0, (name, m)
        assert abs(m["ss_error"]) < 0.02 * abs(scn.step), (name, m)
        assert m["overshoot_pct"] < 10.0 or scn.disturbed, (name, m)
        if sensors == "perfect" and not scn.disturbed:
            assert m["settling_s"] <= 1.2 * r.bound_s, (name, m["settling_s"], r.bound_s)
        assert r.chatter_rads < 2.0, (name, r.chatter_rads)
        tail = np.diff(r.omega_cmd[r.t >= r.t[-1] - 2.0], axis=0)
        assert math.sqrt(float(np.mean(tail * tail))) < 1.0, name


# --------------------------------------------------------------------------- contract

DT = 1.0 / 400.0


def _controller(name: str, preset: str):
    params = ParamStore(all_param_defs())
    cls = REGISTRY[name]
    for k, v in cls.PRESETS[preset].items():
        assert params.set(k, v, save=False).ok
    return cls(MODEL, params)


def _inputs() -> ControllerInputs:
    return ControllerInputs(dt_s=DT, omega_bar_rads=0.0, max_tilt_rad=0.6, limited=False)


def _est(**kw) -> StateEstimate:
    e = StateEstimate(t_s=0.0, pos_nwu_m=(0.0, 0.0, 10.0), attitude_ok=True,
                      altitude_ok=True, position_ok=True)
    for k, v in kw.items():
        setattr(e, k, v)
    return e


HOLD = Reference(xy_mode=XyMode.POSITION, z_mode=ZMode.POSITION, pos_nwu_m=(0.0, 0.0, 10.0))
LEVEL = Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION, pos_nwu_m=(0.0, 0.0, 10.0))


@pytest.mark.parametrize("preset", ["tuned", "thesis"])
@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_controller_contract_at_hover(name: str, preset: str) -> None:
    for ref in (HOLD, LEVEL):
        c = _controller(name, preset)
        u = c.update(_est(), ref, _inputs())
        vals = (u.u1_n, u.u2_n, u.u3_n, u.u4_nm, u.roll_sp_rad, u.pitch_sp_rad)
        assert all(math.isfinite(v) for v in vals)
        assert u.u1_n == pytest.approx(MODEL.m * MODEL.g, rel=1e-9)
        assert abs(u.u2_n) < 1e-12 and abs(u.u3_n) < 1e-12 and abs(u.u4_nm) < 1e-12


@pytest.mark.parametrize("preset", ["tuned", "thesis"])
@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_controller_restores_each_axis(name: str, preset: str) -> None:
    """A positive error (measured above desired) in roll, pitch or yaw, or a positive rate,
    gives a torque of the opposite sign (φ̈ = b1·U2, ϑ̈ = b2·U3, ψ̈ = b3·U4); above the
    altitude target the thrust drops below m·g; ahead of the x target (+x) the pitch
    setpoint is negative (positive ϑ accelerates +x), and left of the y target (+y) the
    roll setpoint is positive (positive φ accelerates −y)."""
    cases = [
        (dict(euler_rad=(0.05, 0.0, 0.0)), "u2_n"),
        (dict(euler_rad=(0.0, 0.05, 0.0)), "u3_n"),
        (dict(euler_rad=(0.0, 0.0, 0.05)), "u4_nm"),
        (dict(euler_rate_rads=(0.5, 0.0, 0.0)), "u2_n"),
        (dict(euler_rate_rads=(0.0, 0.5, 0.0)), "u3_n"),
        (dict(euler_rate_rads=(0.0, 0.0, 0.5)), "u4_nm"),
    ]
    for ref in (HOLD, LEVEL):
        for kw, field in cases:
            c = _controller(name, preset)
            u = c.update(_est(**kw), ref, _inputs())
            assert getattr(u, field) < 0.0, (ref.xy_mode, kw, field, u)
    c = _controller(name, preset)
    assert c.update(_est(pos_nwu_m=(0.0, 0.0, 10.5)), HOLD, _inputs()).u1_n < MODEL.m * MODEL.g
    c = _controller(name, preset)
    u = c.update(_est(pos_nwu_m=(1.0, 0.0, 10.0)), HOLD, _inputs())
    assert u.pitch_sp_rad < 0.0 and abs(u.roll_sp_rad) < 1e-12
    c = _controller(name, preset)
    u = c.update(_est(pos_nwu_m=(0.0, 1.0, 10.0)), HOLD, _inputs())
    assert u.roll_sp_rad > 0.0 and abs(u.pitch_sp_rad) < 1e-12
