"""Estimators (mavquad.flightcore.estimator) against the real plant and sensor models, open loop."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from mavquad.flightcore.estimator import (
    ComplementaryEstimator,
    Estimator,
    EstimatorGains,
    TruthEstimator,
)
from mavquad.flightcore.types import SensorFrame
from mavquad.sim_plant.plant import Plant
from mavquad.sim_plant.sensors import PerfectSensing, SensorSuite
from mavquad.sim_plant.vehicle import load_vehicle

DT = 0.0025


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Errors:
    """Worst estimation errors seen over a run."""

    def __init__(self) -> None:
        self.roll = self.pitch = self.yaw = 0.0
        self.alt = self.horiz = self.vel = 0.0

    @property
    def tilt(self) -> float:
        return max(self.roll, self.pitch)

    def add(self, est, truth) -> None:
        e = [abs(wrap(a - b)) for a, b in zip(est.euler_rad, truth.euler_rad, strict=True)]
        self.roll = max(self.roll, e[0])
        self.pitch = max(self.pitch, e[1])
        self.yaw = max(self.yaw, e[2])
        (x, y, z), (tx, ty, tz) = est.pos_nwu_m, truth.pos_nwu_m
        self.alt = max(self.alt, abs(z - tz))
        self.horiz = max(self.horiz, math.hypot(x - tx, y - ty))
        dv = [a - b for a, b in zip(est.vel_nwu_ms, truth.vel_nwu_ms, strict=True)]
        self.vel = max(self.vel, math.sqrt(sum(d * d for d in dv)))


def make(vehicle, spec=None, seed=2, gains=None, **reset):
    """A plant placed as ``reset`` says (rotors at hover speed when airborne), its sensors and
    a complementary estimator that knows the field's declination."""
    plant = Plant(vehicle)
    reset.setdefault("pos_nwu_m", (0.0, 0.0, 10.0))
    plant.reset(**reset)
    sensors = SensorSuite(spec or vehicle.sensors, seed=seed)
    est = ComplementaryEstimator(
        gains,
        gravity_mss=vehicle.airframe.gravity_mss,
        mag_declination_rad=sensors.mag_declination_rad,
    )
    return plant, sensors, est


def fly(plant, sensors, est, seconds, *, after=0.0, dt=DT, frozen=False, edit=None):
    """Run open loop (motor commands held); errors are collected from ``after`` seconds of
    this run on. ``frozen``: the plant does not move (held on a stand), only time passes.
    ``edit`` may change each frame before the estimator sees it."""
    errors = Errors()
    t0 = plant.t_s
    est_out = None
    for _ in range(round(seconds / dt)):
        if frozen:
            plant.t_s += dt
        else:
            plant.step(dt)
        frame = sensors.sample(plant)
        if edit is not None:
            frame = edit(frame)
        est_out = est.update(frame, dt)
        if plant.t_s - t0 >= after:
            errors.add(est_out, plant.truth())
    return errors, est_out


# --------------------------------------------------------------------------- hover


def test_hover_accuracy(vehicle):
    plant, sensors, est = make(vehicle)
    errors, out = fly(plant, sensors, est, 20.0, after=2.0)
    assert errors.tilt < 0.01
    # yaw: the accelerometer bias (0.02 m/s² 1σ) leaves a roll/pitch error b/g that no
    # sensor here can see in hover, and the field's inclination (|D|/|H| = 2) turns it
    # into up to twice that in the tilt-compensated heading
    assert errors.yaw < 0.02
    assert errors.alt < 0.2
    assert errors.horiz < 0.3
    assert errors.vel < 0.1
    assert out.attitude_ok and out.altitude_ok and out.position_ok
    assert est.gps_aided
    # the vertical accelerometer bias is learned (hover: body z is earth z)
    assert est.accel_bias_up_mss == pytest.approx(sensors.accel_bias_flu_mss[2], abs=0.01)


