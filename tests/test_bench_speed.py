"""``mavquad bench``'s single-vehicle speed figures (tools/bench_speed.py) and the
environment's per-step caches that made the windy plant step cheaper (sim_plant/environment.py:
the mean wind and the turbulence coefficients are computed once per change, the motor
efficiencies copied into the plant only when they change)."""

from __future__ import annotations

import math
import random

from mavquad.bench_speed import PATHS, format_speed, stage_table, telemetry_speed
from mavquad.sim_plant.environment import WIND_TURB_TC_S, Environment
from mavquad.sim_plant.plant import Plant
from mavquad.sim_plant.vehicle import load_vehicle

DT = 0.0025


def _fake_costs(plant_us: float) -> dict[str, float]:
    return {"plant": plant_us, "sensors": 10.0, "estimator": 10.0, "mode": 5.0,
            "controller": 10.0, "mixer": 5.0, "flight_controller_tick": 40.0,
            "bridge_poll": 2.0, "bridge_send": 8.0, "whole_tick": 70.0 + plant_us}


def test_stage_table_derives_the_rest_and_the_speed_if_a_stage_were_free() -> None:
    rows = {r["stage"]: r for r in stage_table(
        {"compiled": _fake_costs(10.0), "plain": _fake_costs(30.0)},
        {"compiled": 20.0, "plain": 10.0}, DT)}
    # flight core's tick 40 less its four stages (30); the loop's 80 less its timed 70
    assert rows["flight_core_other"]["compiled_us"] == 10.0
    assert rows["loop_other"]["compiled_us"] == 10.0
    # the plant free: 20× · 80 / 70, and the plain path's 10× · 100 / 70
    assert rows["plant"]["compiled_x_if_free"] == round(20.0 * 80.0 / 70.0, 1)
    assert rows["plant"]["plain_x_if_free"] == round(10.0 * 100.0 / 70.0, 1)
    assert rows["plant"]["plain_share"] == 0.3
    assert rows["whole_tick"]["compiled_x"] == 20.0
    assert rows["whole_tick"]["compiled_timed_x"] == round(DT / (80.0 * 1e-6), 1)


def test_wind_cache_follows_changes_of_speed_and_direction() -> None:
    env = Environment(wind_speed_ms=4.0, wind_dir_deg=200.0)
    env.at(0.0)
    for speed, direction in ((4.0, 90.0), (7.0, 90.0), (0.5, 10.0)):
        env.wind_speed_ms, env.wind_dir_deg = speed, direction  # as SIM_WIND_* do
        fresh = Environment(wind_speed_ms=speed, wind_dir_deg=direction)
        assert env.at(1.0) == fresh.at(1.0)


def test_turbulence_steps_as_its_formula_after_a_change_of_sigma() -> None:
    env = Environment(wind_turb_ms=1.0, seed=3)
    for k in range(50):
        env.at(k * DT)
    env.wind_turb_ms = 2.5
    for k in range(50, 60):
        t = k * DT
        dt = t - env._turb[2]
        x0, y0 = env._turb[0], env._turb[1]
        rng = random.Random()
        rng.setstate(env._turb_rng.getstate())
        a = math.exp(-dt / WIND_TURB_TC_S)
        s = 2.5 * math.sqrt(1.0 - a * a)
        want = (a * x0 + s * rng.gauss(0.0, 1.0), a * y0 + s * rng.gauss(0.0, 1.0))
        env.at(t)
        assert (env._turb[0], env._turb[1]) == want


def test_plant_takes_a_new_motor_multiplier_mid_flight() -> None:
    v = load_vehicle(None)
    env = Environment(wind_speed_ms=3.0)
    plant = Plant(v, env)
    plant.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    w = v.airframe.hover_omega_rads
    for _ in range(20):
        plant.set_motor_commands((w, w, w, w))
        plant.step(DT)
    assert plant._eff.tolist() == [1.0, 1.0, 1.0, 1.0]
    env.motor_mul = (0.5, 1.0, 1.0, 1.0)  # as SIM_ENGINE_MUL does
    plant.set_motor_commands((w, w, w, w))
    plant.step(DT)
    assert plant._eff.tolist() == [0.5, 1.0, 1.0, 1.0]


def test_telemetry_speed_flies_both_paths_alike_and_formats() -> None:
    fig = telemetry_speed(1.0)
    for p in PATHS:
        assert fig[p]["lockstep_with_telemetry_x"] > 0.0
        assert fig[p]["telemetry_msgs_per_sim_s"] > 10.0  # the default streams flowed
    # the plain path is the compiled one's reference: the same hover to the last digit
    assert fig["compiled"]["hover_alt_m"] == fig["plain"]["hover_alt_m"]
    rows = stage_table({p: _fake_costs(10.0) for p in PATHS},
                       {p: fig[p]["lockstep_with_telemetry_x"] for p in PATHS}, DT)
    text = format_speed({**fig, "stages": rows, "budget_us_at_300x": 8.33})
    assert "compiled" in text and "plain" in text and "whole tick" in text


def test_motor_faults_reach_the_plant_when_they_start_and_a_failed_motor_stays_at_zero(
) -> None:
    from mavquad.sim_plant.environment import MotorFault

    v = load_vehicle(None)
    env = Environment(motor_faults=[MotorFault(0.05, 2, 0.7), MotorFault(0.1, 4, 0.0)])
    plant = Plant(v, env)
    plant.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    w = v.airframe.hover_omega_rads
    seen = []
    for _ in range(80):
        plant.set_motor_commands((w, w, w, w))
        plant.step(DT)
        seen.append(plant._eff.tolist())
    assert seen[10] == [1.0, 1.0, 1.0, 1.0]
    assert seen[30] == [1.0, 0.7, 1.0, 1.0]
    assert seen[-1] == [1.0, 0.7, 1.0, 0.0]
    # the environment hands the same tuple on while nothing changes, except with a zero
    d1, d2 = env.at(0.07), env.at(0.08)
    assert d1.motor_eff is d2.motor_eff
    assert env.at(0.2).motor_eff is not env.at(0.21).motor_eff
