"""Sensor models (mavquad.sim_plant.sensors, mavquad.sim_plant.sensor_core): readings, rates,
latency, determinism, memory, the compiled core against the plain one, the streams."""

from __future__ import annotations

import math
import statistics
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from mavquad.flightcore.laws.common import wrap_pi
from mavquad.sim_plant import sensor_core as core
from mavquad.sim_plant.dynamics import earth_to_body
from mavquad.sim_plant.plant import Plant
from mavquad.sim_plant.sensors import (
    PerfectSensing,
    SensorSuite,
    isa_altitude_m,
    isa_pressure_pa,
    mag_declination_rad,
)
from mavquad.sim_plant.vehicle import load_vehicle

DT = 0.0025


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def run(plant: Plant, sensors, seconds: float, dt: float = DT, step: bool = True) -> list:
    """Step the plant (hover commands held) and sample every tick."""
    frames = []
    for _ in range(round(seconds / dt)):
        if step:
            plant.step(dt)
        else:
            plant.t_s += dt  # a frozen plant: the vehicle held still on a stand
        frames.append(sensors.sample(plant))
    return frames


def hovering(vehicle, z_m: float = 10.0, **kw) -> Plant:
    plant = Plant(vehicle)
    plant.reset(pos_nwu_m=(0.0, 0.0, z_m), **kw)  # airborne: rotors at hover speed
    return plant


def mean3(vectors) -> tuple[float, float, float]:
    vs = list(vectors)
    return tuple(statistics.fmean(v[i] for v in vs) for i in range(3))  # type: ignore[return-value]


# --------------------------------------------------------------------------- readings


def test_at_rest_on_ground(vehicle):
    plant = Plant(vehicle)
    plant.reset()  # on the ground, rotors stopped
    suite = SensorSuite(vehicle.sensors, seed=3)
    frames = run(plant, suite, 2.0)
    imu = [f.imu for f in frames if f.imu]
    acc = mean3(s.accel_flu_mss for s in imu)
    gyro = mean3(s.gyro_flu_rads for s in imu)
    g = vehicle.airframe.gravity_mss
    # FLU: the accelerometer reads +g up at rest (biases 0.02 m/s², 1σ)
    assert acc[0] == pytest.approx(0.0, abs=0.1)
    assert acc[1] == pytest.approx(0.0, abs=0.1)
    assert acc[2] == pytest.approx(g, abs=0.1)
    assert max(abs(w) for w in gyro) < 0.01
    baro = [f.baro for f in frames if f.baro]
    assert statistics.fmean(b.alt_m for b in baro) == pytest.approx(0.0, abs=0.03)
    assert statistics.fmean(b.pressure_pa for b in baro) == pytest.approx(101325.0, abs=5.0)
    assert baro[0].temperature_c == pytest.approx(15.0, abs=0.1)
    n, e, d = vehicle.sensors.mag_field_ned_gauss
    mag = mean3(f.mag.field_flu_gauss for f in frames if f.mag)
    assert mag == pytest.approx((n, -e, -d), abs=0.002)  # level, nose north: FLU = NWU


def test_noise_levels_match_the_spec(vehicle):
    spec = vehicle.sensors
    plant = hovering(vehicle)
    frames = run(plant, SensorSuite(spec, seed=11), 5.0)
    gx = [f.imu.gyro_flu_rads[0] for f in frames if f.imu]
    az = [f.imu.accel_flu_mss[2] for f in frames if f.imu]
    alt = [f.baro.alt_m for f in frames if f.baro]
    assert statistics.pstdev(gx) == pytest.approx(spec.gyro_noise_rads, rel=0.1)
    assert statistics.pstdev(az) == pytest.approx(spec.accel_noise_mss, rel=0.1)
    assert statistics.pstdev(alt) == pytest.approx(spec.baro_noise_m, rel=0.2)
    gps = [f.gps for f in frames if f.gps]
    assert all(f.fix_type == 3 and f.num_sats == spec.gps_num_sats for f in gps)
    assert statistics.pstdev(f.pos_nwu_m[0] for f in gps) < 3 * spec.gps_noise_m


def test_noiseless_readings_are_exact(vehicle):
    plant = hovering(vehicle, euler_rad=(0.0, 0.0, 0.0))
    suite = SensorSuite(vehicle.sensors.noiseless(), seed=0, home_alt_amsl_m=500.0)
    frames = run(plant, suite, 0.5)
    f = frames[-1]
    assert f.imu.accel_flu_mss == pytest.approx((0.0, 0.0, vehicle.airframe.gravity_mss))
    assert f.imu.gyro_flu_rads == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    baro = next(fr.baro for fr in reversed(frames) if fr.baro)
    assert baro.alt_m == pytest.approx(10.0)
    assert baro.pressure_pa == pytest.approx(isa_pressure_pa(510.0))
    assert isa_altitude_m(baro.pressure_pa) == pytest.approx(510.0)
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, abs=1.0)  # ICAO table