def test_hover_without_accelerometer_bias_tilt_within_0015_yaw_within_0025(vehicle):
    """Without the accelerometer bias (which looks like a tilt) the angles are the gyro's
    and the magnetometer's: over 150 seeds the worst tilt error of a 15 s hover has its
    99th percentile at 0.011 rad and the yaw error at 0.022 rad (mean 0.008); the bounds
    are those percentiles with a margin, so that no seed is lucky or unlucky here."""
    spec = replace(vehicle.sensors, accel_bias_mss=0.0)
    for seed in (1, 2, 3):
        plant, sensors, est = make(vehicle, spec=spec, seed=seed)
        errors, _ = fly(plant, sensors, est, 15.0, after=2.0)
        assert errors.tilt < 0.015 and errors.yaw < 0.025, seed


def test_learns_the_gyro_bias(vehicle):
    spec = replace(vehicle.sensors, gyro_bias_rads=0.01)  # 5× the default
    plant, sensors, est = make(vehicle, spec=spec, seed=4)
    fly(plant, sensors, est, 30.0)
    learned, true = est.gyro_bias_flu_rads, sensors.gyro_bias_flu_rads
    assert max(abs(a - b) for a, b in zip(learned, true, strict=True)) < 0.002
    errors, _ = fly(plant, sensors, est, 5.0)
    assert errors.tilt < 0.01


def test_ticks_without_imu_just_predict(vehicle):
    # an 800 Hz loop over a 400 Hz IMU: every other frame has no IMU sample
    plant, sensors, est = make(vehicle)
    errors, out = fly(plant, sensors, est, 10.0, after=2.0, dt=DT / 2)
    assert errors.tilt < 0.01 and errors.alt < 0.2 and errors.horiz < 0.3
    assert out.attitude_ok


# --------------------------------------------------------------------------- attitude


def test_static_tilt_is_found(vehicle):
    # held still on a tilted stand: the accelerometer sees gravity, tilted
    plant, sensors, est = make(vehicle, euler_rad=(0.2, -0.1, 1.0))
    _, out = fly(plant, sensors, est, 0.45, frozen=True)
    assert not out.attitude_ok  # still settling
    errors, out = fly(plant, sensors, est, 1.5, after=0.5, frozen=True)
    assert out.attitude_ok
    assert errors.tilt < 0.02 and errors.yaw < 0.02
    assert out.euler_rad == pytest.approx((0.2, -0.1, 1.0), abs=0.02)


def test_tilt_in_flight_is_found_with_gps(vehicle):
    # released tilted in the air with hover thrust: the vehicle accelerates sideways and the
    # accelerometer reads only the thrust axis, (0, 0, T/m): it cannot see the tilt.
    # The GPS velocity can: after the align phase the tilt is right.
    plant, sensors, est = make(vehicle, euler_rad=(0.2, -0.1, 1.0), pos_nwu_m=(0, 0, 100))
    fly(plant, sensors, est, 4.0)
    errors, out = fly(plant, sensors, est, 2.0)
    assert errors.tilt < 0.02 and errors.yaw < 0.03
    assert out.position_ok

    # the accelerometer alone keeps believing the vehicle is level
    gains = EstimatorGains(gps_tilt_gain=0.0)
    plant, sensors, est = make(
        vehicle, gains=gains, euler_rad=(0.2, -0.1, 1.0), pos_nwu_m=(0, 0, 100)
    )
    errors, _ = fly(plant, sensors, est, 6.0, after=4.0)
    assert errors.roll > 0.1


def test_tracks_a_rotation(vehicle):
    plant, sensors, est = make(vehicle)
    fly(plant, sensors, est, 3.0)
    tr = plant.truth()
    # start rolling, pitching and yawing (ZYX Euler rates) in flight
    plant.reset(pos_nwu_m=tr.pos_nwu_m, vel_nwu_ms=tr.vel_nwu_ms, euler_rad=tr.euler_rad,
                euler_rate_rads=(0.3, -0.2, 0.5))
    errors, out = fly(plant, sensors, est, 2.0)
    assert plant.truth().euler_rad[2] == pytest.approx(1.0, abs=0.05)  # it did turn
    assert errors.tilt < 0.02 and errors.yaw < 0.03
    assert out.euler_rate_rads == pytest.approx(plant.truth().euler_rate_rads, abs=0.02)


