"""Every controller, tuned gains, the full loop (plant with rotor lag and limits, sensors,
estimator, flight modes, mixer, supervisor): take off in GUIDED, hold 10 m for 60 s, fly a
position step, land and disarm. The vehicle's true state comes from the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavquad.flightcore.controllers.base import REGISTRY
from mavquad.simulation import SimConfig, Simulation

ALT_M = 10.0
HOLD_S = 60.0
# |z − 10| and |φ|, |ϑ| bounds over the hold (the targets)
BOUNDS = {"perfect": (0.1, 0.02), "noisy": (0.3, 0.03)}
TARGET = (10.0, -5.0, 12.0)


def _takeoff(sim: Simulation) -> None:
    """GUIDED → arm → take off, as ``mavquad run --takeoff`` does (mavquad.launch.AutoTakeoff):
    first wait until the estimator has a position and the pre-arm checks pass."""
    fc = sim.fc
    assert sim.run_until(lambda s: s.fc.est.position_ok and not s.fc.prearm_failure(), 10.0)
    for step in (lambda: fc.set_mode("GUIDED"), fc.arm, lambda: fc.takeoff(ALT_M)):
        r = step()
        assert r.ok, r.reason


@pytest.mark.parametrize("sensors", ["perfect", "noisy"])
@pytest.mark.parametrize("controller", sorted(REGISTRY))
def test_takeoff_hold_step_and_land(controller: str, sensors: str) -> None:
    sim = Simulation(SimConfig(controller=controller, gains="tuned", sensors=sensors, seed=1))
    fc, plant = sim.fc, sim.plant
    assert fc.controller.name == controller
    _takeoff(sim)
    sim.run_for(15.0)  # climb at WP_SPD_UP and settle
    assert fc.mode.name == "GUIDED" and fc.armed and not fc.landed

    n = int(round(HOLD_S / sim.dt_s))
    rec = np.empty((n, 3))
    for k in range(n):
        sim.tick()
        s = plant.state
        rec[k] = (s[4], s[6], s[8])  # true z, φ, ϑ
    dz_max, tilt_max = BOUNDS[sensors]
    assert np.max(np.abs(rec[:, 0] - ALT_M)) <= dz_max
    assert np.max(np.abs(rec[:, 1])) <= tilt_max
    assert np.max(np.abs(rec[:, 2])) <= tilt_max
    assert fc.telemetry().saturation_fraction < 0.01

    assert fc.set_guided_target(pos_nwu_m=TARGET).ok
    sim.run_for(15.0)
    assert math.dist(plant.truth().pos_nwu_m, TARGET) <= 0.5

    assert fc.land().ok
    assert sim.run_until(lambda s: not s.fc.armed, 60.0)
    assert fc.failsafe_reason == ""
    assert not plant.crashed and plant.on_ground
    assert [e.kind for e in plant.events][-1] == "touchdown"
    assert math.dist(plant.truth().pos_nwu_m[:2], TARGET[:2]) <= 0.5
