"""Sensor noise on the feedback (sim_plant/feedback_noise.py): its generator is MRG32k3a,
the noise has the size and colour the vehicle file gives, a seed gives the same noise
again, and those figures still describe what the noisy sensors and the estimator leave
in the estimate. (That the batch kernel flies it bit for bit as the single vehicle does:
tests/test_batch.py.)"""

from __future__ import annotations

import math

import numpy as np

from mavquad.flightcore.laws.common import wrap_pi
from mavquad.sim_plant.feedback_noise import _M1, seed_state, uniform
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.simulation import SimConfig, Simulation

SPEC = load_vehicle().sensors


def errors(sim: Simulation, seconds: float) -> np.ndarray:
    """(ticks, 12) estimate − truth in the thesis's state order (ψ wrapped)."""
    rows = []
    for _ in range(int(round(seconds / sim.dt_s))):
        sim.tick()
        e, t = sim.estimate(), sim.truth()
        rows.append([e.pos_nwu_m[0] - t.pos_nwu_m[0], e.vel_nwu_ms[0] - t.vel_nwu_ms[0],
                     e.pos_nwu_m[1] - t.pos_nwu_m[1], e.vel_nwu_ms[1] - t.vel_nwu_ms[1],
                     e.pos_nwu_m[2] - t.pos_nwu_m[2], e.vel_nwu_ms[2] - t.vel_nwu_ms[2],
                     e.euler_rad[0] - t.euler_rad[0],
                     e.euler_rate_rads[0] - t.euler_rate_rads[0],
                     e.euler_rad[1] - t.euler_rad[1],
                     e.euler_rate_rads[1] - t.euler_rate_rads[1],
                     wrap_pi(e.euler_rad[2] - t.euler_rad[2]),
                     e.euler_rate_rads[2] - t.euler_rate_rads[2]])
    return np.array(rows)


def lag1(v: np.ndarray) -> float:
    v = v - v.mean()
    return float(np.dot(v[1:], v[:-1]) / np.dot(v, v))


def test_the_generator_is_mrg32k3a() -> None:
    """L'Ecuyer's recurrences, checked against the published sequence (Rosetta Code's
    MRG32k3a task: seed 1234567 in both components' newest word, output
    ((p1 − p2) mod m1) + 1); numbers in (0, 1); seeds give distinct streams."""
    st = [0, 0, 1234567, 0, 0, 1234567]
    got = []
    for _ in range(5):
        u = uniform(st)
        assert 0.0 < u < 1.0
        got.append((st[2] - st[5]) % _M1 + 1)
    assert got == [1459213977, 2827710106, 4245671317, 3877608661, 2595287583]
    a, b = seed_state(1), seed_state(2)
    assert a != b and seed_state(1) == a
    us = np.array([uniform(a) for _ in range(20000)])
    assert abs(us.mean() - 0.5) < 0.01 and abs(us.var() - 1 / 12) < 0.003


def test_the_noise_has_the_vehicle_files_size_and_colour() -> None:
    """On the ground, disarmed (truth still): estimate − truth is the noise alone. Position
    and velocity errors wander with their correlation times, the Euler-rate error is white,
    roll/pitch/yaw carry an offset for the flight; every size within 25 % of the vehicle
    file's σ (one 40 s sample of each)."""
    sim = Simulation(SimConfig(sensors="feedback-noise", seed=7))
    assert sim.fc.estimator.name == "truth+noise"
    e = errors(sim, 40.0)
    dt = sim.dt_s
    sigma = [SPEC.fb_pos_noise_m, SPEC.fb_vel_noise_ms, SPEC.fb_pos_noise_m,
             SPEC.fb_vel_noise_ms, SPEC.fb_alt_noise_m, SPEC.fb_vz_noise_ms]
    for j, s in enumerate(sigma):
        assert 0.75 * s < e[:, j].std() < 1.25 * s, j
        tc = SPEC.fb_pos_tc_s if j % 2 == 0 else SPEC.fb_vel_tc_s
        assert abs(lag1(e[:, j]) - math.exp(-dt / tc)) < 0.003, j
    for j in (7, 9, 11):  # Euler rates: white
        assert 0.9 * SPEC.fb_rate_noise_rads < e[:, j].std() < 1.1 * SPEC.fb_rate_noise_rads
        assert abs(lag1(e[:, j])) < 0.05
    for j in (6, 8, 10):  # angles: an offset plus a fast wander
        assert 0.75 * SPEC.fb_att_noise_rad < e[:, j].std() < 1.25 * SPEC.fb_att_noise_rad
        assert abs(lag1(e[:, j]) - math.exp(-dt / SPEC.fb_att_tc_s)) < 0.01
    # the offsets, over 40 flights: their spread is the file's σβ
    offsets = []
    for seed in range(40):
        s2 = Simulation(SimConfig(sensors="feedback-noise", seed=seed))
        offsets.append(errors(s2, 0.0025)[0, [6, 8, 10]])
    o = np.array(offsets)
    assert 0.7 * SPEC.fb_att_bias_rad < math.sqrt(np.mean(o[:, :2] ** 2)) \
        < 1.3 * SPEC.fb_att_bias_rad
    assert 0.6 * SPEC.fb_yaw_bias_rad < math.sqrt(np.mean(o[:, 2] ** 2)) \
        < 1.4 * SPEC.fb_yaw_bias_rad


def test_a_seed_gives_the_same_noise_again() -> None:
    a = errors(Simulation(SimConfig(sensors="feedback-noise", seed=3)), 0.5)
    b = errors(Simulation(SimConfig(sensors="feedback-noise", seed=3)), 0.5)
    c = errors(Simulation(SimConfig(sensors="feedback-noise", seed=4)), 0.5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    sim = Simulation(SimConfig(sensors="feedback-noise", seed=3))
    errors(sim, 0.2)
    sim.reset()  # a reboot starts the same noise again
    assert np.array_equal(errors(sim, 0.5), a)


def test_the_defaults_still_describe_the_noisy_estimator() -> None:
    """The fb_* defaults were measured on the noisy sensors and the estimator in a hover
    (sim_plant/feedback_noise.py): re-measure one hover and check that the white and
    wandering parts still match within a factor of 1.6 (the offsets vary from flight to
    flight too much to check on one)."""
    sim = Simulation(SimConfig(sensors="noisy", seed=2, controller="pid", gains="tuned"))
    assert sim.run_until(lambda s: s.fc.telemetry().estimate.position_ok, 10.0)
    fc = sim.fc
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(10.0).ok
    sim.run_for(12.0)
    e = errors(sim, 25.0)
    pairs = [(0, SPEC.fb_pos_noise_m), (2, SPEC.fb_pos_noise_m), (4, SPEC.fb_alt_noise_m),
             (1, SPEC.fb_vel_noise_ms), (3, SPEC.fb_vel_noise_ms), (5, SPEC.fb_vz_noise_ms),
             (7, SPEC.fb_rate_noise_rads), (9, SPEC.fb_rate_noise_rads),
             (11, SPEC.fb_rate_noise_rads), (6, SPEC.fb_att_noise_rad),
             (8, SPEC.fb_att_noise_rad)]
    for j, s in pairs:
        measured = e[:, j].std()
        assert s / 1.6 < measured < 1.6 * s, (j, measured, s)