# --------------------------------------------------------------------------- position


@pytest.mark.parametrize("latency_s", [0.0, 0.1, 0.25])
def test_gps_latency_is_compensated(vehicle, latency_s):
    # cruising north at 3 m/s: an uncompensated latency would lag by 3·latency metres
    spec = replace(vehicle.sensors, gps_latency_s=latency_s)
    plant, sensors, est = make(vehicle, spec=spec, vel_nwu_ms=(3.0, 0.0, 0.0))
    errors, out = fly(plant, sensors, est, 8.0, after=2.0)
    assert errors.horiz < 0.12
    assert errors.vel < 0.12
    assert out.pos_nwu_m[0] == pytest.approx(plant.truth().pos_nwu_m[0], abs=0.12)


def test_gps_loss_and_return(vehicle):
    plant, sensors, est = make(vehicle)
    _, out = fly(plant, sensors, est, 5.0)
    assert out.position_ok and est.gps_aided

    def no_gps(frame: SensorFrame) -> SensorFrame:
        frame.gps = None
        return frame

    gains = est.gains
    _, out = fly(plant, sensors, est, gains.gps_timeout_s - 0.1, edit=no_gps)
    assert out.position_ok  # not yet timed out
    errors, out = fly(plant, sensors, est, 5.0, edit=no_gps)
    assert not out.position_ok and not est.gps_aided  # back to accelerometer levelling
    assert out.attitude_ok and out.altitude_ok
    # (accelerometer levelling in a hover: over 100 seeds the worst tilt error of these
    # 5 s has its median at 0.014 rad and its maximum at 0.040 rad)
    assert errors.tilt < 0.05 and errors.alt < 0.2
    _, out = fly(plant, sensors, est, gains.position_settle_s + 0.2)
    assert out.position_ok


def test_imu_loss_clears_attitude_ok(vehicle):
    plant, sensors, est = make(vehicle)
    _, out = fly(plant, sensors, est, 1.0)
    assert out.attitude_ok

    def no_imu(frame: SensorFrame) -> SensorFrame:
        frame.imu = None
        return frame

    _, out = fly(plant, sensors, est, est.gains.imu_timeout_s + 0.05, edit=no_imu)
    assert not out.attitude_ok
    _, out = fly(plant, sensors, est, 0.1)
    assert out.attitude_ok


def test_readiness_flags_timeline(vehicle):
    plant, sensors, est = make(vehicle)
    seen: dict[str, float] = {}
    for _ in range(round(2.0 / DT)):
        plant.step(DT)
        out = est.update(sensors.sample(plant), DT)
        for name in ("attitude_ok", "altitude_ok", "position_ok"):
            if getattr(out, name) and name not in seen:
                seen[name] = plant.t_s
    g = est.gains
    t0 = DT  # first sample
    assert seen["attitude_ok"] == pytest.approx(t0 + g.attitude_settle_s, abs=2 * DT)
    assert seen["altitude_ok"] == pytest.approx(t0 + g.altitude_settle_s, abs=2 * DT)
    first_fix = t0 + vehicle.sensors.gps_latency_s
    assert seen["position_ok"] == pytest.approx(first_fix + g.position_settle_s, abs=2 * DT)


# --------------------------------------------------------------------------- contract


def test_deterministic_and_reset(vehicle):
    plant = Plant(vehicle)
    plant.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    sensors = SensorSuite(vehicle.sensors, seed=9)
    frames = []
    for _ in range(2000):
        plant.step(DT)
        frames.append(sensors.sample(plant))
    est = ComplementaryEstimator()
    first = [est.update(f, DT) for f in frames]
    est.reset()
    again = [est.update(f, DT) for f in frames]
    assert first == again
    est.reset()
    out = est.update(SensorFrame(0.0), DT)
    assert not (out.attitude_ok or out.altitude_ok or out.position_ok)