def test_magnetometer_follows_attitude(vehicle):
    spec = vehicle.sensors.noiseless()
    n, e, d = spec.mag_field_ned_gauss
    # nose west (ψ = +90°, NWU yaws counter-clockwise): north is on the right, −y
    plant = hovering(vehicle, euler_rad=(0.0, 0.0, math.pi / 2))
    f = run(plant, SensorSuite(spec, seed=0), 0.02, step=False)[0]
    assert f.mag.field_flu_gauss == pytest.approx((-e, -n, -d), abs=1e-9)
    # pitched nose down 90°: body x points down, so it reads the (downward) D component
    plant = hovering(vehicle, euler_rad=(0.0, math.pi / 2, 0.0))
    f = run(plant, SensorSuite(spec, seed=0), 0.02, step=False)[0]
    assert f.mag.field_flu_gauss[0] == pytest.approx(d, abs=1e-9)
    # accelerometer on the same tilted stand: the nose-down x axis reads −g (FLU)
    assert f.imu.accel_flu_mss[0] == pytest.approx(-vehicle.airframe.gravity_mss)
    assert mag_declination_rad(spec.mag_field_ned_gauss) == pytest.approx(math.atan2(e, n))


def test_gyro_sees_body_rates(vehicle):
    plant = hovering(vehicle, euler_rate_rads=(0.0, 0.0, 0.5))  # yawing left at 0.5 rad/s
    f = run(plant, SensorSuite(vehicle.sensors.noiseless(), seed=0), 0.05)[-1]
    assert f.imu.gyro_flu_rads == pytest.approx(plant.body_rate_flu_rads(), abs=1e-12)
    assert f.imu.gyro_flu_rads[2] == pytest.approx(0.5, abs=1e-3)


# --------------------------------------------------------------------------- rates


@pytest.mark.parametrize("dt", [0.0025, 0.001, 0.005])
def test_each_sensor_at_its_rate(vehicle, dt):
    spec = vehicle.sensors
    frames = run(hovering(vehicle), SensorSuite(spec, seed=1), 3.0, dt=dt)
    window = [f for f in frames if 1.0 <= f.t_s - frames[0].t_s < 2.0 - 1e-9]
    counts = {
        k: sum(getattr(f, k) is not None for f in window) for k in ("imu", "baro", "mag", "gps")
    }
    loop_hz = 1.0 / dt
    assert counts["imu"] == round(min(spec.imu_rate_hz, loop_hz))
    assert counts["baro"] == round(spec.baro_rate_hz)
    assert counts["mag"] == round(spec.mag_rate_hz)
    assert counts["gps"] == round(spec.gps_rate_hz)
    assert all(f.truth is None for f in frames)  # real sensors never hand out the truth


def test_rate_holds_over_a_long_run(vehicle):
    plant = Plant(vehicle)
    plant.reset()
    frames = run(plant, SensorSuite(vehicle.sensors, seed=1), 60.0, step=False)
    assert sum(f.baro is not None for f in frames) == pytest.approx(60 * 50, abs=1)
    assert sum(f.imu is not None for f in frames) == 60 * 400


# --------------------------------------------------------------------------- latency


def test_gps_latency(vehicle):
    spec = replace(vehicle.sensors.noiseless(), gps_latency_s=0.2)  # longer than a period
    plant = hovering(vehicle)
    suite = SensorSuite(spec, seed=0)
    frames = run(plant, suite, 1.0)
    t_jump = plant.t_s
    plant.reset(pos_nwu_m=(5.0, 0.0, 10.0))  # the true position steps 5 m north now
    frames += run(plant, suite, 1.0)
    fixes = [(f.t_s, f.gps) for f in frames if f.gps]
    for t_delivered, fix in fixes:
        assert t_delivered - fix.t_s == pytest.approx(0.2, abs=1e-9)  # stamped when measured
    first_new = next((t, fix) for t, fix in fixes if fix.pos_nwu_m[0] > 2.5)
    assert first_new[1].t_s >= t_jump - 1e-9
    assert first_new[0] == pytest.approx(first_new[1].t_s + 0.2, abs=1e-9)
    # fixes delivered in the latency window after the jump still show the old position
    stale = [fix for t, fix in fixes if t_jump < t < t_jump + 0.2 - 1e-9]
    assert stale and all(abs(fix.pos_nwu_m[0]) < 1e-9 for fix in stale)


