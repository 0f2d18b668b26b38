"""The time-optimal lower bounds printed beside each step (``mavquad.bounds``): the figures
of the default vehicle, the bang-bang formula against an integrated double integrator,
and no flown step settling faster than its bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavquad.bounds import AxisLimits, axis_limits, bang_bang_time_s, settling_bound_s
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.step import SCENARIOS, run_scenario

VEHICLE = load_vehicle()


def test_default_vehicle_bounds() -> None:
    """Each bound worked out here from the vehicle file by hand, rest to rest."""
    a, mot = VEHICLE.airframe, VEHICLE.motors
    m, g = a.mass_kg, a.gravity_mss
    assert mot.omega_min_rads == 0.0  # (the rotors may stop: the formulas below use it)
    # z: full thrust up ((T/W − 1) g), rotors stopped down (g); h = v²/2 (1/a↑ + 1/a↓)
    a_up = 4.0 * a.thrust_coeff_b * mot.omega_max_rads ** 2 / m - g
    t_z = math.sqrt(2.0 * 10.0 * (1.0 / a_up + 1.0 / g))
    assert settling_bound_s(VEHICLE, "z", 10.0, 0.6) == pytest.approx(t_z, rel=1e-9)
    assert t_z == pytest.approx(2.01, abs=0.01)  # thrust/weight 2.01: the vehicle file
    assert settling_bound_s(VEHICLE, "x", 10.0, 0.6) == pytest.approx(
        2.0 * math.sqrt(10.0 / (9.81 * math.tan(0.6))), rel=1e-9)
    # roll at hover collective: one rotor at √2·Ω_h, its opposite stopped → l·m·g/2 / Ixx
    a = VEHICLE.airframe
    alpha = a.arm_length_m * a.mass_kg * a.gravity_mss / 2.0 / a.ixx_kgm2
    assert axis_limits(VEHICLE, "roll", 0.6).up == pytest.approx(alpha, rel=1e-9)
    # yaw at hover thrust: one pair at twice its hover Ω², the other stopped (2 Ω_h² ≤
    # Ω_max² here) → 4 d Ω_h² / Izz, both ways
    w2_h = m * g / (4.0 * a.thrust_coeff_b)
    assert 2.0 * w2_h <= mot.omega_max_rads ** 2
    alpha_yaw = 4.0 * a.drag_coeff_d * w2_h / a.izz_kgm2
    assert settling_bound_s(VEHICLE, "yaw", 1.0, 0.6) == pytest.approx(
        2.0 * math.sqrt(1.0 / alpha_yaw), rel=1e-9)


def test_bang_bang_matches_an_integrated_double_integrator() -> None:
    """Accelerate at u_up, brake at u_down: the integrated motion stops at the target at T."""
    lim = AxisLimits(up=3.0, down=7.0)
    t_end = bang_bang_time_s(5.0, lim)
    t_switch = t_end * lim.down / (lim.up + lim.down)  # v_peak = u_up·t1 = u_down·t2
    dt = 1e-5
    x = v = 0.0
    for t in np.arange(0.0, t_end, dt):
        u = lim.up if t < t_switch else -lim.down
        v += u * dt
        x += v * dt
    assert x == pytest.approx(5.0, rel=1e-3)
    assert abs(v) < 1e-3 * lim.up * t_end


@pytest.mark.parametrize("scenario", ["roll", "yaw", "z", "x"])
def test_no_flown_step_settles_faster_than_its_bound(scenario: str) -> None:
    r = run_scenario("pid", "tuned", scenario)
    assert r.bound_s == pytest.approx(
        settling_bound_s(VEHICLE, SCENARIOS[scenario].axis, SCENARIOS[scenario].step,
                         math.radians(35.0)))  # ATC_ANGLE_MAX's default
    assert r.metrics["settling_s"] is not None
    assert r.metrics["settling_s"] > r.bound_s
