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
    """Thrust/weight 2.01: a 10 m climb needs 2.01 s; at a 0.6 rad tilt a 10 m move 2.44 s."""
    assert settling_bound_s(VEHICLE, "z", 10.0, 0.6) == pytest.approx(2.014, abs=0.002)
    assert settling_bound_s(VEHICLE, "x", 10.0, 0.6) == pytest.approx(
        2.0 * math.sqrt(10.0 / (9.81 * math.tan(0.6))), rel=1e-9)
    # roll at hover collective: one rotor at √2·Ω_h, its opposite stopped → l·m·g/2 / Ixx
    a = VEHICLE.airframe
    alpha = a.arm_length_m * a.mass_kg * a.gravity_mss / 2.0 / a.ixx_kgm2
    assert axis_limits(VEHICLE, "roll", 0.6).up == pytest.approx(alpha, rel=1e-9)
    assert settling_bound_s(VEHICLE, "yaw", 1.0, 0.6) == pytest.approx(0.583, abs=0.002)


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