def test_gps_zero_latency(vehicle):
    spec = replace(vehicle.sensors, gps_latency_s=0.0)
    frames = run(hovering(vehicle), SensorSuite(spec, seed=0), 1.0)
    fixes = [f for f in frames if f.gps]
    assert len(fixes) == 10
    assert all(f.gps.t_s == f.t_s for f in fixes)


def test_latency_queue_and_memory_stay_bounded(vehicle):
    plant = Plant(vehicle)
    plant.reset()
    suite = SensorSuite(vehicle.sensors, seed=5)
    assert suite.gps_queue_maxlen <= 4
    longest = 0
    tracemalloc.start()
    used = []
    for _ in range(3):
        for _ in range(8192):  # 20 s a lap
            plant.t_s += DT
            suite.sample(plant)
            longest = max(longest, suite.gps_queue_len)
        used.append(tracemalloc.get_traced_memory()[0])
    tracemalloc.stop()
    grown = used[2] - used[1]
    assert longest <= suite.gps_queue_maxlen
    assert grown < 20_000  # bytes: nothing accumulates tick by tick


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_samples(vehicle):
    def sequence(seed):
        return run(hovering(vehicle), SensorSuite(vehicle.sensors, seed=seed), 12.0)

    a, b, c = sequence(42), sequence(42), sequence(43)
    assert a == b  # bit-identical
    assert a != c
    assert a[0].imu.gyro_flu_rads != c[0].imu.gyro_flu_rads


def test_reset_replays_the_sequence(vehicle):
    suite = SensorSuite(vehicle.sensors, seed=7)
    first = run(hovering(vehicle), suite, 1.0)
    suite.reset()
    assert run(hovering(vehicle), suite, 1.0) == first


def test_gyro_bias_drifts_as_a_random_walk(vehicle):
    spec = replace(vehicle.sensors, gyro_bias_rads=0.0, gyro_bias_walk_rads=0.01)
    plant = Plant(vehicle)
    plant.reset()
    drift = []
    for seed in range(30):
        plant.t_s = 0.0
        suite = SensorSuite(spec, seed=seed)
        run(plant, suite, 4.0, step=False)
        drift.append(suite.gyro_bias_flu_rads[0])
    # after 4 s the bias spread is walk·√4 = 0.02 rad/s
    assert statistics.pstdev(drift) == pytest.approx(0.02, rel=0.35)


# --------------------------------------------------------------------------- perfect sensing


def test_perfect_sensing_every_tick(vehicle):
    plant = hovering(vehicle, euler_rad=(0.1, -0.2, 0.3), euler_rate_rads=(0.1, 0.0, -0.2))
    sensing = PerfectSensing(vehicle.sensors)
    for _ in range(40):
        plant.step(DT)
        f = sensing.sample(plant)
        assert f.imu and f.baro and f.mag and f.gps and f.truth
        assert f.truth == plant.truth()
        assert f.imu.gyro_flu_rads == plant.body_rate_flu_rads()
        assert f.imu.accel_flu_mss == plant.specific_force_flu_mss()
        assert f.gps.t_s == f.t_s and f.gps.pos_nwu_m == plant.truth().pos_nwu_m
        assert f.baro.alt_m == plant.truth().pos_nwu_m[2]


# --------------------------------------------------------------------------- the core


def tumbling(vehicle, seconds: float, suites, dt: float = DT) -> list[list]:
    """A flight of ``seconds`` of a plant that tumbles, yaws through ±π and moves: unequal
    rotor commands that change every 0.5 s, and now and then a long tick (20 plant steps
    between two samples: the loop slower than every sensor). Every suite in ``suites``
    samples the same plant each tick; returns each suite's frames."""
    plant = Plant(vehicle)
    plant.reset(pos_nwu_m=(3.0, -2.0, 1500.0), vel_nwu_ms=(2.0, -1.0, 0.5),
                euler_rad=(0.3, -0.2, 3.0), euler_rate_rads=(0.8, -0.6, 2.5))
    w = vehicle.airframe.hover_omega_rads
    frames: list[list] = [[] for _ in suites]
    k = 0
    while plant.t_s < seconds:
        if k % 200 == 0:
            j = k // 200
            plant.set_motor_commands(tuple(w * (1.0 + 0.08 * math.sin(1.3 * j + i))
                                           for i in range(4)))
        for _ in range(20 if k % 97 == 96 else 1):
            plant.step(dt)
        for out, suite in zip(frames, suites, strict=True):
            out.append(suite.sample(plant))
        k += 1
    return frames