def test_estimators_share_the_interface(vehicle):
    for est in (ComplementaryEstimator(), TruthEstimator()):
        assert isinstance(est, Estimator)
        assert isinstance(est.name, str) and est.name


def test_truth_estimator_passes_the_truth_on(vehicle):
    plant = Plant(vehicle)
    plant.reset(pos_nwu_m=(1.0, 2.0, 10.0), euler_rad=(0.1, -0.05, 0.4),
                euler_rate_rads=(0.05, 0.1, -0.2))
    sensing = PerfectSensing(vehicle.sensors)
    est = TruthEstimator(vehicle.airframe.gravity_mss)
    for _ in range(100):
        plant.step(DT)
        out = est.update(sensing.sample(plant), DT)
        tr = plant.truth()
        assert out.pos_nwu_m == tr.pos_nwu_m and out.vel_nwu_ms == tr.vel_nwu_ms
        assert out.euler_rad == tr.euler_rad and out.euler_rate_rads == tr.euler_rate_rads
        assert out.body_rate_flu_rads == plant.body_rate_flu_rads()
        assert out.accel_nwu_mss == pytest.approx(plant.accel_nwu_mss, abs=1e-9)
        assert out.attitude_ok and out.altitude_ok and out.position_ok
    # without the IMU: rates from the Euler rates, acceleration by finite differences
    frame = sensing.sample(plant)
    frame.imu = None
    plant.step(DT)
    frame2 = sensing.sample(plant)
    frame2.imu = None
    est.update(frame, DT)
    out = est.update(frame2, DT)
    assert out.body_rate_flu_rads == pytest.approx(plant.body_rate_flu_rads(), abs=1e-9)
    assert out.accel_nwu_mss == pytest.approx(plant.accel_nwu_mss, abs=0.05)
    with pytest.raises(ValueError):
        est.update(SensorFrame(0.0), DT)


@pytest.mark.parametrize("gains", [EstimatorGains(), EstimatorGains(gps_tilt_gain=0.0,
                                                                    history_len=16)])
def test_compiled_equals_plain_bit_for_bit(vehicle, gains):
    """The estimator's arithmetic (flightcore/laws/estimation.py) compiled by numba gives
    the plain function's numbers exactly: a manoeuvring flight with IMU and GPS gaps (the
    loss and recovery paths), every field of every tick's estimate and the learned biases
    and test ratios."""
    pytest.importorskip("numba")
    plant = Plant(vehicle)
    plant.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    sensors = SensorSuite(vehicle.sensors, seed=4)
    kw = {"gravity_mss": vehicle.airframe.gravity_mss, "mag_declination_rad": 0.1}
    plain = ComplementaryEstimator(gains, compiled=False, **kw)
    comp = ComplementaryEstimator(gains, compiled=True, **kw)
    assert not plain.compiled and comp.compiled
    w0 = vehicle.airframe.hover_omega_rads
    differ = 0
    for k in range(round(12.0 / DT)):
        t = k * DT
        a, b = 3.0 * math.sin(0.7 * t), 2.0 * math.sin(1.3 * t)
        plant.set_motor_commands((w0 + a, w0 - a + b, w0 + 0.5 * a, w0 - b))
        plant.step(DT)
        frame = sensors.sample(plant)
        if k % 2000 > 1850:  # a gap in the IMU; in its second half no GPS either
            frame = replace(frame, imu=None, gps=None if k % 2000 > 1920 else frame.gps)
        differ += plain.update(frame, DT) != comp.update(frame, DT)
    assert differ == 0
    for name in ("gyro_bias_flu_rads", "accel_bias_up_mss", "pos_test_ratio",
                 "vel_test_ratio", "hgt_test_ratio", "mag_test_ratio", "gps_aided"):
        assert getattr(plain, name) == getattr(comp, name), name
    assert plain.gps_aided == (gains.gps_tilt_gain > 0.0)