@pytest.mark.parametrize("seed", [4, 1234567])
def test_compiled_core_equals_the_plain_one_bit_for_bit(vehicle, seed):
    pytest.importorskip("numba")
    spec = replace(vehicle.sensors, gps_latency_s=0.23)  # a fix waits over two periods
    plain = SensorSuite(spec, seed, home_alt_amsl_m=350.0, compiled=False)
    fast = SensorSuite(spec, seed, home_alt_amsl_m=350.0, compiled=True)
    assert fast.compiled and not plain.compiled
    a, b = tumbling(vehicle, 20.0, (plain, fast))
    assert len(a) > 6000
    assert sum(f.mag is not None for f in a) > 800
    for fa, fb in zip(a, b, strict=True):
        assert fa == fb
        assert repr(fa) == repr(fb)  # (the bits: repr tells −0.0 from 0.0)
    for name in ("gyro_bias_flu_rads", "accel_bias_flu_mss", "baro_bias_m", "gps_queue_len"):
        assert getattr(plain, name) == getattr(fast, name), name
    # every kind of sample occurred, and long ticks skipped samples
    assert all(any(getattr(f, k) is not None for f in a) for k in ("imu", "baro", "mag", "gps"))
    assert any(f.gps is not None and f.t_s - f.gps.t_s > 0.23 + 1e-9 for f in a)


def test_a_sensors_rate_leaves_the_other_sensors_numbers_alone(vehicle):
    """One stream per sensor: the baro at another rate draws another count of baro
    normals, and no other sensor's sample changes."""
    spec = vehicle.sensors
    other = replace(spec, baro_rate_hz=spec.baro_rate_hz * 0.6)
    a, b = tumbling(vehicle, 5.0, (SensorSuite(spec, 9), SensorSuite(other, 9)))
    for kind in ("imu", "mag", "gps"):
        sa = [getattr(f, kind) for f in a]
        assert sa == [getattr(f, kind) for f in b], kind
        assert sum(x is not None for x in sa) > 40
    baro_a = [f.baro for f in a if f.baro]
    baro_b = [f.baro for f in b if f.baro]
    assert len(baro_b) < 0.7 * len(baro_a)
    assert baro_a[0] == baro_b[0]  # the same bias and first normal; then they part
    assert baro_a[1:] != baro_b[1:len(baro_a)]


def test_the_cores_helpers_are_the_plants_and_the_isa_arithmetic(vehicle):
    rng = np.random.default_rng(5)
    for _ in range(2000):
        phi, th, psi, x, y, z = rng.uniform(-7.0, 7.0, 6).tolist()
        assert core.earth_to_body(phi, th, psi, x, y, z) == earth_to_body(phi, th, psi,
                                                                          (x, y, z))
    # the plant's former wrap (fmod each time) is the laws' wrap_pi, to the bit
    values = rng.uniform(-50.0, 50.0, 20000).tolist() + [
        0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, -3 * math.pi,
        math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 1e9, -1e9]
    for v in values:
        a = math.fmod(v + math.pi, 2.0 * math.pi)
        if a <= 0.0:
            a += 2.0 * math.pi
        assert repr(wrap_pi(v)) == repr(a - math.pi), v
    for alt in (-300.0, 0.0, 512.25, 10999.0):
        assert core.isa_pressure_pa(alt) == 101325.0 * (1.0 - 0.0065 * alt / 288.15) ** 5.255877
        assert core.isa_temperature_c(alt) == 288.15 - 0.0065 * alt - 273.15


def test_the_core_runs_on_lists_and_arrays_alike(vehicle):
    """The layouts: a fresh state as the arrays say, the plain functions on numpy arrays
    give the list path's numbers (what a batch kernel's compiled call will compute)."""
    sp = core.params(vehicle.sensors, 0.0)
    assert sp.shape == (core.N_P,) and core.queue_len(sp) >= 2
    st, rng, q = core.new_state(sp, 3)
    assert st.shape == (core.N_S,) and rng.shape == (core.N_STREAMS, 6)
    assert q.shape == (core.queue_len(sp) * core.Q_W,)
    assert st[core.S_IMU_NEXT] == math.inf and st[core.S_Q_N] == 0.0
    lists = (sp.tolist(), st.tolist(), rng.tolist(), q.tolist())
    x = [0.5, 0.1, -0.2, 0.0, 12.0, -0.3, 0.1, 0.2, -0.1, 0.0, 4.0, 0.3]
    out_a, out_l = np.zeros(core.N_M), [0.0] * core.N_M
    for k in range(900):
        t = 0.0025 * k
        core.sample(sp, st, rng, q, t, np.array(x), (0.1, 0.2, 0.3), (0.0, 0.0, 9.8), out_a)
        core.sample(*lists, t, x, (0.1, 0.2, 0.3), (0.0, 0.0, 9.8), out_l)
        assert out_a.tolist() == out_l
    assert st.tolist() == lists[1] and rng.tolist() == lists[2]
    with pytest.raises(ValueError, match="rate"):
        core.params(replace(vehicle.sensors, mag_rate_hz=0.0), 0.0)
